"""The resume manifest of one conversion: which segments are finished, and the state to continue from.

It lives in the work folder beside the output (``.<output name>.m2s-work/manifest.json``) and is replaced
atomically after every finished segment, so a crash at any moment leaves a manifest that names only complete
segments. A resumed run must have the same input (fingerprint) and the same picture settings (hash).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import shutil
from pathlib import Path
from typing import Any

from .config import ConvertConfig, GradingConfig
from .io.segments import Segment
from .util import file_fingerprint, replace_durably

log = logging.getLogger(__name__)
VERSION = 2


def work_dir_for(dst: Path) -> Path:
    return dst.with_name(f".{dst.name}.m2s-work")


def settings_key(cfg: ConvertConfig) -> str:
    """Hash of everything that changes the pictures (segment length and device do not)."""
    data = cfg.to_dict()
    data["output"].pop("segment_frames", None)
    data.pop("device", None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def base_key(cfg: ConvertConfig) -> str:
    """:func:`settings_key` without the per-shot grading: two runs with equal base keys differ only in the shots
    their ``--shots`` entries touch."""
    return settings_key(dataclasses.replace(cfg, grading=GradingConfig()))


def input_fingerprint(src: Path) -> dict[str, Any]:
    return {"path": str(src.resolve()), **(file_fingerprint(src) if src.is_file() else {})}


class Manifest:
    """The manifest of the conversion of ``src`` into ``dst`` with ``cfg`` (see the module docstring)."""

    def __init__(self, folder: Path, data: dict[str, Any]):
        self.folder = folder
        self.path = folder / "manifest.json"
        self._data = data
        self.notice: str | None = None  # what a resume with a changed grading kept and converts again

    @classmethod
    def open(cls, src: Path, dst: Path, cfg: ConvertConfig, *, resume: bool, regrade: bool = False) -> Manifest:
        """Continue the matching interrupted conversion (``resume``), or start a fresh work folder.

        ``regrade``: an interrupted conversion whose settings differ only in the per-shot grading keeps the
        segments whose shots no changed entry touches (:func:`.grading.regraded_segments`); the others are
        removed, to be converted again (the caller fills the gaps, see :meth:`gaps`).
        """
        folder = work_dir_for(dst)
        fresh = {"version": VERSION, "input": input_fingerprint(src), "config": settings_key(cfg),
                 "base": base_key(cfg), "settings": cfg.to_dict(), "segments": []}
        if resume:
            old = cls._read(folder / "manifest.json")
            if old is not None and all(old.get(k) == fresh[k] for k in ("version", "input", "config")):
                old["segments"] = [s for s in old["segments"] if (folder / s["file"]).is_file()]
                return cls(folder, old)
            if regrade and old is not None and all(old.get(k) == fresh[k] for k in ("version", "input", "base")):
                return cls._regraded(folder, old, fresh, cfg)
            if old is not None:
                log.warning("%s: the interrupted conversion used another input or other settings; starting over",
                            dst)
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        manifest = cls(folder, fresh)
        manifest._write()
        return manifest

    @classmethod
    def _regraded(cls, folder: Path, old: dict, fresh: dict, cfg: ConvertConfig) -> Manifest:
        from .grading import regraded_segments

        before = ConvertConfig.from_dict(old["settings"]).grading
        present = [s for s in old["segments"] if (folder / s["file"]).is_file()]
        kept, shots = regraded_segments(present, old.get("spans", {}), before, cfg.grading)
        for segment in present:
            if segment not in kept:
                (folder / segment["file"]).unlink(missing_ok=True)
        manifest = cls(folder, {**fresh, "segments": kept, "spans": old.get("spans", {})})
        manifest.notice = (f"the grading changed: {len(present) - len(kept)} of {len(present)} finished segment(s) "
                           f"converted again (shot(s) {', '.join(map(str, shots)) or 'none'})")
        manifest._write()
        return manifest

    def gaps(self) -> list[tuple[int, int | None, dict | None, int | None]]:
        """The frame ranges still to convert, in order: (first index, its pts or None, the state after the frame
        before it or None, the first index after the range or None for the end of the film)."""
        ranges, expected, before = [], 0, None
        for seg in sorted(self._data["segments"], key=lambda s: s["first_index"]):
            if seg["first_index"] > expected:
                ranges.append(self._gap(expected, before, seg["first_index"]))
            expected, before = seg["first_index"] + seg["count"], seg
        return [*ranges, self._gap(expected, before, None)]

    @staticmethod
    def _gap(first: int, before: dict | None, end: int | None):
        pts = before["last_pts"] + 1 if before is not None and before["last_pts"] is not None else None
        return first, pts, before["state"] if before is not None else None, end

    @property
    def next_number(self) -> int:
        """The number of the next segment file (after every file a kept segment has)."""
        return max((int(s["file"][4:9]) + 1 for s in self._data["segments"]), default=0)

    @staticmethod
    def _read(path: Path) -> dict[str, Any] | None:
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            return None

    @property
    def segments(self) -> list[Segment]:
        fields = {f.name for f in dataclasses.fields(Segment)}
        return [Segment(**{k: v for k, v in s.items() if k in fields}) for s in self._ordered()]

    def _ordered(self) -> list[dict]:
        return sorted(self._data["segments"], key=lambda s: s["first_index"])

    @property
    def next_index(self) -> int:
        """Display index of the first frame not yet in a finished segment."""
        segs = self._ordered()
        return segs[-1]["first_index"] + segs[-1]["count"] if segs else 0

    @property
    def resume_pts(self) -> int | None:
        segs = self._ordered()
        return segs[-1]["last_pts"] + 1 if segs and segs[-1]["last_pts"] is not None else None

    @property
    def resume_state(self) -> dict | None:
        segs = self._ordered()
        return segs[-1]["state"] if segs else None

    def add(self, segment: Segment, shots: list | None = None) -> None:
        """Record a finished segment; ``shots``: [[shot, first time, last time], ...] of its frames (seconds)."""
        from .grading import merge_spans

        self._data["segments"].append({**dataclasses.asdict(segment), **({"shots": shots} if shots else {})})
        if shots:
            self._data["spans"] = merge_spans(self._data.get("spans", {}), shots)
        self._write()

    def segment_paths(self) -> list[Path]:
        return [self.folder / s["file"] for s in self._ordered()]

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)

    def _write(self) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(self._data, fh, indent=1)
        replace_durably(tmp, self.path)
