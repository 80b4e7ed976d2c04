"""Shot stage: cut detection on small RGB thumbnails ("cut probes").

A probe is a small (h, w, 3) uint8 RGB thumbnail of the frame (:data:`PROBE_SIZE`). Its colour distribution is
a joint 4×4×4 RGB histogram (64 bins, normalised to sum 1); the distance of two probes is the total-variation
distance of their histograms, 0.5·Σ|p − q| ∈ [0, 1]. A cut is declared when the distance to the previous frame
exceeds ``TemporalConfig.cut_threshold`` (default 0.35: more than a third of the pixels changed colour bin).
Histograms ignore motion and small objects, so camera moves and depth-model jitter do not fire it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from .records import DepthRecord, ShotRecord

BINS_PER_CHANNEL = 4
PROBE_SIZE = (64, 36)  # (width, height) of the thumbnail the detector compares
STATE_VERSION = 1


def probe_histogram(probe: np.ndarray) -> np.ndarray:
    """Joint RGB histogram (64,) float64 of a (h, w, 3) uint8 thumbnail, summing to 1."""
    if not isinstance(probe, np.ndarray) or probe.ndim != 3 or probe.shape[2] != 3 or probe.dtype != np.uint8:
        raise ValueError(f"cut_probe must be a small (h, w, 3) uint8 RGB thumbnail, got {type(probe).__name__} "
                         f"{getattr(probe, 'shape', None)} {getattr(probe, 'dtype', None)}")
    if probe.shape[0] * probe.shape[1] == 0:
        raise ValueError("cut_probe must not be empty")
    levels = probe.reshape(-1, 3).astype(np.int64) * BINS_PER_CHANNEL // 256
    index = (levels[:, 0] * BINS_PER_CHANNEL + levels[:, 1]) * BINS_PER_CHANNEL + levels[:, 2]
    hist = np.bincount(index, minlength=BINS_PER_CHANNEL**3).astype(np.float64)
    return hist / hist.sum()


def histogram_distance(first: np.ndarray, second: np.ndarray) -> float:
    """Total-variation distance in [0, 1] of two normalised histograms."""
    return float(0.5 * np.abs(np.asarray(first) - np.asarray(second)).sum())


def frame_probe(rgb: np.ndarray) -> np.ndarray:
    """The cut probe of a full (H, W, 3) uint8 frame (area-averaged thumbnail); a uint16 frame is probed on its
    8-bit view (``rgb >> 8``), so that its cuts are those of the 8-bit path."""
    import cv2

    if rgb.dtype == np.uint16:
        rgb = (rgb >> 8).astype(np.uint8)

    return cv2.resize(rgb, PROBE_SIZE, interpolation=cv2.INTER_AREA)


class ShotDetector:
    """Numbers the shots of a stream of records; a cut starts a new shot.

    Args:
        threshold: cut threshold on the histogram distance of consecutive frames.
        state: a ``ShotRecord.state`` to continue from (resume), or None for the start of a video.
        first_shot: the number of the first shot (a cluster unit starting at a later shot of the film).
    """

    def __init__(self, threshold: float, state: dict | None = None, first_shot: int = 0):
        if not 0 < threshold <= 1:
            raise ValueError(f"threshold must be in (0, 1], got {threshold}")
        self.threshold = threshold
        self._previous: np.ndarray | None = None
        self._shot = first_shot
        if state is not None:
            if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
                raise ValueError(f"shot state must come from a ShotRecord (version {STATE_VERSION}), got {state!r:.200}")
            self._previous = np.asarray(state["histogram"], dtype=np.float64)
            self._shot = int(state["shot"])

    def detect(self, histogram: np.ndarray) -> tuple[int, bool, dict]:
        """(shot, new_shot, state after this frame) for the next frame's probe histogram."""
        new_shot = self._previous is None
        if self._previous is not None and histogram_distance(histogram, self._previous) > self.threshold:
            self._shot += 1
            new_shot = True
        self._previous = histogram
        return self._shot, new_shot, {"version": STATE_VERSION, "histogram": histogram.tolist(), "shot": self._shot}

    def __call__(self, records: Iterable[DepthRecord]) -> Iterator[ShotRecord]:
        for rec in records:
            histogram = probe_histogram(frame_probe(rec.frame.rgb if rec.rgb8 is None else rec.rgb8))
            shot, new_shot, state = self.detect(histogram)
            yield ShotRecord(rec.frame, rec.raw, shot, new_shot, histogram, state)
