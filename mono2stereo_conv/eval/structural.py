"""Structural-degradation measures of a patch-token map, as the StereoVGGT paper defines them (its appendix on
structural degradation: PCA-SSIM and the Boundary F-score).

Two measures of how much image structure a backbone's patch tokens keep:

(a) **PCA-SSIM**: the tokens ``(h, w, C)`` are projected on their first 3 principal components, each component is
    min-max normalised to 0–255 and the result is compared with the input image by the Mono2Stereo SSIM
    (window 7, per channel). By default the image is resized to the token grid (``cv2.INTER_AREA``), so that no
    interpolation invents structure the tokens do not have; ``compare_at="image"`` instead upsamples the PCA
    image (bilinear) to the image size. Principal components have an arbitrary sign; we fix it as
    scikit-learn's ``svd_flip`` does (the largest-magnitude loading of each component is positive), and
    ``sign_invariant=True`` picks, per channel, the orientation with the higher SSIM.

(b) **Boundary F-score** between feature boundaries and disparity boundaries:

    * features are L2-normalised per location; boundary strength = mean L2 distance to the 4-neighbours (at
      the border, the mean over the neighbours that exist); boundary = strength > its 75th percentile;
    * the GT disparity is downsampled to the feature grid by an area mean over its valid pixels (cells with
      no valid pixel are invalid); boundary = gradient magnitude (``np.gradient``, central differences) > its
      75th percentile over the cells where it is defined;
    * a predicted boundary cell is correct when a GT boundary cell lies at a Euclidean distance **strictly
      less than** r = 3 cells (the paper's ``min_q ‖p − q‖₂ < r``; ``scipy.ndimage.distance_transform_edt``),
      and a GT boundary cell is recalled when a predicted one lies closer than r; precision and recall are
      measured over the valid cells only;
    * ``F = 2PR / (P + R)``; P is 0 when nothing is predicted, R is 0 when there is no GT boundary, F is 0
      when P + R = 0 (the IoU-of-empty-sets convention of the conversion metrics).

    With 25 % of the cells marked on both sides and r = 3, boundaries placed at random already score high
    (F ≈ 0.75 on a 37×55 grid of the Middlebury Motorcycle), so :func:`chance_fscore` gives that floor for the
    same GT and the same number of predicted cells; report it next to F.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np
from scipy import ndimage

from .metrics import SSIM_WIN_SIZE, check_rgb_uint8, skimage_ssim, valid_disparity_mask

BOUNDARY_PERCENTILE = 75.0
BOUNDARY_RADIUS = 3.0
COMPARE_AT = ("grid", "image")


def _check_tokens(tokens: np.ndarray) -> np.ndarray:
    tokens = np.asarray(tokens)
    if tokens.ndim != 3 or tokens.shape[0] < 1 or tokens.shape[1] < 1 or tokens.shape[2] < 1:
        raise ValueError(f"`tokens` must be a (h, w, C) patch-token map, got shape {tokens.shape}")
    if not np.isfinite(tokens).all():
        raise ValueError("`tokens` contains non-finite values")
    return tokens.astype(np.float64)


def pca_rgb(tokens: np.ndarray) -> np.ndarray:
    """First 3 principal components of a token map as an RGB uint8 image.

    Args:
        tokens: (h, w, C) patch tokens.

    Returns:
        (h, w, 3) uint8; channel k is component k min-max normalised to 0–255 (a constant component is 0).
        Components beyond the rank of the tokens (C < 3, or constant tokens) are 0.
    """
    tokens = _check_tokens(tokens)
    h, w, c = tokens.shape
    flat = tokens.reshape(-1, c)
    centred = flat - flat.mean(axis=0, keepdims=True)
    u, singular, _ = np.linalg.svd(centred, full_matrices=False)
    projected = np.zeros((flat.shape[0], 3))
    rank = min(3, u.shape[1])
    for k in range(rank):
        if singular[k] <= 1e-12 * max(singular[0], 1e-300):
            continue
        column = u[:, k] * singular[k]
        # svd_flip: the entry of largest magnitude is positive, so the output does not depend on LAPACK's sign.
        if column[np.argmax(np.abs(column))] < 0:
            column = -column
        projected[:, k] = column
    low = projected.min(axis=0, keepdims=True)
    span = projected.max(axis=0, keepdims=True) - low
    normalised = np.where(span > 0, (projected - low) / np.where(span > 0, span, 1.0), 0.0)
    return np.round(normalised * 255.0).astype(np.uint8).reshape(h, w, 3)


@dataclass(frozen=True)
class PcaSsim:
    """SSIM between an image and the PCA image of its tokens, with the resolution it was measured at."""

    ssim: float
    height: int
    width: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def pca_ssim(
    image: np.ndarray, tokens: np.ndarray, *, compare_at: str = "grid", sign_invariant: bool = False
) -> PcaSsim:
    """SSIM (window 7, per channel, data range 255) between ``image`` and :func:`pca_rgb` of ``tokens``.

    Args:
        image: RGB uint8 (H, W, 3) input image.
        tokens: (h, w, C) patch tokens of that image.
        compare_at: ``"grid"`` (image area-resized to (h, w), default) or ``"image"`` (PCA bilinear-resized
            to (H, W)).
        sign_invariant: choose per channel between the component and its negation, keeping the higher SSIM.
    """
    check_rgb_uint8("image", image)
    if compare_at not in COMPARE_AT:
        raise ValueError(f"`compare_at` must be one of {COMPARE_AT}, got {compare_at!r}")
    pca = pca_rgb(tokens)
    h, w = pca.shape[:2]
    if compare_at == "grid":
        reference = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
    else:
        reference = image
        pca = cv2.resize(pca, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_LINEAR)
    if min(reference.shape[:2]) < SSIM_WIN_SIZE:
        raise ValueError(
            f"PCA-SSIM needs at least {SSIM_WIN_SIZE}x{SSIM_WIN_SIZE} cells, got {reference.shape[:2]}; "
            "use compare_at='image'"
        )
    structural_similarity = skimage_ssim()

    def channel_ssim(a: np.ndarray, b: np.ndarray) -> float:
        return float(structural_similarity(a, b, win_size=SSIM_WIN_SIZE, data_range=255))

    if sign_invariant:
        per_channel = [
            max(channel_ssim(pca[..., k], reference[..., k]), channel_ssim(255 - pca[..., k], reference[..., k]))
            for k in range(3)
        ]
        value = float(np.mean(per_channel))
    else:
        value = float(structural_similarity(pca, reference, win_size=SSIM_WIN_SIZE, channel_axis=2, data_range=255))
    return PcaSsim(ssim=value, height=int(reference.shape[0]), width=int(reference.shape[1]))


# --------------------------------------------------------------------------------------------------------------
# Boundary F-score


def feature_boundary_strength(tokens: np.ndarray) -> np.ndarray:
    """Mean L2 distance of each L2-normalised token to its 4-neighbours, (h, w) float64."""
    tokens = _check_tokens(tokens)
    norms = np.linalg.norm(tokens, axis=2, keepdims=True)
    unit = tokens / np.where(norms > 0, norms, 1.0)
    h, w = unit.shape[:2]
    total = np.zeros((h, w))
    count = np.zeros((h, w))
    vertical = np.linalg.norm(unit[1:] - unit[:-1], axis=2)  # (h-1, w): between rows y and y+1
    horizontal = np.linalg.norm(unit[:, 1:] - unit[:, :-1], axis=2)  # (h, w-1)
    total[1:] += vertical
    total[:-1] += vertical
    count[1:] += 1
    count[:-1] += 1
    total[:, 1:] += horizontal
    total[:, :-1] += horizontal
    count[:, 1:] += 1
    count[:, :-1] += 1
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)


def _above_percentile(values: np.ndarray, valid: np.ndarray, percentile: float) -> np.ndarray:
    if not valid.any():
        return np.zeros(values.shape, dtype=bool)
    threshold = np.percentile(values[valid], percentile)
    return valid & (values > threshold)


def feature_boundaries(tokens: np.ndarray, *, percentile: float = BOUNDARY_PERCENTILE) -> np.ndarray:
    """Feature boundary map (h, w) bool: boundary strength above its ``percentile``-th percentile."""
    strength = feature_boundary_strength(tokens)
    return _above_percentile(strength, np.ones(strength.shape, dtype=bool), percentile)


def downsample_disparity(disparity: np.ndarray, grid_hw: tuple[int, int]) -> np.ndarray:
    """Area mean of the valid (finite, > 0) disparity over each cell of a (h, w) grid; NaN where none is valid.

    Cell (i, j) covers source rows ``[i·H/h, (i+1)·H/h)`` and columns ``[j·W/w, (j+1)·W/w)`` (pixel areas
    weighted by overlap, as ``cv2.INTER_AREA``).
    """
    disparity = np.asarray(disparity, dtype=np.float64)
    if disparity.ndim != 2:
        raise ValueError(f"`disparity` must be (H, W), got {disparity.shape}")
    h, w = int(grid_hw[0]), int(grid_hw[1])
    if h < 1 or w < 1:
        raise ValueError(f"`grid_hw` must be positive, got {grid_hw}")
    valid = valid_disparity_mask(disparity)
    values = np.where(valid, disparity, 0.0)
    rows = _overlap_matrix(disparity.shape[0], h)
    cols = _overlap_matrix(disparity.shape[1], w)
    weighted_sum = rows @ values @ cols.T
    weight = rows @ valid.astype(np.float64) @ cols.T
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(weight > 0, weighted_sum / np.where(weight > 0, weight, 1.0), np.nan)


def _overlap_matrix(source: int, target: int) -> np.ndarray:
    """(target, source) matrix of the overlap length between target cell i and source pixel k."""
    edges = np.arange(target + 1) * (source / target)
    starts = np.arange(source)
    low = np.maximum(edges[:-1, None], starts[None, :])
    high = np.minimum(edges[1:, None], starts[None, :] + 1)
    return np.clip(high - low, 0.0, None)


def disparity_boundaries(
    disparity: np.ndarray, grid_hw: tuple[int, int], *, percentile: float = BOUNDARY_PERCENTILE
) -> tuple[np.ndarray, np.ndarray]:
    """GT disparity boundaries on the feature grid.

    Returns:
        (boundaries, valid): (h, w) bool maps; ``valid`` marks the cells where the gradient is defined.
    """
    small = downsample_disparity(disparity, grid_hw)
    if small.shape[0] < 2 or small.shape[1] < 2:
        raise ValueError(f"the feature grid must be at least 2x2 to take a gradient, got {small.shape}")
    grad_y, grad_x = np.gradient(small)
    magnitude = np.hypot(grad_x, grad_y)
    valid = np.isfinite(magnitude)
    return _above_percentile(np.where(valid, magnitude, 0.0), valid, percentile), valid


@dataclass(frozen=True)
class BoundaryScore:
    """Precision, recall and F-score of predicted boundaries against GT boundaries."""

    precision: float
    recall: float
    fscore: float
    predicted: int
    ground_truth: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def boundary_fscore(
    predicted: np.ndarray,
    ground_truth: np.ndarray,
    *,
    radius: float = BOUNDARY_RADIUS,
    valid: np.ndarray | None = None,
) -> BoundaryScore:
    """Boundary F-score with a distance tolerance.

    Args:
        predicted: (h, w) bool predicted boundary map.
        ground_truth: (h, w) bool GT boundary map.
        radius: a boundary cell matches when a cell of the other map lies at a Euclidean distance strictly less
            than this (``< r``, as the paper); must be > 0.
        valid: optional (h, w) bool map; cells outside it are ignored on both sides.
    """
    predicted = np.asarray(predicted, dtype=bool)
    ground_truth = np.asarray(ground_truth, dtype=bool)
    if predicted.shape != ground_truth.shape or predicted.ndim != 2:
        raise ValueError(
            f"`predicted` {predicted.shape} and `ground_truth` {ground_truth.shape} must be equal (h, w) maps"
        )
    if not radius > 0:
        raise ValueError(f"`radius` must be > 0 (a cell matches at a distance < radius), got {radius}")
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != predicted.shape:
            raise ValueError(f"`valid` must have shape {predicted.shape}, got {valid.shape}")
        predicted = predicted & valid
        ground_truth = ground_truth & valid
    n_pred = int(predicted.sum())
    n_gt = int(ground_truth.sum())
    precision = float(np.mean(_distance_to(ground_truth)[predicted] < radius)) if n_pred and n_gt else 0.0
    recall = float(np.mean(_distance_to(predicted)[ground_truth] < radius)) if n_pred and n_gt else 0.0
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return BoundaryScore(precision=precision, recall=recall, fscore=fscore, predicted=n_pred, ground_truth=n_gt)


def _distance_to(boundary: np.ndarray) -> np.ndarray:
    """Euclidean distance of every cell to the nearest True cell of ``boundary`` (which must have one)."""
    return ndimage.distance_transform_edt(~boundary)


def feature_disparity_fscore(
    tokens: np.ndarray,
    disparity: np.ndarray,
    *,
    radius: float = BOUNDARY_RADIUS,
    percentile: float = BOUNDARY_PERCENTILE,
) -> BoundaryScore:
    """Boundary F-score of a token map's feature boundaries against the GT disparity's boundaries.

    Args:
        tokens: (h, w, C) patch tokens of the left image.
        disparity: (H, W) GT disparity at image resolution; NaN, inf and values ≤ 0 are invalid.
        radius: match tolerance in grid cells (3; a match needs a distance < radius).
        percentile: boundary threshold percentile for both maps (75).
    """
    tokens = _check_tokens(tokens)
    predicted = feature_boundaries(tokens, percentile=percentile)
    ground_truth, valid = disparity_boundaries(disparity, tokens.shape[:2], percentile=percentile)
    return boundary_fscore(predicted, ground_truth, radius=radius, valid=valid)


def chance_fscore(
    ground_truth: np.ndarray,
    n_predicted: int,
    *,
    valid: np.ndarray | None = None,
    radius: float = BOUNDARY_RADIUS,
    trials: int = 8,
    seed: int = 0,
) -> float:
    """Mean F-score of ``n_predicted`` boundary cells placed uniformly at random among the valid cells.

    Args:
        ground_truth: (h, w) bool GT boundary map.
        n_predicted: how many cells the random prediction marks (that of the prediction being judged).
        valid: optional (h, w) bool map of the cells that count (default: all).
        radius: match tolerance, as in :func:`boundary_fscore`.
        trials: random draws averaged.
        seed: seed of ``numpy.random.default_rng``.
    """
    ground_truth = np.asarray(ground_truth, dtype=bool)
    valid = np.ones(ground_truth.shape, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if trials < 1:
        raise ValueError(f"`trials` must be >= 1, got {trials}")
    cells = np.flatnonzero(valid)
    count = min(int(n_predicted), cells.size)
    rng = np.random.default_rng(seed)
    scores = []
    for _ in range(trials):
        predicted = np.zeros(ground_truth.size, dtype=bool)
        predicted[rng.choice(cells, size=count, replace=False)] = True
        score = boundary_fscore(predicted.reshape(ground_truth.shape), ground_truth, radius=radius, valid=valid)
        scores.append(score.fscore)
    return float(np.mean(scores))
