"""Stereo conversion: Mono2Stereo metrics of predicted right views, and the right-view predictors.

Predictors are callables ``sample -> (H, W, 3) uint8 right view`` at the sample's size: saved folders, the
copy-left and warp-gt baselines, or views synthesised from a depth source.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
from scipy import ndimage

from ..errors import InputError
from . import metrics as metric_fns
from . import report
from .common import EvalResult, Predictor, collect_rows, existing_folder, figure_path, find_sample_file
from .datasets import IMAGE_EXTENSIONS, StereoSample, read_rgb
from .disparity import depth_source_predictor


def right_view_folder_predictor(folder: str | Path) -> Predictor:
    """Predicted right views read from ``folder/<name>.(png|jpg|…)``; they must have the left view's size."""
    folder = existing_folder(folder, "predictions")

    def predict(sample: StereoSample) -> np.ndarray:
        path, target = find_sample_file(folder, sample, IMAGE_EXTENSIONS)
        if path is None:
            raise InputError(
                f"{folder}: no predicted right view for sample {sample.name!r}; expected {target}.png (or .jpg)"
            )
        image = read_rgb(path)
        if image.shape != sample.left.shape:
            raise InputError(
                f"{path}: predicted right view is {image.shape[1]}x{image.shape[0]} but the sample is "
                f"{sample.left.shape[1]}x{sample.left.shape[0]}; write predictions at the dataset's resolution"
            )
        return image

    return predict


def copy_left_predictor() -> Predictor:
    """The trivial baseline: the right view is the left view (zero disparity everywhere)."""
    return lambda sample: sample.left.copy()


def fill_invalid_nearest(disparity: np.ndarray) -> np.ndarray:
    """Replace invalid (non-finite or ≤ 0) disparities by the nearest valid one (Euclidean), float32."""
    disparity = np.asarray(disparity, dtype=np.float32)
    valid = metric_fns.valid_disparity_mask(disparity)
    if not valid.any():
        raise InputError("the ground-truth disparity has no valid pixel; cannot warp with it")
    if valid.all():
        return disparity.copy()
    _, (rows, cols) = ndimage.distance_transform_edt(~valid, return_indices=True)
    return disparity[rows, cols]


def warp_gt_predictor(fill: str = "fast") -> Predictor:
    """The oracle baseline: the left view warped by the GT disparity with the project's view synthesis.

    Invalid GT pixels take the nearest valid disparity first (a warp needs a dense map). Needs
    :func:`mono2stereo_conv.synthesis.synthesize_view`.
    """
    try:
        from ..synthesis import synthesize_view  # noqa: PLC0415 - optional until the synthesis module lands
    except ImportError as exc:
        raise InputError(
            "--method warp-gt needs mono2stereo_conv.synthesis.synthesize_view, which this install lacks; "
            "use --predictions DIR or --method copy-left"
        ) from exc

    def predict(sample: StereoSample) -> np.ndarray:
        if sample.disparity is None:
            raise InputError(f"sample {sample.name!r} has no ground-truth disparity; --method warp-gt needs one")
        right, _holes = synthesize_view(sample.left, fill_invalid_nearest(sample.disparity), fill=fill)
        return right

    return predict


def evaluate_conversion(
    samples: Iterable[StereoSample],
    predict: Predictor,
    *,
    gray: str = "mono2stereo",
    limit: int | None = None,
    figures_dir: str | Path | None = None,
) -> EvalResult:
    """Mono2Stereo metrics of predicted right views against the real ones.

    Args:
        samples: a dataset; every sample needs a ``right`` view.
        predict: ``sample -> predicted right view`` (RGB uint8, the sample's size).
        gray: grey conversion of SIoU (see :func:`mono2stereo_conv.eval.metrics.siou`).
        limit: evaluate the first ``limit`` samples only.
        figures_dir: when set, write ``<name>.png`` = left | predicted right | real right | |pred − real|.
    """
    def row_of(sample: StereoSample) -> dict:
        if sample.right is None:
            raise InputError(f"sample {sample.name!r} has no real right view; conversion metrics need one")
        pred = predict(sample)
        values = metric_fns.conversion_metrics(pred, sample.right, sample.left, gray=gray)
        if figures_dir is not None:
            report.side_by_side(
                figure_path(figures_dir, sample.name),
                [
                    ("left (input)", sample.left),
                    ("predicted right", pred),
                    ("real right", sample.right),
                    (f"|pred - real|  PSNR {values.psnr:.2f}", report.abs_difference_image(pred, sample.right)),
                ],
            )
        return {"name": sample.name, **values.as_dict()}

    return collect_rows(EvalResult(task="conversion", settings={"gray": gray}), samples, row_of, limit)



def model_right_view_predictor(source, *, baseline: float = 0.03, fill: str = "fast") -> Predictor:
    """Right views synthesised from the model's depth with the project's view synthesis.

    The disparity is the product's ``prior`` stereo strength: ``d = B · f · z_med / z`` (the depth in units of the
    frame's median depth, ``f`` the model's focal in frame pixels, ``B`` the relative baseline, default 0.03 as
    ``StereoConfig.baseline``), i.e. ``B · f · raw / median(raw)`` of the source's raw ``f/z``.
    """
    from ..synthesis import synthesize_view  # noqa: PLC0415

    disparity_of = depth_source_predictor(source)

    def predict(sample: StereoSample) -> np.ndarray:
        prediction = disparity_of(sample)
        raw = np.nan_to_num(prediction.disparity, nan=0.0, posinf=0.0).clip(min=0.0)
        positive = raw[raw > 0]
        focal = prediction.focal_px if prediction.focal_px is not None else float(sample.left.shape[1])
        disparity = baseline * focal * raw / float(np.median(positive)) if positive.size else raw
        right, _holes = synthesize_view(sample.left, disparity.astype(np.float32), fill=fill)
        return right

    return predict
