"""The numpy fast fill (``synthesis/fill.py``) is a copy, kept for CPU speed, of the reference torch fill
(``torchpath/fast_fill.py``): every output pixel equal, on synthetic scenes, real pictures with box disparities and
Middlebury motorcycle (ground truth, model-like soft, behind the screen, wide), uint8 and uint16, each optional
input and option set. Any divergence of the two fails here."""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest
import torch
from middlebury import motorcycle_disparity
from skimage import data
from test_warp import rectangle_scene, slanted_scene

from mono2stereo_conv.synthesis import fast_fill, forward_warp
from mono2stereo_conv.torchpath.fast_fill import fast_fill_batch


def _boxes(picture: np.ndarray, seed: int, height: int = 180, width: int = 320, far: float = 2.0,
           near: tuple[float, float] = (8.0, 30.0)) -> tuple[np.ndarray, np.ndarray]:
    """A real picture resized, a floor ramp and near boxes at random places (bench_warp's frame, smaller)."""
    image = cv2.resize(picture, (width, height), interpolation=cv2.INTER_AREA)
    disparity = far + 10.0 * np.mgrid[0:height, 0:width][0].astype(np.float32) / height
    rng = np.random.default_rng(seed)
    for _ in range(6):
        x0, y0 = rng.integers(0, width - 60), rng.integers(0, height - 50)
        w, h = rng.integers(12, 90), rng.integers(12, 70)
        box = disparity[y0:y0 + h, x0:x0 + w]
        np.maximum(box, rng.uniform(*near), out=box)
    return image, disparity.astype(np.float32)


@functools.lru_cache(maxsize=1)
def _motorcycle() -> tuple[np.ndarray, np.ndarray]:
    left, _, ground_truth = data.stereo_motorcycle()
    disparity, _ = motorcycle_disparity(ground_truth)
    return left, np.nan_to_num(disparity, nan=0.0, posinf=0.0, neginf=0.0)


def _motorcycle_soft() -> tuple[np.ndarray, np.ndarray]:
    """Depth at a quarter of the resolution, resized bilinearly (a model's soft depth edges)."""
    left, disparity = _motorcycle()
    height, width = disparity.shape
    small = cv2.resize(disparity, (width // 4, height // 4), interpolation=cv2.INTER_AREA)
    return left, cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)


def _scene(kind) -> tuple[np.ndarray, np.ndarray]:
    scene = kind()
    return scene.left, scene.disparity


SCENES = {
    "rectangle": lambda: _scene(rectangle_scene),
    "rectangle-behind": lambda: _scene(lambda: rectangle_scene(24, 96, -3.4, 4.25)),
    "slanted": lambda: _scene(lambda: slanted_scene(8, 96, 40.0, -0.4)),
    "astronaut-boxes": lambda: _boxes(data.astronaut(), 0),
    "coffee-boxes": lambda: _boxes(data.coffee(), 1),
    "chelsea-boxes-behind": lambda: _boxes(data.chelsea(), 2, far=-12.0, near=(-4.0, 16.0)),
    "rocket-boxes-wide": lambda: _boxes(data.rocket(), 3, near=(40.0, 90.0)),
    "motorcycle": _motorcycle,
    "motorcycle-soft": _motorcycle_soft,
    "motorcycle-behind": lambda: (_motorcycle()[0], _motorcycle()[1] - 40.0),
    "motorcycle-half": lambda: (_motorcycle()[0], _motorcycle()[1] * np.float32(0.5)),
}
READS = ["warped", "left", "disparity"]


def _deep(image: np.ndarray) -> np.ndarray:
    """A uint16 picture with 16-bit detail below the 8-bit levels (not a mere x257 of the uint8 one)."""
    noise = np.random.default_rng(7).integers(0, 257, image.shape)
    return (image.astype(np.int64) * 257 - noise).clip(0, 65535).astype(np.uint16)


def _both(image: np.ndarray, disparity: np.ndarray, reads: str, **options) -> tuple[np.ndarray, np.ndarray, dict]:
    warped, holes, order = forward_warp(image, disparity, return_depth_order=True)
    kwargs = {"left": image if reads != "warped" else None, "disparity": disparity if reads == "disparity" else None}
    copy = fast_fill(warped, holes, order, **kwargs, **options)
    tensors = {k: None if v is None else torch.from_numpy(np.ascontiguousarray(v))[None] for k, v in kwargs.items()}
    reference = fast_fill_batch(*(torch.from_numpy(x)[None] for x in (warped, holes, order)), **tensors,
                                **options)[0].numpy()
    return copy, reference, {"warped": warped, "holes": holes}


@pytest.mark.parametrize("deep", [False, True], ids=["uint8", "uint16"])
@pytest.mark.parametrize("reads", READS)
@pytest.mark.parametrize("scene", list(SCENES))
def test_numpy_fill_is_an_exact_copy_of_the_torch_fill(scene, reads, deep):
    image, disparity = SCENES[scene]()
    image = _deep(image) if deep else image
    copy, reference, warp = _both(image, np.ascontiguousarray(disparity, dtype=np.float32), reads)
    assert warp["holes"].mean() > 0.005  # there are holes to fill
    assert copy.dtype == reference.dtype == image.dtype
    assert (reference != warp["warped"])[warp["holes"]].any()  # filled, not left black
    np.testing.assert_array_equal(copy, reference)


OPTIONS = [{"edge_erosion": 0, "background_margin": 0}, {"window": 1}, {"window": 9, "background_margin": 3},
           {"vertical_smooth": 1}, {"vertical_smooth": 5, "same_surface_px": 1.0}, {"edge_erosion": 8},
           {"same_surface_px": 9.0, "inpaint_radius": 1}]


@pytest.mark.parametrize("options", OPTIONS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()))
@pytest.mark.parametrize("scene", ["motorcycle-soft", "astronaut-boxes"])
def test_the_copy_equals_the_reference_for_every_option(scene, options):
    image, disparity = SCENES[scene]()
    copy, reference, _ = _both(image, disparity, "disparity", **options)
    np.testing.assert_array_equal(copy, reference)


@pytest.mark.parametrize("deep", [False, True], ids=["uint8", "uint16"])
def test_rows_no_run_can_fill_go_through_the_one_telea_step(deep):
    """An all-hole row (a disparity wider than the frame) is inpainted identically by both (one Telea step)."""
    image, disparity = SCENES["astronaut-boxes"]()
    image = _deep(image) if deep else image
    warped, holes, order = forward_warp(image, disparity, return_depth_order=True)
    holes[40:43] = True
    warped[40:43] = 0
    copy = fast_fill(warped, holes, order)
    reference = fast_fill_batch(*(torch.from_numpy(x)[None] for x in (warped, holes, order)))[0].numpy()
    assert copy[40:43].any()
    np.testing.assert_array_equal(copy, reference)


def test_a_one_line_change_of_the_copy_is_caught(monkeypatch):
    """The guard can fail: the copy's ramp shifted by a quarter pixel diverges from the reference."""
    from mono2stereo_conv.synthesis import fill

    image, disparity = SCENES["motorcycle-soft"]()
    monkeypatch.setattr(fill, "SURFACE_RAMP_PX", fill.SURFACE_RAMP_PX + 0.25)
    copy, reference, _ = _both(image, disparity, "disparity")
    assert (copy != reference).any()
