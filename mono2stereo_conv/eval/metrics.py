"""Stereo-conversion and monocular-disparity metrics, as defined by the papers the project measures against.

Stereo conversion (Mono2Stereo definitions, ``song2yu/Mono2Stereo: utils_depth/metrics.py``):

* ``rmse`` / ``mae`` on the 0–255 scale, ``psnr = 20·log10(255 / rmse)`` (``inf`` when the images are equal);
* ``ssim``: :func:`skimage.metrics.structural_similarity` with ``win_size=7``, ``channel_axis=2``,
  ``data_range=255`` (per-channel SSIM, averaged);
* ``siou = 0.75·IoU(Canny(gray pred), Canny(gray gt)) + 0.25·IoU(gray|pred − left| > 5, gray|gt − left| > 5)``,
  Canny thresholds 100/200, IoU of two empty sets = 0. Differences are taken in a signed type (the paper-era
  upstream code subtracted uint8 arrays and wrapped around; its 2026 refactor fixed that, and so do we).

Monocular disparity (StereoVGGT's "optimally scaled prediction"): EPE and the percentage of pixels whose error
exceeds 7, 9 and 15 px. The paper's protocol (its monocular-depth ablation section) selects **one global scale
factor per model** (and dataset) that minimises the disparity error: :data:`SCALE_MODES` ``"global"`` (the
default of the evaluation loop, :func:`mono2stereo_conv.eval.disparity.evaluate_disparity`). ``"per-image"`` fits one
scale per image instead - note that it cancels any focal length and baseline error exactly, so it measures the
shape of the disparity only - and ``"none"`` measures the prediction unscaled (for a model: ``d = f_model·B/z`` with
the dataset's baseline). The fit (:data:`FIT_METHODS`) ``"l1"`` is the exact minimiser of the EPE itself:
``argmin_s Σ|s·p_i − g_i| = argmin_s Σ|p_i|·|s − g_i/p_i|`` is the **weighted median** of the ratios ``g_i / p_i``
with weights ``|p_i|`` (closed form, no iterative solver); ``"l2"`` gives the least-squares scale
``Σ p·g / Σ p²`` for comparison.

Images are RGB uint8 ``(H, W, 3)`` numpy arrays; disparities are ``(H, W)`` float arrays in pixels with the
project convention (``left[y, x] ≈ right[y, x − d]``, ``d ≥ 0``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

CANNY_LOW = 100
CANNY_HIGH = 200
SIOU_DIFF_THRESHOLD = 5
SIOU_EDGE_WEIGHT = 0.75
SSIM_WIN_SIZE = 7
DISPARITY_THRESHOLDS = (7.0, 9.0, 15.0)
SCALE_METHODS = ("l1", "l2", "none")
#: How the evaluation loop scales predictions: one scale for the whole dataset, one per image, or none.
SCALE_MODES = ("global", "per-image", "none")
#: How a scale is fitted (see :func:`optimal_scale`).
FIT_METHODS = ("l1", "l2")
GRAY_MODES = ("mono2stereo", "rgb")


def check_rgb_uint8(name: str, image: np.ndarray) -> None:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(
            f"`{name}` must be an RGB uint8 numpy array of shape (H, W, 3), got "
            f"{type(image).__name__} {getattr(image, 'shape', None)} {getattr(image, 'dtype', None)}"
        )


def _check_views(**images: np.ndarray) -> None:
    """Every image RGB uint8 (H, W, 3) and all of one shape; ValueError naming the offending argument."""
    for name, image in images.items():
        check_rgb_uint8(name, image)
    _check_same_shape(**images)


def _check_same_shape(**arrays: np.ndarray) -> None:
    shapes = {name: a.shape for name, a in arrays.items()}
    if len(set(shapes.values())) > 1:
        listed = ", ".join(f"`{n}` {s}" for n, s in shapes.items())
        raise ValueError(f"images must have the same shape, got {listed}; resize the prediction to the ground truth")


def _gray(image: np.ndarray, mode: str) -> np.ndarray:
    """Grey level of an RGB uint8 image.

    ``"mono2stereo"`` reproduces the upstream code, which applies ``cv2.COLOR_BGR2GRAY`` to RGB arrays (so the
    red and blue weights are swapped); ``"rgb"`` uses the proper ``COLOR_RGB2GRAY`` luma.
    """
    if mode == "mono2stereo":
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if mode == "rgb":
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    raise ValueError(f"`gray` must be one of {GRAY_MODES}, got {mode!r}")


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks; 0.0 when both are empty (Mono2Stereo convention)."""
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"masks must have the same shape, got {a.shape} and {b.shape}")
    union = int(np.logical_or(a, b).sum())
    if union == 0:
        return 0.0
    return int(np.logical_and(a, b).sum()) / union


