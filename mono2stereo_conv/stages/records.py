"""The records that flow between the stages (see :mod:`mono2stereo_conv.stages`).

Every record keeps its source :class:`~mono2stereo_conv.io.reader.Frame` (pixels, display index, pts). States
are JSON-able dicts, as of right after the record's frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..depth.base import DisparityFrame
from ..io.types import Frame
from ..synthesis.strength import ScaleStats


@dataclass(frozen=True)
class DepthRecord:
    frame: Frame
    raw: DisparityFrame  # the depth source's output, at its own resolution
    rgb8: np.ndarray | None = None  # the 8-bit view the source saw, when the frame is uint16 (for the shot probe)


@dataclass(frozen=True)
class ShotRecord:
    frame: Frame
    raw: DisparityFrame
    shot: int  # 0, 1, ... since the start (or the resume point)
    new_shot: bool  # first frame of a shot (a cut, or the start)
    histogram: np.ndarray  # (64,) colour histogram of the cut probe
    state: dict  # shot detector state after this frame


@dataclass(frozen=True)
class StatsRecord:
    frame: Frame
    raw: DisparityFrame
    shot: int
    new_shot: bool
    stats: ScaleStats  # smoothed over the look-ahead window and the shot's EMA
    state: dict  # {"shots": ..., "statistics": ...} after this frame


@dataclass(frozen=True)
class DisparityRecord:
    frame: Frame
    disparity: np.ndarray  # (H, W) float32 pixel disparity of the output frame (synthesis convention)
    new_shot: bool
    state: dict


@dataclass(frozen=True)
class StereoFrame:
    """One output: the two views, the disparity used (pixels, (H, W) float32) and the source frame."""

    frame: Frame
    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    state: dict  # resume state of every stage right after this frame

    @property
    def index(self) -> int:
        return self.frame.index
