"""Monocular disparity: EPE and > t px rates under a scale protocol, and the disparity predictors.

Predictors are callables ``sample ->`` :class:`DisparityPrediction` (disparity in pixels up to scale, larger =
nearer) at the sample's size: saved folders (disparity or depth files) or a depth source.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from ..stages.mapping import resize_disparity
from . import metrics as metric_fns
from . import report
from .common import EvalResult, existing_folder, figure_path, find_sample_file, limited_samples
from .datasets import DISPARITY_EXTENSIONS, StereoSample, read_disparity


def resize_disparity_pixels(disparity: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear resize of a pixel disparity map to (height, width), values multiplied by the width ratio (a
    disparity in pixels of another resolution; :func:`~mono2stereo_conv.stages.mapping.resize_disparity` keeps the
    values)."""
    if disparity.shape == (height, width):
        return disparity.astype(np.float32)
    ratio = width / disparity.shape[1]
    return cv2.resize(disparity.astype(np.float32), (width, height), interpolation=cv2.INTER_LINEAR) * ratio


@dataclass
class DisparityPrediction:
    """A monocular prediction at the sample's size.

    Attributes:
        disparity: (H, W) disparity in pixels up to scale (larger = nearer), finite where the GT is valid.
        depth: (H, W) depth z of the model (its own units), or None when only a disparity is known.
        focal_px: the model's own horizontal focal length in pixels of the sample, or None.
    """

    disparity: np.ndarray
    depth: np.ndarray | None = None
    focal_px: float | None = None


def disparity_folder_predictor(folder: str | Path, *, kind: str = "disparity") -> Callable[[StereoSample],
                                                                                              DisparityPrediction]:
    """Predictions read from ``folder/<name>.(pfm|npy|png)``.

    Args:
        folder: the predictions folder.
        kind: ``"disparity"`` (larger = nearer) or ``"depth"`` (the disparity is 1/z, z ≤ 0 invalid; with
            ``scale="none"`` the dataset's f·B/z is used). A prediction of another resolution is resized
            bilinearly (disparity values × width ratio).
    """
    folder = existing_folder(folder, "predictions")
    if kind not in ("disparity", "depth"):
        raise ValueError(f"`kind` must be 'disparity' or 'depth', got {kind!r}")

    def predict(sample: StereoSample) -> DisparityPrediction:
        path, target = find_sample_file(folder, sample, DISPARITY_EXTENSIONS)
        if path is None:
            raise InputError(f"{folder}: no prediction for sample {sample.name!r}; expected {target}.pfm, .npy or .png")
        values = read_disparity(path)
        height, width = sample.left.shape[:2]
        if kind == "disparity":
            return DisparityPrediction(resize_disparity_pixels(values, height, width))
        depth = values.astype(np.float32)
        if depth.shape != (height, width):
            depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_LINEAR)
        with np.errstate(divide="ignore", invalid="ignore"):
            inverse = np.where(np.isfinite(depth) & (depth > 0), 1.0 / depth, np.nan).astype(np.float32)
        return DisparityPrediction(inverse, depth=depth)

    return predict


def depth_source_predictor(source) -> Callable[[StereoSample], DisparityPrediction]:
    """Wrap a :class:`mono2stereo_conv.depth.base.DepthSource`: one frame per call, resized to the sample.

    The source's disparity is already in output-frame pixels (only the grid is resized); its depth and its own
    focal length are kept for the unscaled protocol (``d = f_model·B/z``).
    """
    from ..io.reader import SourceInfo  # noqa: PLC0415

    source.load()
    counter = {"index": 0}

    def predict(sample: StereoSample) -> DisparityPrediction:
        height, width = sample.left.shape[:2]
        source.start(SourceInfo(path=sample.name, width=width, height=height, frame_count=1, fps=None, time_base=None))
        try:
            frame = source.predict([sample.left], [counter["index"]])[0]
        finally:
            source.close()
        counter["index"] += 1
        depth = None if frame.depth is None else resize_disparity(frame.depth, (height, width))
        return DisparityPrediction(resize_disparity(frame.disparity, (height, width)), depth=depth,
                                   focal_px=frame.focal_px)

    return predict


def baseline_m(sample: StereoSample) -> float:
    """The sample's stereo baseline in metres (``mm`` converted).

    Raises:
        InputError: the dataset gives no baseline, or no unit for it.
    """
    if sample.baseline is None:
        raise InputError(f"sample {sample.name!r} has no stereo baseline; --scale none needs a calibrated dataset "
                         "(use --scale global)")
    factors = {"m": 1.0, "mm": 1e-3}
    if sample.baseline_unit not in factors:
        raise InputError(f"sample {sample.name!r}: the dataset does not state the unit of its baseline "
                         f"({sample.baseline}); --scale none needs metres or millimetres (use --scale global)")
    return float(sample.baseline) * factors[sample.baseline_unit]