def rmse(pred: np.ndarray, target: np.ndarray) -> float:
    """Root mean squared error on the 0–255 scale (float64 arithmetic)."""
    diff = pred.astype(np.float64) - target.astype(np.float64)
    return float(np.sqrt(np.mean(diff * diff)))


def psnr_from_rmse(value: float, max_value: float = 255.0) -> float:
    """``20·log10(max_value / rmse)``; ``inf`` when ``rmse == 0``."""
    if value == 0.0:
        return math.inf
    return float(20.0 * math.log10(max_value / value))


def ssim(pred: np.ndarray, target: np.ndarray) -> float:
    """Mono2Stereo SSIM: scikit-image, ``win_size=7``, ``channel_axis=2``, ``data_range=255``.

    Raises:
        ImportError: scikit-image is not installed (``pip install 'mono2stereo-conv[eval]'``).
    """
    _check_views(pred=pred, target=target)
    if min(pred.shape[:2]) < SSIM_WIN_SIZE:
        raise ValueError(f"SSIM needs images of at least {SSIM_WIN_SIZE}x{SSIM_WIN_SIZE} pixels, got {pred.shape[:2]}")
    structural_similarity = skimage_ssim()
    return float(structural_similarity(pred, target, win_size=SSIM_WIN_SIZE, channel_axis=2, data_range=255))


def skimage_ssim():
    try:
        from skimage.metrics import structural_similarity
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "SSIM needs scikit-image; install it with `pip install scikit-image` "
            "(or the extra: `pip install 'mono2stereo-conv[eval]'`)"
        ) from exc
    return structural_similarity


def siou(pred: np.ndarray, target: np.ndarray, left: np.ndarray, *, gray: str = "mono2stereo") -> float:
    """Stereo IoU of Mono2Stereo.

    ``0.75·IoU(Canny(gray(pred)), Canny(gray(target))) + 0.25·IoU(gray(|pred−left|) > 5, gray(|target−left|) > 5)``
    with Canny thresholds 100/200 and the absolute differences computed in int16.

    Args:
        pred: generated right view, RGB uint8 (H, W, 3).
        target: ground-truth right view, RGB uint8 (H, W, 3).
        left: the input left view, RGB uint8 (H, W, 3).
        gray: ``"mono2stereo"`` (upstream's BGR2GRAY on RGB data, the default so numbers compare with the
            benchmark) or ``"rgb"`` (true luma).
    """
    _check_views(pred=pred, target=target, left=left)
    edges_pred = cv2.Canny(_gray(pred, gray), CANNY_LOW, CANNY_HIGH) > 0
    edges_target = cv2.Canny(_gray(target, gray), CANNY_LOW, CANNY_HIGH) > 0
    left_signed = left.astype(np.int16)
    diff_pred = np.abs(pred.astype(np.int16) - left_signed).astype(np.uint8)
    diff_target = np.abs(target.astype(np.int16) - left_signed).astype(np.uint8)
    moved_pred = _gray(diff_pred, gray) > SIOU_DIFF_THRESHOLD
    moved_target = _gray(diff_target, gray) > SIOU_DIFF_THRESHOLD
    return SIOU_EDGE_WEIGHT * iou(edges_pred, edges_target) + (1.0 - SIOU_EDGE_WEIGHT) * iou(moved_pred, moved_target)


