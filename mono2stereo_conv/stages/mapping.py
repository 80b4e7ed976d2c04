"""Mapping stage: raw disparity + smoothed statistics -> pixel disparity at the output frame's size.

The comfort model (:mod:`mono2stereo_conv.synthesis.strength`) gives each frame a zero-parallax shift and a
depth-budget gain from the smoothed statistics. This stage also limits how fast those two may change within a
shot, because a quickly changing vergence demand is itself a cause of discomfort: the horizontal image shift by
at most ``MAX_SHIFT_STEP_PCT`` % of the width per frame (about 1 % per second at 24 fps), the gain by at most
``MAX_GAIN_STEP`` relative per frame. A cut takes the new shot's values at once. Within the ramp the hard
limits still hold (the map is clipped to them).

Resume: each record's ``state["mapping"]`` holds the limited shift and gain of its frame (and the robust range
``s_low``/``s_high`` before the fit, which the depth script reads).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator

import cv2
import numpy as np

from ..config import StereoConfig
from ..synthesis.strength import ComfortMap, StereoMapper
from .records import DisparityRecord, StatsRecord

MAX_SHIFT_STEP_PCT = 0.04
MAX_GAIN_STEP = 0.02
STATE_VERSION = 1


def resize_disparity(disparity: np.ndarray, frame_size: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of a (h, w) disparity map to ``frame_size`` = (H, W); values are not rescaled."""
    height, width = frame_size
    if disparity.shape == (height, width):
        return disparity.astype(np.float32, copy=False)
    return cv2.resize(disparity.astype(np.float32, copy=False), (width, height), interpolation=cv2.INTER_LINEAR)


def _approach(previous: float, target: float, step: float) -> float:
    return previous + min(max(target - previous, -step), step)


class DisparityMapping:
    """Resizes each source map to the frame and maps it to pixels with :class:`StereoMapper`.

    Args:
        stereo: the stereo-strength and comfort settings.
        frame_size: (H, W) of the output frames; None takes each record's frame size.
        state: a ``DisparityRecord.state["mapping"]`` to continue from (resume), or None.
    """

    def __init__(self, stereo: StereoConfig, frame_size: tuple[int, int] | None = None, state: dict | None = None):
        if frame_size is not None and (len(frame_size) != 2 or min(frame_size) <= 0):
            raise ValueError(f"frame_size must be (height, width) > 0, got {frame_size!r}")
        self.stereo = stereo
        self.frame_size = tuple(frame_size) if frame_size is not None else None
        self._mappers: dict[tuple[int, StereoConfig], StereoMapper] = {}
        self.grading = None  # a grading.Grading with per-shot overrides (set by the converter), or None
        self.fps: float | None = None  # the video's frame rate, for the overrides' time ranges
        self._current = stereo  # the stereo settings of the record being mapped (the film's, or its shot's)
        self._last: dict | None = None  # {"shift_px", "gain", "width"} of the previous frame, or None after a cut
        if state is not None:
            if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
                raise ValueError(f"mapping state must come from a DisparityRecord (version {STATE_VERSION}), "
                                 f"got {state!r:.200}")
            self._last = state["last"]

    def state(self) -> dict:
        return {"version": STATE_VERSION, "last": dict(self._last) if self._last is not None else None}

    def _mapper(self, width: int) -> StereoMapper:
        key = (width, self._current)
        if key not in self._mappers:
            self._mappers[key] = StereoMapper(self._current, width)
        return self._mappers[key]

    def _select(self, rec: StatsRecord) -> bool:
        """Take the record's shot's settings (``--shots``); returns whether the shot is graded 2d."""
        from ..grading import frame_time

        entry = self.grading.entry(rec.shot, frame_time(rec.frame, self.fps)) if self.grading else None
        self._current = self.stereo if entry is None else entry.stereo(self.stereo, rec.raw.metric)
        return entry is not None and entry.two_d

    def comfort(self, rec: StatsRecord, width: int) -> ComfortMap:
        """The frame's comfort map after the per-frame rate limits (updates the stage's state)."""
        target = self._mapper(width).comfort(rec.stats, rec.raw.metric)
        last = self._last
        if rec.new_shot or last is None or last["width"] != width:
            chosen = target
        else:
            gain = _approach(last["gain"], target.gain, MAX_GAIN_STEP * max(last["gain"], 1e-6))
            shift = _approach(last["shift_px"], target.gain * target.s0, MAX_SHIFT_STEP_PCT / 100.0 * width)
            chosen = dataclasses.replace(target, gain=gain, s0=shift / gain if gain > 0 else target.s0)
        self._last = {"shift_px": chosen.shift_px, "gain": chosen.gain, "width": width,
                      "s_low": chosen.s_low, "s_high": chosen.s_high}  # the robust range, for the depth script
        return chosen

    def map(self, rec: StatsRecord) -> np.ndarray:
        size = self.frame_size or rec.frame.rgb.shape[:2]
        full = resize_disparity(rec.raw.disparity, size)
        return self._mapper(int(size[1]))(full, rec.stats, rec.raw.metric, self.comfort(rec, int(size[1])))

    def __call__(self, records: Iterable[StatsRecord]) -> Iterator[DisparityRecord]:
        for rec in records:
            two_d = self._select(rec)
            disparity = self.map(rec)
            if two_d:  # both eyes the source: no disparity at all (the warp by 0 is the identity)
                disparity = disparity * 0
            yield DisparityRecord(rec.frame, disparity, rec.new_shot, {**rec.state, "mapping": self.state()})
