"""Fast background-aware fill: analytic disocclusions, halos and seams, thin structures, textured backgrounds, real
stereo data against cv2.inpaint (Telea)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from skimage import data
from skimage.metrics import peak_signal_noise_ratio
from test_warp import background_texture, motorcycle_disparity, rectangle_scene

from mono2stereo_conv.synthesis import fast_fill, forward_warp


def _is_background(colours: np.ndarray) -> np.ndarray:
    """Background texture is green-dominant, foreground red-dominant (see test_warp's textures)."""
    colours = colours.astype(np.int32)
    return colours[..., 1] > colours[..., 0] + 40


@pytest.mark.parametrize("background_d, foreground_d", [(2.0, 9.0), (2.3, 9.7), (-3.4, 4.25)])
def test_disocclusions_take_background_colour(background_d, foreground_d):
    scene = rectangle_scene(background_d=background_d, foreground_d=foreground_d)
    warped, holes, order = forward_warp(scene.left, scene.disparity, return_depth_order=True)
    filled = fast_fill(warped, holes, order)
    assert scene.disocclusion.sum() >= 20
    assert _is_background(filled[scene.disocclusion]).all()
    assert _is_background(filled[holes & ~scene.disocclusion]).all()  # the border is background too here
    kept = fast_fill(warped, holes, order, edge_erosion=0)
    np.testing.assert_array_equal(kept[~holes], warped[~holes])  # without erosion valid pixels are untouched
    rim = np.any(filled != warped, axis=-1) & ~holes  # with it, only background pixels beside the disocclusion
    assert rim.sum() <= 2 * scene.disocclusion.any(axis=1).sum()
    assert _is_background(warped[rim]).all()
    # close to the true (hidden) background texture (measured 21-22 grey levels mean: one colour per row of this
    # smooth texture; the foreground colour would be over 100 away)
    ys, xs = np.mgrid[0:holes.shape[0], 0:holes.shape[1]]
    hidden = background_texture(xs + background_d, ys)
    error = np.abs(filled.astype(np.float64) - hidden)[scene.disocclusion]
    assert error.mean() < 25.0
    assert (np.abs(filled.astype(np.float64) - hidden)[scene.disocclusion] < 100).all()


def test_foreground_fill_would_be_detected():
    # Sanity check of the test itself: filling from the near side (ignoring depth) fails the background check.
    scene = rectangle_scene()
    warped, holes, order = forward_warp(scene.left, scene.disparity, return_depth_order=True)
    inverted = np.where(holes, 0.0, 20.0 - order).astype(np.float32)  # near and far swapped
    filled = fast_fill(warped, holes, inverted)
    assert not _is_background(filled[scene.disocclusion]).all()


@pytest.mark.parametrize("margin, expect_halo", [(0, True), (1, False)])
def test_background_margin_skips_the_silhouette_pixel(margin, expect_halo):
    scene = rectangle_scene()
    left = scene.left.copy()
    rows = slice(3, 9)
    left[rows, 56] = (0, 0, 255)  # the background pixel right of the rectangle: a mixed, tinted silhouette pixel
    warped, holes, order = forward_warp(left, scene.disparity, return_depth_order=True)
    filled = fast_fill(warped, holes, order, background_margin=margin, vertical_smooth=1, window=1, edge_erosion=0)
    tinted = (filled[..., 2] == 255) & (filled[..., 0] == 0)
    assert bool((tinted & scene.disocclusion).any()) == expect_halo


def test_edge_erosion_removes_a_tinted_rim():
    scene = rectangle_scene()
    left = scene.left.copy()
    left[3:9, 56] = (0, 0, 255)
    warped, holes, order = forward_warp(left, scene.disparity, return_depth_order=True)
    rim = (warped[..., 2] == 255) & (warped[..., 0] == 0)
    assert rim.any()
    assert not ((fast_fill(warped, holes, order)[..., 2] == 255)).any()  # the default erosion removes it
    filled = fast_fill(warped, holes, order, edge_erosion=1)
    assert not ((filled[..., 2] == 255) & (filled[..., 0] == 0)).any()


def test_rows_with_no_valid_pixel_go_to_inpaint():
    rng = np.random.default_rng(0)
    warped = rng.integers(0, 256, size=(20, 30, 3), dtype=np.uint8)
    holes = np.zeros((20, 30), dtype=bool)
    holes[8:11] = True  # three whole rows: no row-wise source
    order = np.ones((20, 30), dtype=np.float32)
    filled = fast_fill(warped, holes, order)
    assert filled.dtype == np.uint8 and filled.shape == warped.shape
    # Telea fills from the rows above and below: the result lies within their colour range
    around = np.concatenate([warped[5:8], warped[11:14]]).reshape(-1, 3)
    assert (filled[holes] >= around.min(0)).all() and (filled[holes] <= around.max(0)).all()


def test_inputs_are_checked():
    warped = np.zeros((4, 5, 3), dtype=np.uint8)
    holes = np.zeros((4, 5), dtype=bool)
    order = np.zeros((4, 5), dtype=np.float32)
    with pytest.raises(ValueError, match="warped"):
        fast_fill(warped.astype(np.float32), holes, order)
    with pytest.raises(ValueError, match="holes"):
        fast_fill(warped, holes.astype(np.uint8), order)
    with pytest.raises(ValueError, match="depth_order"):
        fast_fill(warped, holes, order[:, :4])
    with pytest.raises(ValueError, match="vertical_smooth"):
        fast_fill(warped, holes, order, vertical_smooth=4)
    with pytest.raises(ValueError, match="window"):
        fast_fill(warped, holes, order, window=0)


def test_motorcycle_fast_fill_beats_telea_in_the_disocclusions(tmp_path):
    left, right, ground_truth = data.stereo_motorcycle()
    disparity, _ = motorcycle_disparity(ground_truth)
    warped, holes, order = forward_warp(left, disparity, return_depth_order=True)
    filled = fast_fill(warped, holes, order)
    telea = cv2.inpaint(warped, holes.astype(np.uint8) * 255, 3, cv2.INPAINT_TELEA)
    width = holes.shape[1]
    cols = np.arange(width)[None, :]
    has_left = np.maximum.accumulate(np.where(holes, -1, cols), axis=1) >= 0
    has_right = np.minimum.accumulate(np.where(holes, width, cols)[:, ::-1], axis=1)[:, ::-1] < width
    disocclusion = holes & has_left & has_right  # the border strip has no far side to copy from
    fast_psnr = peak_signal_noise_ratio(right[disocclusion], filled[disocclusion], data_range=255)
    telea_psnr = peak_signal_noise_ratio(right[disocclusion], telea[disocclusion], data_range=255)
    all_fast = peak_signal_noise_ratio(right[holes], filled[holes], data_range=255)
    all_telea = peak_signal_noise_ratio(right[holes], telea[holes], data_range=255)
    # Measured: disocclusions 16.18 dB (fast) vs 14.91 dB (Telea); all holes 16.72 vs 15.70.
    assert fast_psnr >= telea_psnr + 0.5
    assert all_fast >= all_telea
    crop = (slice(90, 190), slice(300, 420))
    strip = np.concatenate([right[crop], np.where(holes[crop][..., None], 255, warped[crop]).astype(np.uint8),
                            filled[crop], telea[crop]], axis=1)
    cv2.imwrite(str(tmp_path / "fill_crop.png"), cv2.resize(strip, None, fx=3, fy=3,
                                                            interpolation=cv2.INTER_NEAREST)[..., ::-1])


def test_motorcycle_with_model_like_soft_depth():
    """Depth at a quarter of the resolution, resized bilinearly (as a model's would be): soft depth edges."""
    left, right, ground_truth = data.stereo_motorcycle()
    disparity, known = motorcycle_disparity(ground_truth)
    height, width = disparity.shape
    small = cv2.resize(disparity, (width // 4, height // 4), interpolation=cv2.INTER_AREA)
    soft = cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)
    warped, holes, order = forward_warp(left, soft, return_depth_order=True)
    filled = fast_fill(warped, holes, order)
    telea = cv2.inpaint(warped, holes.astype(np.uint8) * 255, 3, cv2.INPAINT_TELEA)
    fast_psnr = peak_signal_noise_ratio(right[known], filled[known], data_range=255)
    telea_psnr = peak_signal_noise_ratio(right[known], telea[known], data_range=255)
    # Measured: 22.19 dB (fast) vs 21.77 dB (Telea) on every known pixel; in the holes, the only pixels where the
    # two fills differ, 16.87 vs 15.89 dB. Without edge snapping the fast fill gets 21.10 dB on every known pixel.
    assert fast_psnr >= telea_psnr
    in_holes = holes & known
    assert peak_signal_noise_ratio(right[in_holes], filled[in_holes], data_range=255) >= \
        peak_signal_noise_ratio(right[in_holes], telea[in_holes], data_range=255) + 0.5
    unsnapped, unsnapped_holes, unsnapped_order = forward_warp(left, soft, return_depth_order=True, snap_radius=0)
    hatched = fast_fill(unsnapped, unsnapped_holes, unsnapped_order)
    assert fast_psnr >= peak_signal_noise_ratio(right[known], hatched[known], data_range=255) + 0.5


# ------------------------------------------------------------------------------------------- viewer artefacts


def _layered_scene(background: np.ndarray, foreground_d: float = 12.0, background_d: float = 2.0,
                   x0: int = 30, x1: int = 49) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A near grey rectangle (columns x0..x1, every row) over the given (H, W, 3) background. Returns the left
    view, disparity, warped view, holes, warped disparity."""
    left = background.copy()
    left[:, x0:x1 + 1] = (128, 128, 128)
    disparity = np.full(background.shape[:2], background_d, dtype=np.float32)
    disparity[:, x0:x1 + 1] = foreground_d
    warped, holes, order = forward_warp(left, disparity, return_depth_order=True)
    return left, disparity, warped, holes, order


def _disocclusion(holes: np.ndarray, x1: int, foreground_d: float) -> np.ndarray:
    """The hole pixels right of the rectangle's right edge (not the border strip)."""
    xs = np.arange(holes.shape[1])[None, :]
    return holes & (xs > x1 - foreground_d) & (xs < x1 + 10)


@pytest.mark.parametrize("with_left", [False, True])
def test_thin_background_structure_is_not_drawn_twice(with_left):
    # A dark one-pixel twig in the background, 3 columns right of the silhouette: the fill must not copy it into the
    # hole (a reflected or repeated copy is a second twig beside the first).
    background = np.full((16, 96, 3), (200, 190, 170), dtype=np.uint8)
    background[:, 53] = (20, 20, 20)
    left, _, warped, holes, order = _layered_scene(background)
    hole = _disocclusion(holes, 49, 12.0)
    assert hole.sum() >= 16 * 9
    twig_visible = (warped[..., 0] < 60) & ~holes
    assert twig_visible.any(axis=1).all()  # the real twig is still there, once per row
    filled = fast_fill(warped, holes, order, left=left if with_left else None)
    assert (filled[hole].astype(int) - (200, 190, 170)).__abs__().max() <= 2  # no dark copy in the hole
    assert ((filled[..., 0] < 60).sum(axis=1) == twig_visible.sum(axis=1)).all()


@pytest.mark.parametrize("with_left", [False, True])
def test_textured_background_gives_no_pale_band(with_left):
    # Dark background with sparse bright specks: the fill must look like the background (dark), not like its
    # average or a smear of the specks (a pale band in the shape of the disocclusion).
    rng = np.random.default_rng(1)
    background = np.full((48, 96, 3), 40, dtype=np.uint8)
    specks = rng.random((48, 96)) < 0.1
    background[specks] = 230
    left, _, warped, holes, order = _layered_scene(background)
    hole = _disocclusion(holes, 49, 12.0)
    filled = fast_fill(warped, holes, order, left=left if with_left else None).astype(np.float64)
    band = filled[hole].mean()
    # Measured 45 grey levels mean in the hole (the background's median is 40, its mean 59)
    assert band <= 50.0
    assert np.median(filled[hole]) <= 45.0


@pytest.mark.parametrize("with_left", [False, True])
def test_no_dark_seam_on_the_background_side(with_left):
    # A real silhouette pixel is a mix of foreground and background: darken the background column right of the
    # rectangle (the anti-aliased edge of a dark object). After the fill no column next to the fill region may be
    # darker than the background.
    background = np.full((16, 96, 3), (180, 170, 160), dtype=np.uint8)
    left = background.copy()
    left[:, 30:50] = (10, 10, 10)
    left[:, 50] = (95, 90, 85)  # half foreground, half background
    disparity = np.full((16, 96), 2.0, dtype=np.float32)
    disparity[:, 30:50] = 12.0
    warped, holes, order = forward_warp(left, disparity, return_depth_order=True)
    filled = fast_fill(warped, holes, order, left=left if with_left else None).astype(int)
    hole_cols = np.flatnonzero(_disocclusion(holes, 49, 12.0).any(axis=0))
    beyond = filled[:, hole_cols.max() + 1:hole_cols.max() + 4]  # the background side of the disocclusion
    assert (beyond >= np.array((180, 170, 160)) - 3).all()
    assert (filled[:, hole_cols] >= np.array((180, 170, 160)) - 3).all()
    seam = fast_fill(warped, holes, order, edge_erosion=0).astype(int)[:, hole_cols.max() + 1]
    assert (seam < 120).all()  # without the erosion the mixed pixel stays: the test can see a seam


# ------------------------------------------------------------------------------------------- steadiness by design


def _one_run(difference: float) -> np.ndarray:
    """A 10-pixel hole run between a red side (disparity 10) and a green side (10 - difference, the far one)."""
    warped = np.zeros((1, 20, 3), dtype=np.uint8)
    warped[0, :5] = (200, 0, 0)
    warped[0, 15:] = (0, 200, 0)
    holes = np.zeros((1, 20), dtype=bool)
    holes[0, 5:15] = True
    order = np.where(holes, 0.0, 10.0).astype(np.float32)
    order[0, 15:] = 10.0 - difference
    return fast_fill(warped, holes, order, vertical_smooth=1, edge_erosion=0)[0, 5:15].astype(float)


def test_crack_to_disocclusion_is_a_continuous_ramp():
    from mono2stereo_conv.synthesis.fill import DEFAULT_SAME_SURFACE_PX, SURFACE_RAMP_PX

    crack = _one_run(DEFAULT_SAME_SURFACE_PX - SURFACE_RAMP_PX / 2 - 0.1)
    disocclusion = _one_run(DEFAULT_SAME_SURFACE_PX + SURFACE_RAMP_PX / 2 + 0.1)
    assert crack[0, 0] > crack[-1, 0] and crack[-1, 1] > crack[0, 1]  # a linear blend from red to green
    np.testing.assert_array_equal(disocclusion, np.tile([0.0, 200.0, 0.0], (10, 1)))  # the far (green) side only
    # Across the middle of the ramp a 0.1 px change moves the colour by the ramp's slope (200 * 0.1 / 4 = 5 grey
    # levels at most), not by the jump of a hard switch from the blend to the far side (up to 180).
    below, above = _one_run(DEFAULT_SAME_SURFACE_PX - 0.05), _one_run(DEFAULT_SAME_SURFACE_PX + 0.05)
    assert np.abs(above - below).max() <= 6
    half = _one_run(DEFAULT_SAME_SURFACE_PX)
    np.testing.assert_allclose(half, (crack + disocclusion) / 2, atol=1.0)  # halfway up the ramp


def test_left_view_colours_do_not_move_with_a_sub_pixel_depth_change():
    # A textured background (a different colour every column) behind a near rectangle: the disocclusion's colour
    # read from the left view at exact columns is the same when the background's disparity moves by a fraction of
    # a pixel; read between the warped samples it moves with the sub-pixel phase.
    rng = np.random.default_rng(3)
    background = np.repeat(rng.integers(0, 256, size=(1, 96, 3), dtype=np.uint8), 8, axis=0)
    runs_left, runs_warped = [], []
    for background_d in (2.0, 2.3):
        left, _, warped, holes, order = _layered_scene(background, background_d=background_d)
        hole = _disocclusion(holes, 49, 12.0)
        runs_left.append(fast_fill(warped, holes, order, left=left, vertical_smooth=1)[hole].astype(int))
        runs_warped.append(fast_fill(warped, holes, order, vertical_smooth=1)[hole].astype(int))
    # the first pixel of the hole can be the 2.3 warp's extra column; compare the common, constant row colour
    assert (runs_left[0][-1] == runs_left[1][-1]).all()
    assert np.abs(runs_warped[0][-1] - runs_warped[1][-1]).max() > 3
    # and it is the median of the left view's pixels 1..5 columns beyond the silhouette (column 50)
    np.testing.assert_array_equal(runs_left[0][-1], np.median(background[0, 51:56].astype(float), axis=0))


def test_left_must_match_the_warped_view():
    warped = np.zeros((4, 5, 3), dtype=np.uint8)
    holes = np.zeros((4, 5), dtype=bool)
    order = np.zeros((4, 5), dtype=np.float32)
    with pytest.raises(ValueError, match="left"):
        fast_fill(warped, holes, order, left=np.zeros((4, 6, 3), dtype=np.uint8))


BLUE, GREEN, RED, YELLOW, PURPLE = (0, 0, 200), (0, 200, 0), (200, 0, 0), (220, 220, 0), (160, 0, 160)


def _row_scene(segments, height=6):
    """A left view and its disparity from (columns, colour, disparity) segments, the same in every row."""
    width = max(cols.stop for cols, _, _ in segments)
    left = np.zeros((height, width, 3), dtype=np.uint8)
    disparity = np.zeros((height, width), dtype=np.float32)
    for cols, colour, d in segments:
        left[:, cols] = colour
        disparity[:, cols] = d
    return left, disparity


@pytest.mark.parametrize("with_disparity", [False, True])
def test_layered_pixels_are_looked_past(with_disparity):
    """A wide near surface (green, d 25) jumps over the far background (blue, d 2) left of it: three blue pixels
    land right of it, beside the disocclusion whose real content is the red surface (d 10) that continues behind
    the green one. Those blue pixels come and go as the depth changes; taken as the hole's side (blue is farther
    than red) they would paint the whole hole blue. Looked past, the hole is red."""
    left, disparity = _row_scene([(slice(0, 30), BLUE, 2.0), (slice(30, 50), GREEN, 25.0), (slice(50, 80), RED, 10.0)])
    warped, holes, order = forward_warp(left, disparity, return_depth_order=True)
    np.testing.assert_array_equal(warped[0, 25:28], [BLUE] * 3)  # the layered pixels, right of the green surface
    assert holes[0, 28:40].all() and not holes[0, 27] and not holes[0, 40]
    filled = fast_fill(warped, holes, order, left=left, disparity=disparity if with_disparity else None)
    np.testing.assert_array_equal(filled[:, 28:40], np.broadcast_to(RED, (6, 12, 3)))
    np.testing.assert_array_equal(filled[:, 25:27], warped[:, 25:27])  # the layered pixels themselves are kept


def test_background_behind_the_occluder_is_read_even_where_the_warp_hides_it():
    """Left view: a near surface (green, d 20), a 5-px background strip (yellow, d 4), a middle surface (purple,
    d 12). In the right view purple covers the strip, yet what the hole beside green really hides is the strip's
    surface, which continues behind green. With the disparity the fill reads it from the left view (yellow); from
    the warped view alone it can only take purple. And when purple is a little farther (d 8) and the strip shows
    again, both give yellow: with the disparity the hole does not change colour between the two frames."""
    def scene(purple_d):
        return _row_scene([(slice(0, 20), GREEN, 20.0), (slice(20, 40), GREEN, 20.0), (slice(40, 45), YELLOW, 4.0),
                           (slice(45, 80), PURPLE, purple_d)])

    for purple_d, strip_visible in ((12.0, False), (8.0, True)):
        left, disparity = scene(purple_d)
        warped, holes, order = forward_warp(left, disparity, return_depth_order=True)
        assert (warped[0] == YELLOW).all(axis=1).any() == strip_visible
        run = np.flatnonzero(holes[0, :40])
        with_disparity = fast_fill(warped, holes, order, left=left, disparity=disparity, vertical_smooth=1)
        np.testing.assert_array_equal(with_disparity[0, run[1:-1]], np.broadcast_to(YELLOW, (len(run) - 2, 3)))
        warped_only = fast_fill(warped, holes, order, left=left, vertical_smooth=1)[0, run[1:-1]]
        assert (warped_only == (YELLOW if strip_visible else PURPLE)).all()


def test_disparity_needs_left_and_must_match():
    warped = np.zeros((4, 5, 3), dtype=np.uint8)
    holes = np.zeros((4, 5), dtype=bool)
    order = np.zeros((4, 5), dtype=np.float32)
    with pytest.raises(ValueError, match="disparity must be .* without left"):
        fast_fill(warped, holes, order, disparity=order)
    with pytest.raises(ValueError, match="disparity must be"):
        fast_fill(warped, holes, order, left=warped, disparity=order[:, :4])
    with pytest.raises(ValueError, match="disparity must be"):
        fast_fill(warped, holes, order, left=warped, disparity=order.astype(np.int32))


def test_far_pixels_in_the_cracks_of_a_steep_surface_are_hidden():
    """A near surface whose disparity steps by 2 px per column (more than the warp joins) is warped with 2-px
    cracks, and the far background it was carried past lands in them: blue specks on a green surface. They are
    filled as cracks of the green surface; a real slit, whose background lies between its sides in the left view,
    is kept."""
    left, disparity = _row_scene([(slice(0, 100), BLUE, 2.0), (slice(100, 116), GREEN, 0.0),
                                  (slice(116, 200), RED, 2.0)], height=4)
    disparity[:, 100:116] = 40 - 2 * np.arange(16, dtype=np.float32)
    warped, holes, order = forward_warp(left, disparity, return_depth_order=True, snap_radius=0)
    specks = (warped[0, 60:98] == BLUE).all(axis=1)
    assert specks.sum() >= 20 and not holes[0, 60:98].any()  # the cracks are full of valid blue pixels
    filled = fast_fill(warped, holes, order, left=left, disparity=disparity)
    np.testing.assert_array_equal(filled[:, 60:98], np.broadcast_to(GREEN, (4, 38, 3)))
    left, disparity = _row_scene([(slice(0, 30), BLUE, 2.0), (slice(30, 40), GREEN, 20.0), (slice(40, 42), BLUE, 2.0),
                                  (slice(42, 52), GREEN, 20.0), (slice(52, 80), BLUE, 2.0)], height=4)
    warped, holes, order = forward_warp(left, disparity, return_depth_order=True)
    filled = fast_fill(warped, holes, order, left=left, disparity=disparity)
    np.testing.assert_array_equal(filled[:, 38:40], warped[:, 38:40])  # the slit's background, where it lands
    np.testing.assert_array_equal(warped[0, 38:40], [BLUE, BLUE])
