"""Two-stream output: each eye its own video track (Matroska) or its own file (``_L`` / ``_R``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import Layout, register


@dataclass(frozen=True)
class TwoStream(Layout):
    def pack(self, left: np.ndarray, right: np.ndarray, *, anaglyph_method: str = "dubois") -> list[np.ndarray]:
        return [left, right]

    packs_tensors = True

    def pack_tensors(self, left, right, *, anaglyph_method: str = "dubois") -> list:
        return [left, right]

    def output_paths(self, dst: Path, container: str) -> list[Path]:
        if container == "matroska":
            return [dst]
        return [dst.with_name(f"{dst.stem}_L{dst.suffix}"), dst.with_name(f"{dst.stem}_R{dst.suffix}")]


register(TwoStream("two-stream", "two video tracks (.mkv) or _L/_R files", streams=2))
