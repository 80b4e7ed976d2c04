"""Synthesis stage of the temporal fill: each frame's view synthesised with the frames around it in its shot.

Frame t is synthesised once the records of t+1 ... t+k (``fill.temporal_frames`` = k) have arrived, or a cut or the
end came first; it sees the left views and disparities of t-k ... t+k of its own shot (never across a cut) with
the optical flows between t and each of them (:mod:`mono2stereo_conv.synthesis.temporal_fill`). Output lags input by
k more frames than the statistics' window.

Memory: at most 2k + 1 records (frame and output-size disparity) and their flow pictures, plus the flow fields (float16,
on the flow grid) of the pairs of frames in the window: about 0.4 GB at 1080p with k = 8.

Resume: the look-back is rebuilt, not stored. Each output's ``state["temporal_fill"]`` names the first frame of the
look-back a continuation needs (``index``, ``pts``) and the analysis state just before it (``state``); the engine
decodes from there (:meth:`~mono2stereo_conv.converter.StereoConverter.resume_plan`) and the stage emits from the
resume frame on (``emit_from``), so the continuation sees exactly the frames the uninterrupted run saw.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator

import numpy as np

from ..config import FillConfig, StereoConfig
from ..synthesis.temporal_fill import Neighbour, dense_flow, flow_image, temporal_fill
from .records import DisparityRecord, StereoFrame


class _Entry:
    def __init__(self, rec: DisparityRecord, before: dict | None, shot: int, flow_width: int):
        self.rec, self.before, self.shot = rec, before, shot
        self.grey = flow_image(rec.frame.rgb, flow_width)


class TemporalViewSynthesis:
    """Args: stereo settings (``symmetric``), the fill settings (``temporal_frames``, ``temporal_flow_width``), the
    analysis state before the first record (resume; None at the start) and the first display index to emit."""

    def __init__(self, stereo: StereoConfig, fill: FillConfig, state: dict | None = None, emit_from: int = 0):
        self.stereo, self.k, self.flow_width = stereo, fill.temporal_frames, fill.temporal_flow_width
        # a StereoFrame's state carries its own look-back entry: not part of the analysis state
        self.state = None if state is None else {k: v for k, v in state.items() if k != "temporal_fill"}
        self.emit_from = emit_from
        self._flows: dict[tuple[int, int], np.ndarray] = {}

    def __call__(self, records: Iterable[DisparityRecord]) -> Iterator[StereoFrame]:
        window: deque[_Entry] = deque()  # past (at most k of the shot) + the frame to emit + look-ahead
        position, shot, before = 0, 0, self.state  # position: index in window of the next frame to emit
        for rec in records:
            if rec.frame.rgb.dtype != np.uint8:
                raise ValueError("the temporal fill works on 8-bit frames")
            if rec.new_shot and window:
                while position < len(window):  # flush the old shot
                    yield from self._emit(window, position)
                    position += 1
                shot += 1
                window.clear()
                self._flows.clear()
                position = 0
            window.append(_Entry(rec, before, shot, self.flow_width))
            before = rec.state
            while len(window) - position > self.k:
                yield from self._emit(window, position)
                position += 1
                while position > self.k:
                    window.popleft()
                    position -= 1
                    self._drop(window[0].rec.frame.index)
        while position < len(window):
            yield from self._emit(window, position)
            position += 1

    def _drop(self, first: int) -> None:
        for key in [key for key in self._flows if min(key) < first]:
            del self._flows[key]

    def _flow(self, a: _Entry, b: _Entry) -> np.ndarray:
        key = (a.rec.frame.index, b.rec.frame.index)
        if key not in self._flows:
            self._flows[key] = dense_flow(a.grey, b.grey).astype(np.float16)  # half the memory; ample precision
        return self._flows[key]

    def _emit(self, window: deque[_Entry], position: int) -> Iterator[StereoFrame]:
        entry = window[position]
        rec = entry.rec
        if rec.frame.index < self.emit_from:
            return
        neighbours = [Neighbour(i - position, e.rec.frame.rgb, e.rec.disparity, self._flow(entry, e),
                                self._flow(e, entry))
                      for i, e in enumerate(window) if i != position and abs(i - position) <= self.k]
        left_view, right_view = self._pair(rec, neighbours)
        first = window[max(0, position + 1 - self.k)]  # the look-back of the frame after this one
        lookback = {"index": first.rec.frame.index, "pts": first.rec.frame.pts, "state": first.before}
        yield StereoFrame(rec.frame, left_view, right_view, rec.disparity, {**rec.state, "temporal_fill": lookback})

    def _pair(self, rec: DisparityRecord, neighbours: list[Neighbour]) -> tuple[np.ndarray, np.ndarray]:
        """The stereo pair, as :func:`~mono2stereo_conv.synthesis.synthesize_pair` makes it (symmetric: each eye
        by half, the left eye on the mirrored frame)."""
        left, disparity = rec.frame.rgb, rec.disparity
        if not self.stereo.symmetric:
            return left, temporal_fill(left, disparity, neighbours)[0]
        half = disparity * np.float32(0.5)
        halved = [Neighbour(n.offset, n.left, n.disparity * np.float32(0.5), n.flow_to, n.flow_back)
                  for n in neighbours]
        right = temporal_fill(left, half, halved)[0]
        mirrored = temporal_fill(np.ascontiguousarray(left[:, ::-1]), np.ascontiguousarray(half[:, ::-1]),
                                 [n.mirrored() for n in halved])[0]
        return np.ascontiguousarray(mirrored[:, ::-1]), right