@dataclass(frozen=True)
class ConversionMetrics:
    """Mono2Stereo metrics of one generated right view (RMSE/MAE on 0–255, PSNR in dB)."""

    rmse: float
    mae: float
    psnr: float
    ssim: float
    siou: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def conversion_metrics(
    pred: np.ndarray, target: np.ndarray, left: np.ndarray, *, gray: str = "mono2stereo"
) -> ConversionMetrics:
    """All Mono2Stereo metrics of a generated right view.

    Args:
        pred: generated right view, RGB uint8 (H, W, 3).
        target: ground-truth right view, RGB uint8 (H, W, 3).
        left: the input left view, RGB uint8 (H, W, 3) (used by SIoU only).
        gray: grey conversion used by SIoU, see :func:`siou`.
    """
    _check_views(pred=pred, target=target, left=left)
    rmse_value = rmse(pred, target)
    return ConversionMetrics(
        rmse=rmse_value,
        mae=float(np.mean(np.abs(pred.astype(np.float64) - target.astype(np.float64)))),
        psnr=psnr_from_rmse(rmse_value),
        ssim=ssim(pred, target),
        siou=siou(pred, target, left, gray=gray),
    )


# --------------------------------------------------------------------------------------------------------------
# Monocular disparity error


def valid_disparity_mask(gt: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Pixels where the ground truth is usable: finite and > 0, and inside ``mask`` when given."""
    valid = np.isfinite(gt) & (np.nan_to_num(gt, nan=0.0, posinf=0.0, neginf=0.0) > 0)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != gt.shape:
            raise ValueError(f"`mask` must have the ground-truth shape {gt.shape}, got {mask.shape}")
        valid &= mask.astype(bool)
    return valid


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """The smallest v_k with cumulative weight ≥ half the total (a minimiser of Σ w_i·|s − v_i|)."""
    order = np.argsort(values, kind="stable")
    cumulative = np.cumsum(weights[order], dtype=np.float64)
    k = int(np.searchsorted(cumulative, 0.5 * cumulative[-1], side="left"))
    return float(values[order][min(k, len(order) - 1)])


def optimal_scale(pred: np.ndarray, gt: np.ndarray, *, method: str = "l1") -> float:
    """The global scale s applied to ``pred`` before measuring the error against ``gt``.

    Args:
        pred: 1-D (or any shape) predicted disparities at valid pixels.
        gt: ground-truth disparities at the same pixels.
        method: ``"l1"``: the exact minimiser of ``mean|s·pred − gt|`` (= the EPE after scaling), the weighted
            median of ``gt/pred`` with weights ``|pred|``; ``"l2"``: the least-squares scale ``Σpg/Σp²``;
            ``"none"``: 1.0.

    Returns:
        The scale; 1.0 when every prediction is 0 (any scale gives the same error) or there are no pixels.
    """
    if method not in SCALE_METHODS:
        raise ValueError(f"`method` must be one of {SCALE_METHODS}, got {method!r}")
    p = np.asarray(pred, dtype=np.float64).ravel()
    g = np.asarray(gt, dtype=np.float64).ravel()
    if p.shape != g.shape:
        raise ValueError(f"`pred` and `gt` must have the same number of values, got {p.size} and {g.size}")
    if method == "none" or p.size == 0:
        return 1.0
    if method == "l2":
        denominator = float(np.dot(p, p))
        return float(np.dot(p, g) / denominator) if denominator > 0 else 1.0
    nonzero = p != 0
    if not nonzero.any():
        return 1.0
    return weighted_median(g[nonzero] / p[nonzero], np.abs(p[nonzero]))


@dataclass(frozen=True)
class DisparityMetrics:
    """Disparity error of one prediction after its global scale.

    Attributes:
        epe: mean absolute disparity error in pixels over the valid pixels.
        bad: threshold (px) → percentage (0–100) of valid pixels whose error exceeds it.
        scale: the scale applied to the prediction.
        valid_pixels: number of pixels measured.
    """

    epe: float
    bad: dict[float, float] = field(default_factory=dict)
    scale: float = 1.0
    valid_pixels: int = 0

    def as_dict(self) -> dict[str, float]:
        out = {"epe": self.epe}
        out.update({f"bad_{threshold:g}": value for threshold, value in self.bad.items()})
        out["scale"] = self.scale
        out["valid_pixels"] = self.valid_pixels
        return out


def disparity_metrics(
    pred: np.ndarray,
    gt: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    scale: str | float = "l1",
    thresholds: Sequence[float] = DISPARITY_THRESHOLDS,
) -> DisparityMetrics:
    """EPE and > t px rates of a disparity prediction after the optimal global scale.

    Args:
        pred: (H, W) predicted disparity (any positive scale when ``scale`` is a method), finite at valid pixels.
        gt: (H, W) ground-truth disparity in pixels; NaN, ±inf and values ≤ 0 are invalid.
        mask: optional (H, W) boolean evaluation mask, combined with the validity of ``gt``.
        scale: a method of :func:`optimal_scale` (``"l1"`` default, ``"l2"``, ``"none"``) or a fixed number.
        thresholds: error thresholds in pixels.

    Raises:
        ValueError: shapes differ, or the prediction is not finite where the ground truth is valid.
    """
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    if pred.ndim != 2 or gt.ndim != 2:
        raise ValueError(f"`pred` and `gt` must be (H, W) arrays, got {pred.shape} and {gt.shape}")
    if pred.shape != gt.shape:
        raise ValueError(
            f"`pred` {pred.shape} and `gt` {gt.shape} must have the same shape; resize the prediction and "
            "multiply it by the width ratio first"
        )
    valid = valid_disparity_mask(gt, mask)
    p = pred[valid].astype(np.float64)
    g = gt[valid].astype(np.float64)
    if not np.isfinite(p).all():
        raise ValueError(
            f"`pred` has {int((~np.isfinite(p)).sum())} non-finite value(s) where the ground truth is valid; "
            "a prediction must be dense"
        )
    s = optimal_scale(p, g, method=scale) if isinstance(scale, str) else float(scale)
    return disparity_metrics_at_scale(p, g, s, thresholds)


def valid_pixels(
    pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The (prediction, GT) values at the valid pixels of ``gt`` (and ``mask``), float64, checked like
    :func:`disparity_metrics` (same shapes, a finite prediction wherever the GT is valid)."""
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    if pred.ndim != 2 or gt.ndim != 2 or pred.shape != gt.shape:
        raise ValueError(f"`pred` {pred.shape} and `gt` {gt.shape} must be (H, W) arrays of one shape")
    valid = valid_disparity_mask(gt, mask)
    p = pred[valid].astype(np.float64)
    if not np.isfinite(p).all():
        raise ValueError(f"`pred` has {int((~np.isfinite(p)).sum())} non-finite value(s) where the ground truth is "
                         "valid; a prediction must be dense")
    return p, gt[valid].astype(np.float64)


def disparity_metrics_at_scale(
    pred: np.ndarray, gt: np.ndarray, scale: float, thresholds: Sequence[float] = DISPARITY_THRESHOLDS
) -> DisparityMetrics:
    """EPE and > t px rates of already-selected valid pixels (1-D ``pred``, ``gt``) at a given scale."""
    p = np.asarray(pred, dtype=np.float64).ravel()
    g = np.asarray(gt, dtype=np.float64).ravel()
    if p.size == 0:
        return DisparityMetrics(epe=math.nan, bad={float(t): math.nan for t in thresholds}, scale=scale,
                                valid_pixels=0)
    error = np.abs(scale * p - g)
    bad = {float(t): float(100.0 * np.mean(error > t)) for t in thresholds}
    return DisparityMetrics(epe=float(error.mean()), bad=bad, scale=float(scale), valid_pixels=int(p.size))


def ordered_keys(rows: Iterable[dict]) -> list[str]:
    """Every key of ``rows``, in first-seen order (the column order of tables, CSV files and charts)."""
    keys: dict[str, None] = {}
    for row in rows:
        keys.update(dict.fromkeys(row))
    return list(keys)


def mean_metrics(rows: Iterable[dict[str, float]]) -> dict[str, float]:
    """Per-key mean of metric dicts, skipping NaN; ``inf`` values (PSNR of identical images) propagate."""
    rows = list(rows)
    out: dict[str, float] = {}
    for key in ordered_keys(rows):
        values = [float(row[key]) for row in rows if key in row and not _is_nan(row[key])]
        out[key] = float(np.mean(values)) if values else math.nan
    return out


def _is_nan(value) -> bool:
    try:
        return math.isnan(float(value))
    except (TypeError, ValueError):
        return True
