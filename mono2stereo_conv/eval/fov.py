"""Field of view: FoV_x and FoV_y errors in degrees against the dataset's calibration, and the FoV predictors.

Predictors are callables ``sample -> (FoV_x, FoV_y)`` in degrees: point maps (MoGe's solver), a JSON table, or a
model's own camera. Importing this module loads no torch (geometry is imported when called).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from ..errors import InputError
from .common import EvalResult, collect_rows, existing_folder, read_sample_npy
from .datasets import StereoSample


def gt_fov_deg(sample: StereoSample) -> tuple[float, float]:
    """(horizontal, vertical) FoV of the sample's camera in degrees: ``2·atan(W / 2f)``, ``2·atan(H / 2f)``.

    The datasets give one focal length in pixels (square pixels), so ``f_y = f_x``.
    """
    from ..geometry import fov_from_focal_px  # noqa: PLC0415 - geometry imports torch

    if sample.focal_px is None:
        raise InputError(f"sample {sample.name!r} has no focal length; FoV evaluation needs a calibrated dataset")
    height, width = sample.left.shape[:2]
    return float(fov_from_focal_px(sample.focal_px, width)), float(fov_from_focal_px(sample.focal_px, height))


FovPredictor = Callable[[StereoSample], tuple[float, float]]


def evaluate_fov(samples: Iterable[StereoSample], predict_fov_deg: FovPredictor, *, limit: int | None = None
                 ) -> EvalResult:
    """Absolute FoV errors in degrees, horizontal (x) and vertical (y), per sample; the summary adds the medians.

    Args:
        samples: a calibrated dataset (``focal_px`` set).
        predict_fov_deg: ``sample -> (predicted FoV_x, predicted FoV_y)`` in degrees.
        limit: evaluate the first ``limit`` samples only.
    """
    from ..geometry import fov_error  # noqa: PLC0415

    def row_of(sample: StereoSample) -> dict:
        pred_x, pred_y = (float(v) for v in predict_fov_deg(sample))
        gt_x, gt_y = gt_fov_deg(sample)
        return {"name": sample.name, "fov_x_pred_deg": pred_x, "fov_x_gt_deg": gt_x,
                "fov_x_error_deg": abs(pred_x - gt_x), "fov_y_pred_deg": pred_y, "fov_y_gt_deg": gt_y,
                "fov_y_error_deg": abs(pred_y - gt_y)}

    result = collect_rows(EvalResult(task="fov"), samples, row_of, limit)
    if result.rows:
        for axis in ("x", "y"):
            summary = fov_error([r[f"fov_{axis}_pred_deg"] for r in result.rows],
                                [r[f"fov_{axis}_gt_deg"] for r in result.rows])
            result.extra_summary[f"fov_{axis}_error_median_deg"] = summary["median"]
            result.extra_summary[f"fov_{axis}_error_mean_deg"] = summary["mean"]
    return result


def point_map_fov_predictor(folder: str | Path) -> FovPredictor:
    """FoV_x and FoV_y recovered from predicted point maps ``folder/<name>.npy`` ((H, W, 3), affine-invariant).

    The MoGe focal/shift solver (:func:`mono2stereo_conv.geometry.recover_focal_shift`) gives a focal relative to
    the half-diagonal of the point map's grid; :func:`~mono2stereo_conv.geometry.focal_to_intrinsics` turns it into
    ``fx``, ``fy`` (fractions of W and H), and ``FoV_x = 2·atan(1 / 2fx)``, ``FoV_y = 2·atan(1 / 2fy)``, which do
    not depend on the point map's resolution. Non-finite points are ignored.
    """
    from ..geometry import focal_to_intrinsics, recover_focal_shift  # noqa: PLC0415

    folder = existing_folder(folder, "point-map")

    def predict(sample: StereoSample) -> tuple[float, float]:
        points, path = read_sample_npy(folder, sample, "point map", "(H, W, 3)")
        if points.ndim != 3 or points.shape[2] != 3:
            raise InputError(f"{path}: a point map must be (H, W, 3), got shape {points.shape}")
        height, width = points.shape[:2]
        focal_rel, _shift = recover_focal_shift(points.astype(np.float64))
        fx_fraction, fy_fraction = focal_to_intrinsics(float(focal_rel), width / height)
        return (math.degrees(2 * math.atan(0.5 / fx_fraction)), math.degrees(2 * math.atan(0.5 / fy_fraction)))

    return predict


def fov_json_predictor(path: str | Path) -> FovPredictor:
    """Predicted FoVs (degrees) from a JSON object ``{sample name: [fov_x_deg, fov_y_deg]}``."""
    import json  # noqa: PLC0415

    path = Path(path)
    layout = '{"<sample name>": [fov_x_deg, fov_y_deg]}'
    try:
        table = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read FoV JSON ({exc}); expected {layout}") from exc
    if not isinstance(table, dict):
        raise InputError(f"{path}: expected a JSON object {layout}")

    def predict(sample: StereoSample) -> tuple[float, float]:
        if sample.name not in table:
            raise InputError(f"{path}: no FoV for sample {sample.name!r}")
        value = table[sample.name]
        if not (isinstance(value, list) and len(value) == 2):
            raise InputError(f"{path}: the FoV of {sample.name!r} must be [fov_x_deg, fov_y_deg], got {value!r}")
        return float(value[0]), float(value[1])

    return predict


def model_fov_predictor(source) -> FovPredictor:
    """FoV_x and FoV_y of the model's own camera (the StereoVGGT camera head, or its fixed FoV) for each left view,
    in the sample's frame (:meth:`mono2stereo_conv.depth.stereovggt_source.StereoVGGTSource.predict_fov`)."""
    source.load()
    return lambda sample: source.predict_fov([sample.left])[0]
