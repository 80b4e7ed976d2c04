"""Depth stage: batches of frames through a :class:`~mono2stereo_conv.depth.base.DepthSource`.

Depth sources take (H, W, 3) uint8 RGB. A uint16 frame (high bit depth, 0..65535) is given to them as its 8-bit
view ``rgb >> 8`` (:func:`eight_bit_view`, made once per frame and kept on the record for the shot detector), so
depth, cuts and statistics are those of the 8-bit path.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from ..depth.base import DepthSource, DisparityFrame
from ..io.types import Frame
from .records import DepthRecord


def eight_bit_view(rgb: np.ndarray) -> np.ndarray:
    """The uint8 view of a uint8 (itself) or uint16 (its high byte) RGB frame."""
    if rgb.dtype == np.uint8:
        return rgb
    if rgb.dtype != np.uint16:
        raise ValueError(f"frames must be uint8 or uint16 RGB, got {rgb.dtype}")
    return (rgb >> 8).astype(np.uint8)


class DepthStage:
    """Runs the source on consecutive batches of ``source.batch_size`` frames of one size, in display order."""

    def __init__(self, source: DepthSource):
        self.source = source

    def __call__(self, frames: Iterable[Frame]) -> Iterator[DepthRecord]:
        batch: list[Frame] = []
        size = max(1, self.source.batch_size)
        for frame in frames:
            if batch and frame.rgb.shape != batch[0].rgb.shape:  # photos: one model call per run of one size
                yield from self._predict(batch)
                batch = []
            batch.append(frame)
            if len(batch) >= size:
                yield from self._predict(batch)
                batch = []
        if batch:
            yield from self._predict(batch)

    def _predict(self, batch: list[Frame]) -> Iterator[DepthRecord]:
        views = [eight_bit_view(f.rgb) for f in batch]
        preds = self.source.predict(views, [f.index for f in batch])
        if len(preds) != len(batch):
            raise RuntimeError(f"depth source {self.source.name} returned {len(preds)} maps for {len(batch)} frames")
        for frame, view, pred in zip(batch, views, preds, strict=True):
            if not isinstance(pred, DisparityFrame):
                raise TypeError(f"depth source returned {type(pred).__name__}, expected DisparityFrame")
            yield DepthRecord(frame, pred, None if view is frame.rgb else view)
