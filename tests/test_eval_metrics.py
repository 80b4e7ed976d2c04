"""Tests of mono2stereo_conv.eval.metrics: Mono2Stereo conversion metrics and the scaled disparity error."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy.optimize import minimize_scalar
from skimage.data import stereo_motorcycle
from skimage.metrics import structural_similarity

from mono2stereo_conv.eval import metrics


@pytest.fixture(scope="module")
def motorcycle():
    left, right, disparity = stereo_motorcycle()
    return left, right, disparity


def _random_rgb(seed: int, shape=(40, 56, 3)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=shape, dtype=np.uint8)


# ---------------------------------------------------------------------------------------------------- conversion


def test_ssim_is_skimage_with_the_mono2stereo_parameters():
    pred, target = _random_rgb(0), _random_rgb(1)
    target[:20] = pred[:20]  # partly correlated so SSIM is far from 0
    ours = metrics.ssim(pred, target)
    reference = structural_similarity(pred, target, win_size=7, channel_axis=2, data_range=255)
    assert ours == pytest.approx(reference, abs=1e-12)
    # The parameters matter: skimage's default window (7) is the same, but another window or range differs.
    assert abs(ours - structural_similarity(pred, target, win_size=11, channel_axis=2, data_range=255)) > 1e-4
    assert abs(ours - structural_similarity(pred, target, win_size=7, channel_axis=2, data_range=100)) > 1e-4
    # per-channel SSIM averaged (channel_axis=2), not SSIM of the grey image
    per_channel = np.mean(
        [structural_similarity(pred[..., c], target[..., c], win_size=7, data_range=255) for c in range(3)]
    )
    assert ours == pytest.approx(per_channel, abs=1e-12)


def test_rmse_mae_psnr_hand_computed():
    left = np.zeros((8, 8, 3), np.uint8)
    target = np.full((8, 8, 3), 100, np.uint8)
    pred = target.copy()
    pred[:4] = 90  # half the pixels off by 10 (below the target: signed arithmetic needed)
    values = metrics.conversion_metrics(pred, target, left)
    assert values.rmse == pytest.approx(math.sqrt(50.0))
    assert values.mae == pytest.approx(5.0)
    assert values.psnr == pytest.approx(20 * math.log10(255 / math.sqrt(50.0)))


def test_identical_images_are_perfect():
    left, target = _random_rgb(2), _random_rgb(3)
    values = metrics.conversion_metrics(target, target, left)
    assert values.rmse == 0.0 and values.mae == 0.0
    assert math.isinf(values.psnr) and values.psnr > 0
    assert values.ssim == pytest.approx(1.0)
    assert values.siou == pytest.approx(1.0)  # random textures have Canny edges and differ from the left view


def test_siou_hand_built_case():
    left = np.zeros((40, 40, 3), np.uint8)
    target = left.copy()
    target[10:30, 10:30] = 200  # a bright square: Canny edges on its border, |target-left| > 5 inside
    pred = left.copy()
    pred[10:30, 10:20] = 200  # half the square
    edges_pred = cv2.Canny(cv2.cvtColor(pred, cv2.COLOR_BGR2GRAY), 100, 200) > 0
    edges_target = cv2.Canny(cv2.cvtColor(target, cv2.COLOR_BGR2GRAY), 100, 200) > 0
    edge_iou = (edges_pred & edges_target).sum() / (edges_pred | edges_target).sum()
    diff_iou = (10 * 20) / (20 * 20)  # moved pixels: half of the square is in both maps
    assert metrics.siou(pred, target, left) == pytest.approx(0.75 * edge_iou + 0.25 * diff_iou)
    assert 0.0 < edge_iou < 1.0


def test_siou_empty_sets_score_zero():
    flat = np.full((16, 16, 3), 7, np.uint8)
    # no edges anywhere and no pixel differs from the left view: both IoUs are 0/0 -> 0
    assert metrics.siou(flat, flat, flat) == 0.0
    assert metrics.iou(np.zeros((3, 3), bool), np.zeros((3, 3), bool)) == 0.0


def test_siou_differences_are_signed():
    left = np.full((16, 16, 3), 100, np.uint8)
    darker = np.full((16, 16, 3), 97, np.uint8)  # |97 - 100| = 3: not moved; uint8 wrap-around would give 253
    target = np.full((16, 16, 3), 120, np.uint8)
    # no edges -> the edge term is 0; the moved maps are empty (pred) vs full (target) -> IoU 0
    assert metrics.siou(darker, target, left) == 0.0
    # pred moved like the target: both full -> 0.25
    assert metrics.siou(np.full((16, 16, 3), 80, np.uint8), target, left) == pytest.approx(0.25)


def test_siou_gray_modes_differ_on_coloured_differences():
    left = np.zeros((16, 16, 3), np.uint8)
    pred = left.copy()
    pred[..., 0] = 30  # red only: BGR2GRAY on RGB weights it 0.114 (3.4 -> 3, not moved), RGB2GRAY 0.299 (9)
    target = pred.copy()
    assert metrics.siou(pred, target, left, gray="mono2stereo") == 0.0
    assert metrics.siou(pred, target, left, gray="rgb") == pytest.approx(0.25)
    with pytest.raises(ValueError, match="gray"):
        metrics.siou(pred, target, left, gray="hsv")


def test_conversion_metrics_check_inputs():
    image = _random_rgb(4)
    with pytest.raises(ValueError, match="`pred`"):
        metrics.conversion_metrics(image.astype(np.float32), image, image)
    with pytest.raises(ValueError, match="same shape"):
        metrics.conversion_metrics(image[:-1], image, image)


def test_motorcycle_right_view_against_itself_and_a_noisy_copy(motorcycle):
    import cv2

    left, right, _ = motorcycle
    values = metrics.conversion_metrics(right, right, left)
    assert (values.rmse, values.mae) == (0.0, 0.0)
    assert math.isinf(values.psnr)
    assert values.ssim == pytest.approx(1.0)
    assert values.siou == pytest.approx(1.0)
    noise = np.random.default_rng(3).integers(-12, 13, right.shape)
    noisy = np.clip(right.astype(int) + noise, 0, 255).astype(np.uint8)
    values = metrics.conversion_metrics(noisy, right, left)
    assert values.psnr == pytest.approx(cv2.PSNR(noisy, right), abs=1e-9)  # OpenCV's PSNR, peak 255
    assert values.rmse == pytest.approx(255 / 10 ** (cv2.PSNR(noisy, right) / 20), rel=1e-9)
    assert values.mae == pytest.approx(float(cv2.norm(noisy, right, cv2.NORM_L1)) / noisy.size, rel=1e-12)
    assert 0.2 < values.ssim < 0.95 and values.siou < 1.0


def simple_zbuffer_warp(left: np.ndarray, disparity: np.ndarray) -> np.ndarray:
    """Rounded forward warp to x - d where the nearest (largest d) wins; holes stay 0."""
    height, width = disparity.shape
    xs = np.arange(width)[None, :] - np.rint(disparity).astype(int)
    ys = np.repeat(np.arange(height)[:, None], width, axis=1)
    inside = (xs >= 0) & (xs < width)
    zbuffer = np.full((height, width), -np.inf)
    np.maximum.at(zbuffer, (ys[inside], xs[inside]), disparity[inside])
    winner = inside.copy()
    winner[inside] = disparity[inside] >= zbuffer[ys[inside], xs[inside]]
    warped = np.zeros_like(left)
    warped[ys[winner], xs[winner]] = left[winner]
    return warped


def test_motorcycle_warped_left_view_against_the_real_right_view(motorcycle):
    """Reported figures: the GT-disparity warp is far closer to the real right view than the left view is."""
    from mono2stereo_conv.eval.runner import fill_invalid_nearest

    left, right, disparity = motorcycle
    dense = fill_invalid_nearest(disparity)
    from mono2stereo_conv.synthesis import synthesize_view

    warped, holes = synthesize_view(left, dense, fill="fast")
    assert 0.0 < holes.mean() < 0.25
    warp_scores = metrics.conversion_metrics(warped, right, left)
    copy_scores = metrics.conversion_metrics(left, right, left)
    assert warp_scores.rmse < 0.65 * copy_scores.rmse
    assert warp_scores.ssim > copy_scores.ssim + 0.3
    assert warp_scores.siou > copy_scores.siou + 0.3
    simple_scores = metrics.conversion_metrics(simple_zbuffer_warp(left, dense), right, left)
    assert simple_scores.siou > copy_scores.siou + 0.3


# ---------------------------------------------------------------------------------------------------- disparity


def test_motorcycle_gt_as_prediction_scores_zero(motorcycle):
    _, _, disparity = motorcycle
    assert np.isinf(disparity).any()
    result = metrics.disparity_metrics(disparity, disparity)
    assert result.epe == 0.0
    assert result.bad == {7.0: 0.0, 9.0: 0.0, 15.0: 0.0}
    assert result.scale == pytest.approx(1.0)
    assert result.valid_pixels == int(np.isfinite(disparity).sum())


def test_motorcycle_half_scale_prediction_scores_zero_after_scaling(motorcycle):
    _, _, disparity = motorcycle
    half = np.where(np.isfinite(disparity), 0.5 * disparity, 0.0)  # a dense prediction (0 where GT is invalid)
    scaled = metrics.disparity_metrics(half, disparity)
    assert scaled.scale == pytest.approx(2.0)
    assert scaled.epe == pytest.approx(0.0, abs=1e-5)
    unscaled = metrics.disparity_metrics(half, disparity, scale="none")
    valid = np.isfinite(disparity)
    assert unscaled.epe == pytest.approx(float(np.mean(0.5 * disparity[valid])), rel=1e-6)
    assert unscaled.bad[7.0] > 50.0


def test_l1_scale_is_the_exact_epe_minimiser():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1, 60, size=5000)
    pred = gt * 0.37 * np.exp(rng.normal(0, 0.2, size=gt.size))  # multiplicative noise
    pred[:300] = rng.uniform(0, 200, size=300)  # outliers
    scale = metrics.optimal_scale(pred, gt, method="l1")
    def epe(s: float) -> float:
        return float(np.mean(np.abs(s * pred - gt)))
    numeric = minimize_scalar(epe, bounds=(0.01, 10), method="bounded", options={"xatol": 1e-10})
    assert epe(scale) <= numeric.fun + 1e-9
    assert epe(scale) < epe(scale * 1.001) and epe(scale) < epe(scale * 0.999)
    least_squares = metrics.optimal_scale(pred, gt, method="l2")
    assert least_squares == pytest.approx(float(np.dot(pred, gt) / np.dot(pred, pred)))
    assert epe(scale) < epe(least_squares)  # the L2 scale is not EPE-optimal with outliers


def test_optimal_scale_edge_cases():
    assert metrics.optimal_scale(np.zeros(4), np.ones(4)) == 1.0
    assert metrics.optimal_scale(np.array([]), np.array([])) == 1.0
    assert metrics.optimal_scale(np.array([1.0, 2.0]), np.array([3.0, 6.0]), method="none") == 1.0
    with pytest.raises(ValueError, match="method"):
        metrics.optimal_scale(np.ones(2), np.ones(2), method="median")


def test_validity_mask_and_thresholds():
    gt = np.array([[10.0, np.nan, np.inf], [0.0, -1.0, 20.0]], np.float32)
    pred = np.array([[18.0, np.nan, 5.0], [3.0, 3.0, 20.0]], np.float32)  # NaN where GT is invalid is fine
    result = metrics.disparity_metrics(pred, gt, scale="none", thresholds=(7.0, 9.0))
    assert result.valid_pixels == 2  # only the finite, > 0 GT pixels
    assert result.epe == pytest.approx(4.0)
    assert result.bad == {7.0: 50.0, 9.0: 0.0}
    masked = metrics.disparity_metrics(pred, gt, np.array([[False, True, True], [True, True, True]]), scale="none")
    assert masked.valid_pixels == 1 and masked.epe == 0.0
    fixed = metrics.disparity_metrics(pred, gt, scale=0.5)
    assert fixed.scale == 0.5 and fixed.epe == pytest.approx((1.0 + 10.0) / 2)


def test_disparity_metrics_reject_bad_predictions():
    gt = np.full((4, 4), 5.0, np.float32)
    with pytest.raises(ValueError, match="non-finite"):
        metrics.disparity_metrics(np.full((4, 4), np.inf, np.float32), gt)
    with pytest.raises(ValueError, match="same shape"):
        metrics.disparity_metrics(np.ones((4, 5), np.float32), gt)


def test_mean_metrics_skips_nan_and_keeps_inf():
    rows = [{"psnr": math.inf, "epe": 1.0}, {"psnr": 30.0, "epe": math.nan}, {"epe": 3.0}]
    means = metrics.mean_metrics(rows)
    assert math.isinf(means["psnr"]) and means["epe"] == 2.0



def test_ordered_keys_are_first_seen_and_unique():
    rows = [{"name": "a", "epe": 1.0}, {"psnr": 2.0, "name": "b"}, {"epe": 3.0, "bad_7": 0.0}]
    assert metrics.ordered_keys(rows) == ["name", "epe", "psnr", "bad_7"]
    assert metrics.ordered_keys([]) == []
