"""Forward warp: analytic known-geometry scenes, real stereo data, numpy/torch agreement.

Scenes are rendered analytically for both eyes. Convention: left[y, x] ≈ right[y, x - d]; pixel x of the left
view covers [x - 0.5, x + 0.5). A surface's colour is a smooth function of the continuous left-view column, so the
right view at pixel centre t shows the surface point with left column s = t + d(s).
The scene builders are imported by test_fill.py as well.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pytest
import torch
from skimage import data
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from middlebury import motorcycle_disparity  # also imported from here by test_fill and test_steadiness

from mono2stereo_conv.synthesis import forward_warp
from mono2stereo_conv.synthesis.warp import DEFAULT_EDGE_THRESHOLD


def background_texture(s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Green-dominant smooth texture (float RGB) at continuous left column s, row y."""
    s, y = np.broadcast_arrays(s, y)
    return np.stack([50 + 20 * np.sin(2 * np.pi * s / 40 + y / 3),
                     150 + 50 * np.sin(2 * np.pi * s / 32 + y / 5),
                     70 + 30 * np.cos(2 * np.pi * s / 36)], axis=-1)


def foreground_texture(s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Red-dominant smooth texture (float RGB)."""
    s, y = np.broadcast_arrays(s, y)
    return np.stack([190 + 45 * np.sin(2 * np.pi * s / 30 + y / 4),
                     40 + 15 * np.cos(2 * np.pi * s / 34),
                     50 + 20 * np.sin(2 * np.pi * s / 38 + y / 6)], axis=-1)


@dataclass
class Scene:
    left: np.ndarray  # (H, W, 3) uint8
    disparity: np.ndarray  # (H, W) float32
    right: np.ndarray  # (H, W, 3) float64 analytic right view (0 at holes)
    holes: np.ndarray  # (H, W) bool analytic disocclusions + border
    disocclusion: np.ndarray  # (H, W) bool holes hidden behind the foreground in the left view (not border)
    near_edge: np.ndarray  # (H, W) bool right-view pixels within 1.5 px of a depth/hole/border edge


def rectangle_scene(height: int = 12, width: int = 96, background_d: float = 2.0, foreground_d: float = 9.0,
                    x0: int = 36, x1: int = 55, y0: int = 3, y1: int = 8) -> Scene:
    """A fronto-parallel textured background plane and a nearer textured rectangle (columns x0..x1, rows y0..y1)."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    in_rows = (ys >= y0) & (ys <= y1)
    fg_left = in_rows & (xs >= x0) & (xs <= x1)
    left = np.where(fg_left[..., None], foreground_texture(xs, ys), background_texture(xs, ys))
    disparity = np.where(fg_left, foreground_d, background_d).astype(np.float32)
    rect_lo, rect_hi = x0 - 0.5, x1 + 0.5
    s_fg = xs + foreground_d
    fg_visible = in_rows & (s_fg >= rect_lo) & (s_fg < rect_hi)
    s_bg = xs + background_d
    bg_hidden = in_rows & (s_bg >= rect_lo) & (s_bg < rect_hi)
    bg_outside = (s_bg < -0.5) | (s_bg >= width - 0.5)
    right = np.where(fg_visible[..., None], foreground_texture(s_fg, ys), background_texture(s_bg, ys))
    holes = ~fg_visible & (bg_hidden | bg_outside)
    right[holes] = 0
    disocclusion = holes & bg_hidden
    # Distances to the edges in the right view: fg silhouette, hole edges, border edge.
    edges = [rect_lo - foreground_d, rect_hi - foreground_d, rect_lo - background_d, rect_hi - background_d,
             -0.5 - background_d, width - 0.5 - background_d]
    near_edge = np.zeros((height, width), dtype=bool)
    for edge in edges:
        near_edge |= np.abs(xs - edge) <= 1.5
    return Scene(np.clip(np.round(left), 0, 255).astype(np.uint8), disparity, right, holes, disocclusion, near_edge)


def slanted_scene(height: int = 6, width: int = 96, offset: float = 40.0, gradient: float = -0.4) -> Scene:
    """A slanted textured plane d(x) = offset + gradient·x (gradient < 0 stretches it in the right view)."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    left = background_texture(xs, ys)
    disparity = (offset + gradient * xs).astype(np.float32)
    source = (xs + offset) / (1.0 - gradient)  # s - d(s) = t  =>  s = (t + offset) / (1 - gradient)
    holes = (source < -0.5) | (source >= width - 0.5)
    right = background_texture(source, ys)
    right[holes] = 0
    stretch = 1.0 - gradient
    first_edge = 0 - offset - gradient * 0 - 0.5
    last_edge = (width - 1) * stretch - offset + 0.5
    near_edge = (np.abs(xs - first_edge) <= 1.5) | (np.abs(xs - last_edge) <= 1.5 * stretch)
    return Scene(np.clip(np.round(left), 0, 255).astype(np.uint8), disparity, right, holes,
                 np.zeros_like(holes), near_edge)


# ----------------------------------------------------------------------------------------------------- the tests


@pytest.mark.parametrize("background_d, foreground_d", [(2.0, 9.0), (2.3, 9.7), (-3.4, 4.25)])
def test_rectangle_matches_analytic_right_view(background_d, foreground_d):
    scene = rectangle_scene(background_d=background_d, foreground_d=foreground_d)
    warped, holes = forward_warp(scene.left, scene.disparity)
    np.testing.assert_array_equal(holes, scene.holes)
    assert scene.disocclusion.sum() > 0
    valid = ~holes
    error = np.abs(warped.astype(np.float64) - np.round(scene.right))
    assert error[valid & ~scene.near_edge].max() <= 1.0
    # At the edges the colour still belongs to the right surface (within the texture's half-pixel slope).
    assert error[valid].max() <= 12.0


@pytest.mark.parametrize("gradient", [-0.4, -0.9, 0.3])
def test_slanted_plane_has_no_cracks_and_is_sub_pixel_accurate(gradient):
    scene = slanted_scene(offset=40.0 if gradient < 0 else 2.0, gradient=gradient)
    warped, holes = forward_warp(scene.left, scene.disparity)
    interior = ~scene.near_edge
    np.testing.assert_array_equal(holes[interior], scene.holes[interior])
    valid = ~holes & interior
    assert valid.sum() > 100
    assert np.abs(warped.astype(np.float64) - np.round(scene.right))[valid].max() <= 1.0


@pytest.mark.parametrize("far_d, near_d", [(1.0, 5.0), (-5.0, -1.0)])
def test_nearer_surface_wins_the_z_buffer(far_d, near_d):
    # Pixel 8 (near) and pixel 8 - (near_d - far_d) (far) land on the same right-view pixel: the near one wins.
    image = np.zeros((1, 16, 3), dtype=np.uint8)
    image[0, :, 0] = np.arange(16) * 15
    disparity = np.full((1, 16), far_d, dtype=np.float32)
    disparity[0, 8] = near_d
    target = int(8 - near_d)
    warped, holes, order = forward_warp(image, disparity, return_depth_order=True)
    assert warped[0, target, 0] == image[0, 8, 0] and order[0, target] == near_d
    # the near pixel leaves a one-pixel disocclusion where it would have been on the far surface
    assert holes[0, int(8 - far_d)] and holes.sum() == 1 + abs(int(far_d))


def test_depth_order_output_is_the_winning_disparity():
    scene = rectangle_scene()
    _, holes, order = forward_warp(scene.left, scene.disparity, return_depth_order=True)
    assert order.dtype == np.float32
    assert set(np.unique(order[~holes]).tolist()) == {2.0, 9.0}
    assert (order[holes] == 0).all()


def test_numpy_and_torch_agree_and_batching_is_per_frame():
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, size=(3, 20, 40, 3), dtype=np.uint8)
    disparity = np.cumsum(rng.normal(0.0, 0.6, size=(3, 20, 40)), axis=2).astype(np.float32) + 3.0
    disparity[:, 5:12, 10:20] += 6.0  # a depth edge
    np_warped, np_holes, np_order = forward_warp(images, disparity, return_depth_order=True)
    t_warped, t_holes, t_order = forward_warp(torch.from_numpy(images), torch.from_numpy(disparity),
                                              return_depth_order=True)
    assert isinstance(t_warped, torch.Tensor) and t_warped.dtype == torch.uint8
    np.testing.assert_array_equal(np_warped, t_warped.numpy())
    np.testing.assert_array_equal(np_holes, t_holes.numpy())
    np.testing.assert_allclose(np_order, t_order.numpy(), atol=1e-5)
    for index in range(3):
        single, single_holes = forward_warp(images[index], disparity[index])
        np.testing.assert_array_equal(single, np_warped[index])
        np.testing.assert_array_equal(single_holes, np_holes[index])
    # float input stays float and agrees with the uint8 result after rounding
    f_warped, _ = forward_warp(torch.from_numpy(images).float(), torch.from_numpy(disparity))
    assert f_warped.dtype == torch.float32
    np.testing.assert_array_equal(f_warped.round().to(torch.uint8).numpy(), np_warped)


def test_motorcycle_warp_matches_real_right_view():
    left, right, ground_truth = data.stereo_motorcycle()
    disparity, known = motorcycle_disparity(ground_truth)
    with_known = np.concatenate([left.astype(np.float32), known[..., None].astype(np.float32)], axis=-1)
    scores = {}
    for direction in (1, -1):
        warped, holes = forward_warp(with_known, direction * disparity)
        evaluated = ~holes & (warped[..., 3] > 0.999)  # only pixels that came from known disparity only
        predicted = np.clip(np.round(warped[..., :3]), 0, 255).astype(np.uint8)
        psnr = peak_signal_noise_ratio(right[evaluated], predicted[evaluated], data_range=255)
        _, ssim_map = structural_similarity(right, predicted, channel_axis=2, win_size=7, data_range=255, full=True)
        inside = cv2.erode(evaluated.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)  # whole 7x7 windows
        scores[direction] = (psnr, float(ssim_map.mean(axis=-1)[inside].mean()), evaluated.mean())
    psnr, ssim, coverage = scores[1]
    # Measured on this data: PSNR 28.85 dB, SSIM 0.964, 82 % of the pixels evaluated (28.63 / 0.963 unsnapped).
    assert psnr >= 28.0 and ssim >= 0.95 and coverage >= 0.75
    wrong_psnr, wrong_ssim, _ = scores[-1]  # measured: 11.68 dB, 0.338
    assert wrong_psnr <= psnr - 10.0 and wrong_ssim <= ssim - 0.4


def test_soft_depth_edges_are_snapped_instead_of_flying_into_the_hole():
    # A sharp 2 -> 14 px step, then resized 4x down and up bilinearly as a model's depth would be: a 4-pixel ramp.
    sharp = np.full((4, 64), 2.0, dtype=np.float32)
    sharp[:, :32] = 14.0
    soft = cv2.resize(cv2.resize(sharp, (16, 4), interpolation=cv2.INTER_AREA), (64, 4),
                      interpolation=cv2.INTER_LINEAR)
    ramp = (soft > 2.5) & (soft < 13.5)
    assert ramp[0].sum() >= 3
    image = np.full((4, 64, 3), 100, dtype=np.uint8)

    def isolated_valid_pixels(holes: np.ndarray) -> int:  # valid pixels with holes on both sides
        return int((~holes[:, 1:-1] & holes[:, :-2] & holes[:, 2:]).sum())

    _, holes_raw = forward_warp(image, soft, snap_radius=0)
    _, holes_snapped, order = forward_warp(image, soft, return_depth_order=True)
    assert isolated_valid_pixels(holes_raw) > 0
    assert isolated_valid_pixels(holes_snapped) == 0
    # every visible pixel now belongs to one of the two plateaus' surfaces: the plateau itself or a ramp pixel
    # joined to it (within the join threshold), never one stranded between the two
    visible = order[~holes_snapped]
    near_plateau = np.minimum(np.abs(visible - 2.0), np.abs(visible - 14.0))
    assert near_plateau.max() <= DEFAULT_EDGE_THRESHOLD
    # one solid disocclusion per row, as wide as the step minus the edge pixel's half footprints
    assert (holes_snapped[:, :50].sum(axis=1) >= 10).all()


@pytest.mark.parametrize("bad", ["shape", "dtype", "inf", "mixed"])
def test_invalid_inputs_raise_value_error_naming_the_argument(bad):
    image = np.zeros((4, 6, 3), dtype=np.uint8)
    disparity = np.zeros((4, 6), dtype=np.float32)
    if bad == "shape":
        disparity, name = np.zeros((4, 5), dtype=np.float32), "disparity"
    elif bad == "dtype":
        disparity, name = np.zeros((4, 6), dtype=np.int32), "disparity"
    elif bad == "inf":
        disparity[1, 1], name = np.inf, "finite"
    else:
        disparity, name = torch.zeros(4, 6), "both"
    with pytest.raises(ValueError, match=name):
        forward_warp(image, disparity)


def test_cpu_row_blocks_give_the_same_result_as_one_pass():
    # (2, 400, 700) exceeds the CPU block size, each single frame does not: blocked batch == per-frame passes.
    rng = np.random.default_rng(1)
    images = rng.integers(0, 256, size=(2, 400, 700, 3), dtype=np.uint8)
    disparity = (np.cumsum(rng.normal(0.0, 0.5, size=(2, 400, 700)), axis=2) % 30).astype(np.float32)
    batched, batched_holes = forward_warp(torch.from_numpy(images), torch.from_numpy(disparity))
    for index in range(2):
        single, single_holes = forward_warp(images[index], disparity[index])
        np.testing.assert_array_equal(batched[index].numpy(), single)
        np.testing.assert_array_equal(batched_holes[index].numpy(), single_holes)


def test_one_pixel_steps_stay_joined_under_a_small_depth_gain():
    # A slanted surface in integer disparity, stepping 1 px per pixel (ground-truth or quantised depth): with the
    # depth 2 % larger (next frame) the steps are 1.02 px; they must stay one stretched surface, not crack open.
    disparity = np.repeat(np.clip(40.0 - np.arange(64, dtype=np.float32), 10.0, 30.0)[None, :], 2, axis=0)
    image = np.full((2, 64, 3), 90, dtype=np.uint8)
    inside = slice(0, 16)  # right-view columns of the stretched part (left columns 20..28), away from the border
    for gain in (1.0, 1.02, 1.2):
        _, holes = forward_warp(image, disparity * np.float32(gain))
        assert not holes[:, inside].any(), gain
    _, cracked = forward_warp(image, disparity * np.float32(1.02), edge_threshold=1.0)
    assert cracked[:, inside].any()  # a join threshold of exactly 1 px opens a crack at every step
