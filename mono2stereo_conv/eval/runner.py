"""The evaluation loops and prediction sources under their former names (one module per evaluation now).

:mod:`.conversion`, :mod:`.disparity`, :mod:`.structure` and :mod:`.fov` each hold one ``evaluate_*`` function and
its predictors; :mod:`.common` holds :class:`EvalResult` and the prediction-file lookup. Import from those; this
module keeps ``from mono2stereo_conv.eval import runner`` working.
"""

from __future__ import annotations

from .common import EvalResult, Predictor
from .conversion import (
    copy_left_predictor,
    evaluate_conversion,
    fill_invalid_nearest,
    model_right_view_predictor,
    right_view_folder_predictor,
    warp_gt_predictor,
)
from .disparity import (
    DisparityPrediction,
    baseline_m,
    depth_source_predictor,
    disparity_folder_predictor,
    evaluate_disparity,
    resize_disparity_pixels,
    unscaled_disparity,
)
from .fov import (
    FovPredictor,
    evaluate_fov,
    fov_json_predictor,
    gt_fov_deg,
    model_fov_predictor,
    point_map_fov_predictor,
)
from .structure import TOKEN_ASPECT_TOLERANCE, evaluate_structure, model_token_loader, token_folder_loader

__all__ = [
    "TOKEN_ASPECT_TOLERANCE",
    "DisparityPrediction",
    "EvalResult",
    "FovPredictor",
    "Predictor",
    "baseline_m",
    "copy_left_predictor",
    "depth_source_predictor",
    "disparity_folder_predictor",
    "evaluate_conversion",
    "evaluate_disparity",
    "evaluate_fov",
    "evaluate_structure",
    "fill_invalid_nearest",
    "fov_json_predictor",
    "gt_fov_deg",
    "model_fov_predictor",
    "model_right_view_predictor",
    "model_token_loader",
    "point_map_fov_predictor",
    "resize_disparity_pixels",
    "right_view_folder_predictor",
    "token_folder_loader",
    "unscaled_disparity",
    "warp_gt_predictor",
]
