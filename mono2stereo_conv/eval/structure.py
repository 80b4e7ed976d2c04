"""Structural degradation: PCA-SSIM and Boundary F-score of patch-token maps, and the token loaders.

Loaders are callables ``sample -> (h, w, C)`` patch tokens of the left view: saved ``.npy`` maps or a model's
encoder tokens. The metrics themselves live in :mod:`.structural`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from . import report, structural
from .common import EvalResult, Predictor, collect_rows, existing_folder, figure_path, read_sample_npy
from .datasets import StereoSample

# A token map whose grid aspect ratio differs from the image's by more than this factor is rejected (it was most
# likely saved channels-first, or belongs to another image).
TOKEN_ASPECT_TOLERANCE = 1.25


def token_folder_loader(folder: str | Path, *, channels_first: bool = False) -> Predictor:
    """Patch-token maps read from ``folder/<name>.npy``, (h, w, C) or (C, h, w) with ``channels_first``."""
    folder = existing_folder(folder, "token")

    def load(sample: StereoSample) -> np.ndarray:
        tokens, path = read_sample_npy(folder, sample, "token map", "(C, h, w)" if channels_first else "(h, w, C)")
        if tokens.ndim != 3:
            raise InputError(f"{path}: a token map must have 3 dimensions, got shape {tokens.shape}")
        tokens = np.moveaxis(tokens, 0, -1) if channels_first else tokens
        grid_aspect = tokens.shape[1] / tokens.shape[0]
        image_aspect = sample.left.shape[1] / sample.left.shape[0]
        if abs(math.log(grid_aspect / image_aspect)) > math.log(TOKEN_ASPECT_TOLERANCE):
            layout = "(C, h, w)" if channels_first else "(h, w, C)"
            raise InputError(
                f"{path}: token grid {tokens.shape[0]}x{tokens.shape[1]} (read as {layout}) does not have the "
                f"image's aspect ratio {image_aspect:.2f}; "
                + ("drop --channels-first" if channels_first else "pass --channels-first for (C, h, w) maps")
            )
        return tokens

    return load


def evaluate_structure(
    samples: Iterable[StereoSample],
    load_tokens: Predictor,
    *,
    compare_at: str = "grid",
    sign_invariant: bool = False,
    radius: float = structural.BOUNDARY_RADIUS,
    percentile: float = structural.BOUNDARY_PERCENTILE,
    limit: int | None = None,
    figures_dir: str | Path | None = None,
) -> EvalResult:
    """PCA-SSIM of every sample's token map and, where GT disparity exists, the Boundary F-score.

    Args:
        samples: a dataset (disparity optional: without it the boundary columns are NaN).
        load_tokens: ``sample -> (h, w, C)`` patch tokens of the left view.
        compare_at, sign_invariant: see :func:`structural.pca_ssim`.
        radius, percentile: see :func:`structural.feature_disparity_fscore`.
        limit: evaluate the first ``limit`` samples only.
        figures_dir: when set, write ``<name>.png`` = left | token PCA | feature boundaries | GT boundaries.

    Rows hold ``pca_ssim``, ``boundary_precision``, ``boundary_recall``, ``boundary_f`` and ``boundary_f_chance``
    (:func:`structural.chance_fscore`: the F of as many randomly placed boundary cells, the metric's floor).
    """
    result = EvalResult(
        task="structure",
        settings={
            "compare_at": compare_at, "sign_invariant": sign_invariant, "radius": radius, "percentile": percentile
        },
    )

    def row_of(sample: StereoSample) -> dict:
        tokens = load_tokens(sample)
        row: dict = {"name": sample.name}
        pca = structural.pca_ssim(sample.left, tokens, compare_at=compare_at, sign_invariant=sign_invariant)
        row["pca_ssim"] = pca.ssim
        if sample.disparity is not None:
            score = structural.feature_disparity_fscore(tokens, sample.disparity, radius=radius, percentile=percentile)
            gt_boundary, valid = structural.disparity_boundaries(sample.disparity, tokens.shape[:2],
                                                                 percentile=percentile)
            chance = structural.chance_fscore(gt_boundary, score.predicted, valid=valid, radius=radius)
            row.update(boundary_precision=score.precision, boundary_recall=score.recall, boundary_f=score.fscore,
                       boundary_f_chance=chance)
        else:
            row.update(boundary_precision=math.nan, boundary_recall=math.nan, boundary_f=math.nan,
                       boundary_f_chance=math.nan)
        if figures_dir is not None:
            _structure_figure(figures_dir, sample, tokens, percentile)
        return row

    return collect_rows(result, samples, row_of, limit)


def _structure_figure(figures_dir, sample: StereoSample, tokens: np.ndarray, percentile: float) -> None:
    h, w = tokens.shape[:2]
    size = (sample.left.shape[1], sample.left.shape[0])
    pca_image = cv2.resize(structural.pca_rgb(tokens), size, interpolation=cv2.INTER_NEAREST)
    panels = [("left", sample.left), ("token PCA", pca_image)]
    boundary = structural.feature_boundaries(tokens, percentile=percentile)
    panels.append(("feature boundaries", _mask_image(boundary, size)))
    if sample.disparity is not None:
        gt_boundary, _ = structural.disparity_boundaries(sample.disparity, (h, w), percentile=percentile)
        panels.append(("GT disparity boundaries", _mask_image(gt_boundary, size)))
    report.side_by_side(figure_path(figures_dir, sample.name), panels)


def _mask_image(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    grey = cv2.resize(mask.astype(np.uint8) * 255, size, interpolation=cv2.INTER_NEAREST)
    return np.repeat(grey[:, :, None], 3, axis=2)



def model_token_loader(source) -> Predictor:
    """The model's encoder patch tokens (h, w, C) of each left view
    (:meth:`mono2stereo_conv.depth.stereovggt_source.StereoVGGTSource.encoder_tokens`)."""
    source.load()
    return lambda sample: source.encoder_tokens([sample.left])[0]
