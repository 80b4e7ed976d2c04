"""Side-by-side and top-bottom layouts: the eyes stacked along the width (axis 1) or the height (axis 0).

Full layouts keep each eye at full resolution (SBS 2W x H, TB W x 2H); half layouts squeeze each eye to half
the width (SBS) or height (TB), so the packed frame has the source's size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import Layout, half_size, half_size_tensor, register


@dataclass(frozen=True)
class Stacked(Layout):
    axis: int = 1  # 1: left | right; 0: left over right
    half: bool = False

    def packed_size(self, width: int, height: int) -> tuple[int, int]:
        if self.axis == 1:
            return (2 * max(1, width // 2), height) if self.half else (2 * width, height)
        return (width, 2 * max(1, height // 2)) if self.half else (width, 2 * height)

    def pack(self, left: np.ndarray, right: np.ndarray, *, anaglyph_method: str = "dubois") -> list[np.ndarray]:
        eyes = [half_size(left, self.axis), half_size(right, self.axis)] if self.half else [left, right]
        return [np.concatenate(eyes, axis=self.axis)]

    packs_tensors = True

    def pack_tensors(self, left, right, *, anaglyph_method: str = "dubois") -> list:
        import torch

        eyes = [half_size_tensor(left, self.axis), half_size_tensor(right, self.axis)] if self.half else [left, right]
        return [torch.cat(eyes, dim=self.axis)]


register(Stacked("sbs-full", "left | right, each eye at full resolution", mkv_stereo_mode="left_right",
                 mp4_stereo=True, name_suffix="_LRF_Full_SBS"))
register(Stacked("sbs-half", "left | right squeezed into the source width", mkv_stereo_mode="left_right",
                 mp4_stereo=True, name_suffix="_LR", half=True))
register(Stacked("tb-full", "left over right, each eye at full resolution", mkv_stereo_mode="top_bottom",
                 mp4_stereo=True, name_suffix="_TBF_fulltb", axis=0))
register(Stacked("tb-half", "left over right squeezed into the source height", mkv_stereo_mode="top_bottom",
                 mp4_stereo=True, name_suffix="_TB", axis=0, half=True))
