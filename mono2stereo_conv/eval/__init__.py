"""Evaluation: the paper's measurements as library functions, and the ``m2s eval`` commands.

* :mod:`.metrics`: Mono2Stereo conversion metrics (RMSE, MAE, PSNR, SSIM, SIoU) and the optimally scaled
  monocular disparity error (EPE, > 7/9/15 px).
* :mod:`.structural`: PCA-SSIM and Boundary F-score of patch-token maps.
* :mod:`.datasets`: KITTI 2015, Middlebury 2014, ETH3D two-view, Mono2Stereo test set and generic folders; PFM I/O.
* :mod:`.conversion`, :mod:`.disparity`, :mod:`.structure`, :mod:`.fov`: one evaluation each (loop and
  prediction sources), sharing :mod:`.common`; :mod:`.runner` re-exports them.
* :mod:`.report`: tables, CSV/JSON, PNG figures.
* :mod:`.cli`: ``eval_group`` (click), registered as ``m2s eval``.

Importing this package loads no model and no torch.
"""

from .datasets import StereoSample, open_dataset, read_pfm, write_pfm
from .metrics import ConversionMetrics, DisparityMetrics, conversion_metrics, disparity_metrics, optimal_scale
from .structural import BoundaryScore, boundary_fscore, feature_disparity_fscore, pca_ssim

__all__ = [
    "BoundaryScore",
    "ConversionMetrics",
    "DisparityMetrics",
    "StereoSample",
    "boundary_fscore",
    "conversion_metrics",
    "disparity_metrics",
    "feature_disparity_fscore",
    "open_dataset",
    "optimal_scale",
    "pca_ssim",
    "read_pfm",
    "write_pfm",
]