def unscaled_disparity(sample: StereoSample, prediction: DisparityPrediction) -> np.ndarray:
    """The prediction as an absolute disparity, no fitted scale: ``f·B/z`` with the dataset's baseline B and the
    model's own focal (the dataset's focal when the prediction has none); a plain disparity file is taken as is."""
    if prediction.depth is None:
        return prediction.disparity
    focal = prediction.focal_px if prediction.focal_px is not None else sample.focal_px
    if focal is None:
        raise InputError(f"sample {sample.name!r}: a depth prediction needs a focal length for --scale none, and "
                         "neither the model nor the dataset gives one")
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(prediction.depth > 0, focal * baseline_m(sample) / prediction.depth, np.nan).astype(np.float32)


def _as_prediction(value) -> DisparityPrediction:
    return value if isinstance(value, DisparityPrediction) else DisparityPrediction(np.asarray(value))


def evaluate_disparity(
    samples: Iterable[StereoSample],
    predict: Callable[[StereoSample], DisparityPrediction | np.ndarray],
    *,
    scale: str = "global",
    fit: str = "l1",
    thresholds: Sequence[float] = metric_fns.DISPARITY_THRESHOLDS,
    use_mask: bool = True,
    limit: int | None = None,
    figures_dir: str | Path | None = None,
) -> EvalResult:
    """EPE and > t px rates of predicted disparities under the chosen scale protocol.

    Args:
        samples: a dataset with GT disparity.
        predict: ``sample ->`` :class:`DisparityPrediction` (or a plain (H, W) disparity) at the sample's size.
        scale: ``"global"`` (the paper: one scale for the model over the whole dataset, fitted after every
            sample is predicted), ``"per-image"`` (one scale per sample; cancels focal and baseline errors) or
            ``"none"`` (:func:`unscaled_disparity`, ``d = f_model·B/z``).
        fit: ``"l1"`` (EPE-optimal weighted median) or ``"l2"`` (least squares), see :func:`metrics.optimal_scale`.
        thresholds: error thresholds in pixels.
        use_mask: also apply the sample's evaluation mask (e.g. ETH3D non-occluded) when it has one.
        limit: evaluate the first ``limit`` samples only.
        figures_dir: when set, write ``<name>.png`` = left | GT | scaled prediction | |error|.

    The global scale is in ``extra_summary["global_scale"]`` (and in every row's ``scale``).
    """
    if scale not in metric_fns.SCALE_MODES:
        raise ValueError(f"`scale` must be one of {metric_fns.SCALE_MODES}, got {scale!r}")
    if fit not in metric_fns.FIT_METHODS:
        raise ValueError(f"`fit` must be one of {metric_fns.FIT_METHODS}, got {fit!r}")
    result = EvalResult(task="disparity", settings={"scale": scale, "fit": fit, "thresholds": list(thresholds)})
    kept: list[tuple[StereoSample | None, np.ndarray | None, np.ndarray, np.ndarray]] = []
    for sample in limited_samples(samples, limit):
        if sample.disparity is None:
            raise InputError(f"sample {sample.name!r} has no ground-truth disparity; use a dataset with disparity")
        prediction = _as_prediction(predict(sample))
        pred = unscaled_disparity(sample, prediction) if scale == "none" else prediction.disparity
        mask = sample.mask if use_mask else None
        try:
            p, g = metric_fns.valid_pixels(pred, sample.disparity, mask)
        except ValueError as exc:
            raise InputError(f"sample {sample.name!r}: {exc}") from None
        keep_images = figures_dir is not None
        kept.append((sample if keep_images else _name_only(sample), pred if keep_images else None, p, g))
    if scale == "global":
        all_p = np.concatenate([p for *_, p, _ in kept]) if kept else np.zeros(0)
        all_g = np.concatenate([g for *_, g in kept]) if kept else np.zeros(0)
        global_scale = metric_fns.optimal_scale(all_p, all_g, method=fit)
        result.extra_summary["global_scale"] = global_scale
    for sample, pred, p, g in kept:
        if scale == "global":
            s = global_scale
        elif scale == "per-image":
            s = metric_fns.optimal_scale(p, g, method=fit)
        else:
            s = 1.0
        values = metric_fns.disparity_metrics_at_scale(p, g, s, thresholds)
        result.rows.append({"name": sample.name, **values.as_dict()})
        if figures_dir is not None:
            _disparity_figure(figures_dir, sample, pred, values, use_mask)
    return result


def _name_only(sample: StereoSample) -> StereoSample:
    """A light stand-in that keeps the name only (the images are not needed after the pixels are taken)."""
    return StereoSample(name=sample.name, left=np.zeros((1, 1, 3), np.uint8))


def _disparity_figure(figures_dir, sample: StereoSample, pred: np.ndarray, values, use_mask: bool) -> None:
    mask = sample.mask if use_mask else None
    valid = metric_fns.valid_disparity_mask(sample.disparity, mask)
    gt = np.where(valid, sample.disparity, np.nan)
    scaled = pred * values.scale
    vmax = float(np.percentile(gt[valid], 99)) if valid.any() else None
    error = np.where(valid, np.abs(scaled - np.nan_to_num(gt)), np.nan)
    report.side_by_side(
        figure_path(figures_dir, sample.name),
        [
            ("left", sample.left),
            ("GT disparity", report.colorize_disparity(gt, vmax)),
            (f"prediction x {values.scale:.3g}", report.colorize_disparity(scaled, vmax)),
            (f"|error|  EPE {values.epe:.2f}px", report.colorize_disparity(error, 15.0)),
        ],
    )
