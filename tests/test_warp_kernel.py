"""The compiled CPU row kernel computes exactly what the torch warp computes."""

import numpy as np
import pytest
import torch

from mono2stereo_conv.synthesis import warp
from mono2stereo_conv.synthesis import warp_kernel

pytestmark = pytest.mark.skipif(not warp_kernel.AVAILABLE, reason="numba not installed")


def _scene(h, w, seed):
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    d = np.tile(np.linspace(-3, 25, w, dtype=np.float32), (h, 1))
    d[h // 4: h // 2, w // 3: w // 2] = 31.3  # a near box: disocclusions
    d += rng.random((h, w), dtype=np.float32) * 0.7  # sub-pixel jitter: joined and unjoined neighbours
    d[:, : w // 8] = rng.random((h, w // 8), dtype=np.float32) * 12  # a noisy band: many depth edges
    return img, d


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("threshold", [0.5, 1.0, 2.5])
@pytest.mark.parametrize("rows", [24, 2 * warp_kernel.PARALLEL_MIN_ROWS + 3])  # one thread; blocks of rows
def test_kernel_equals_torch_core(seed, threshold, rows):
    img, d = _scene(rows, 96, seed)
    ref = warp.warp_core(torch.from_numpy(img)[None], torch.from_numpy(d)[None], threshold)
    got = warp_kernel.warp_rows(img, d, threshold)
    for r, g, name in zip(ref, got, ("warped", "holes", "warped disparity"), strict=True):
        assert np.array_equal(r.numpy()[0], g), name


def test_float_images_and_public_api_agree(monkeypatch):
    img, d = _scene(20, 64, 3)
    fimg = img.astype(np.float32) / 255
    with_kernel = warp.forward_warp(fimg, d, return_depth_order=True)
    monkeypatch.setattr(warp, "USE_CPU_KERNEL", False)
    torch_only = warp.forward_warp(fimg, d, return_depth_order=True)
    for a, b in zip(with_kernel, torch_only, strict=True):
        assert np.array_equal(a, b)
    assert with_kernel[1].any() and not with_kernel[1].all()  # the scene really has holes and content


def test_uint8_output_rounds_like_the_torch_path(monkeypatch):
    img, d = _scene(20, 64, 4)
    with_kernel = warp.forward_warp(img, d, return_depth_order=True)
    monkeypatch.setattr(warp, "USE_CPU_KERNEL", False)
    torch_only = warp.forward_warp(img, d, return_depth_order=True)
    assert with_kernel[0].dtype == np.uint8
    for a, b in zip(with_kernel, torch_only, strict=True):
        assert np.array_equal(a, b)
