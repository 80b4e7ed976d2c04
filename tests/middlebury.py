"""Middlebury ground truth for warping: one definition for the tests and ``benchmarks/bench_steadiness.py``."""

from __future__ import annotations

import numpy as np


def motorcycle_disparity(ground_truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Middlebury GT (non-finite = unknown) -> finite float32 disparity for warping (each unknown pixel takes the
    farther, smaller, of its nearest known row neighbours; a row with none known stays non-finite) and the mask
    of known pixels."""
    known = np.isfinite(ground_truth)
    height, width = ground_truth.shape
    cols = np.arange(width)[None, :]
    left_col = np.maximum.accumulate(np.where(known, cols, -1), axis=1)
    right_col = np.minimum.accumulate(np.where(known, cols, width)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(height)[:, None].repeat(width, 1)
    from_left = np.where(left_col >= 0, ground_truth[rows, np.clip(left_col, 0, width - 1)], np.inf)
    from_right = np.where(right_col < width, ground_truth[rows, np.clip(right_col, 0, width - 1)], np.inf)
    filled = np.where(known, ground_truth, np.minimum(from_left, from_right))
    return filled.astype(np.float32), known
