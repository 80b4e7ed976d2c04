"""The planning pass of a cluster job: a decode-only scan of each film, in time ranges, joined into its plan.

:func:`plan_part` scans the frames of one pts range (a :class:`PlanPart`), :func:`join_plan` joins the parts in
order into the film's :class:`FilePlan` (or None when they do not join), :func:`plan_file` does it in one pass.
The plan is saved as ``plan.json`` in the job's work folder (:func:`save_plan`) and read back on ``--resume``
(:func:`saved_plan`, None when missing, unreadable, of another ``PLAN_VERSION`` or another ``unit_frames``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..config import ConvertConfig
from ..engine import completeness_of
from ..util import replace_durably
from .units import Unit, scan, scan_ranges, units_of_scan

if TYPE_CHECKING:
    from ..io.reader import SourceInfo

PLAN_VERSION = 2
PLAN_PART_FRAMES = 3000  # the planning pass is cut into time ranges of about this many frames
PLAN_NAME = "plan.json"


@dataclass(frozen=True)
class PlanPart:
    """The planning pass over one pts range: each frame's cut-probe histogram and pts, the reader's decode errors
    and lost frames, the source's info and whether it is a video (not an image sequence)."""

    histograms: list
    pts: list[int | None]
    decode_errors: list[str]
    lost: int
    info: SourceInfo
    video: bool


@dataclass(frozen=True)
class FilePlan:
    """The plan of one film: its frame total and units, the decode errors, and the completeness of the source
    (``status`` ok/partial, ``warnings``, ``message``) as the single-process run reports it."""

    unit_frames: int
    total: int
    units: tuple[Unit, ...]
    decode_errors: tuple[str, ...]
    status: str
    warnings: tuple[str, ...]
    message: str
    video: bool

    def to_dict(self) -> dict:
        """The JSON-able form saved as ``plan.json`` (with ``version``: ``PLAN_VERSION``)."""
        return {"version": PLAN_VERSION, "unit_frames": self.unit_frames, "total": self.total,
                "units": [u.to_dict() for u in self.units], "decode_errors": list(self.decode_errors),
                "status": self.status, "warnings": list(self.warnings), "message": self.message, "video": self.video}

    @classmethod
    def from_dict(cls, data: dict) -> FilePlan:
        """The plan :meth:`to_dict` wrote; ValueError for another ``PLAN_VERSION``, KeyError/TypeError when a
        field is missing or malformed."""
        if data.get("version") != PLAN_VERSION:
            raise ValueError(f"plan version {data.get('version')!r}, expected {PLAN_VERSION}")
        return cls(unit_frames=int(data["unit_frames"]), total=int(data["total"]),
                   units=tuple(Unit(**u) for u in data["units"]), decode_errors=tuple(data["decode_errors"]),
                   status=data["status"], warnings=tuple(data["warnings"]), message=data["message"],
                   video=bool(data["video"]))


def plan_part(src: str, cfg: ConvertConfig, start_pts: int | None, end_pts: int | None) -> PlanPart:
    """The planning pass over the frames with ``start_pts <= pts < end_pts`` (None: from the first frame / to the
    last). The reader's exact seek presents the frames from ``start_pts`` on as the uninterrupted decode does, so
    the parts join frame for frame."""
    from ..io.reader import VideoReader, open_input

    reader = open_input(src, deinterlace=cfg.input.deinterlace)
    try:
        histograms, pts = scan(reader.frames(start_pts=start_pts), end_pts)
    finally:
        reader.close()
    return PlanPart(histograms=histograms, pts=pts, decode_errors=list(reader.decode_errors),
                    lost=getattr(reader, "lost_frames", 0), info=reader.info, video=isinstance(reader, VideoReader))


def parts_join(parts: Sequence[PlanPart]) -> bool:
    """The parts follow each other: none repeats or skips past its successor's first frame."""
    return all(not (before.pts and after.pts) or before.pts[-1] < after.pts[0]
               for before, after in zip(parts[:-1], parts[1:], strict=True))


def join_plan(parts: Sequence[PlanPart], cfg: ConvertConfig, unit_frames: int) -> FilePlan | None:
    """The plan of a film from its planning parts in order; None when the parts do not join (:func:`parts_join`)."""
    return _plan_of(parts, cfg, unit_frames) if parts_join(parts) else None


def plan_file(src: str, cfg: ConvertConfig, unit_frames: int) -> FilePlan:
    """The planning pass of one input in one piece (see :func:`join_plan`)."""
    return _plan_of([plan_part(src, cfg, None, None)], cfg, unit_frames)


def _plan_of(parts: Sequence[PlanPart], cfg: ConvertConfig, unit_frames: int) -> FilePlan:
    histograms = [h for part in parts for h in part.histograms]
    pts = [p for part in parts for p in part.pts]
    info = parts[0].info
    total, units = units_of_scan(histograms, pts, cfg, unit_frames, fps=info.fps)
    errors = [e for part in parts for e in part.decode_errors]
    status, warnings, message = completeness_of(info, errors, sum(part.lost for part in parts), total)
    return FilePlan(unit_frames=unit_frames, total=total, units=tuple(units), decode_errors=tuple(errors),
                    status=status, warnings=tuple(info.warnings) + tuple(warnings), message=message,
                    video=parts[0].video)


def plan_ranges(src: Path, cfg: ConvertConfig, parts: int | None,
                nodes: int) -> list[tuple[int | None, int | None]]:
    """The pts ranges of the planning pass of ``src``: ``parts`` of them, or (None) one per ``PLAN_PART_FRAMES``
    frames, at most one per node (on one machine the decoder's threads already use every core: the parts would
    only add their seek margins); one for an image sequence or a source without a duration."""
    from ..io.reader import VideoReader, open_input

    with open_input(src, deinterlace=cfg.input.deinterlace) as reader:
        if not isinstance(reader, VideoReader):
            return [(None, None)]
        info = reader.info
    if parts is None:
        parts = min(nodes, -(-(info.frame_count or 0) // PLAN_PART_FRAMES))
    return scan_ranges(info, max(1, parts))


def save_plan(folder: Path, plan: FilePlan) -> None:
    """Write ``plan.json`` in ``folder`` durably (a temporary file replaced)."""
    tmp = folder / (PLAN_NAME + ".tmp")
    tmp.write_text(json.dumps(plan.to_dict()), encoding="utf-8")
    replace_durably(tmp, folder / PLAN_NAME)


def saved_plan(folder: Path, unit_frames: int) -> FilePlan | None:
    """The plan saved in ``folder`` for ``unit_frames``; None when there is none to reuse (missing, unreadable,
    another ``PLAN_VERSION``, planned for another ``unit_frames``): the film is planned again."""
    try:
        data = json.loads((folder / PLAN_NAME).read_text(encoding="utf-8"))
        plan = FilePlan.from_dict(data)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return plan if plan.unit_frames == unit_frames else None
