"""Benchmark: steadiness and quality of the hole fill on real stereo pairs with ground-truth disparity.

The measure (``shared/docs/steadiness.md``): synthesise the right view twice, with the disparity d and with
1.02·d, shift the second back by 0.02·c (c: the warped disparity, at holes the far side's), and take the mean
absolute change over RGB inside the holes (grey levels 0-255). A fill whose choices flip with small depth changes
shimmers from frame to frame; the figure says how much. The hole mask is the union of our holes and iw3's holes
for the same input, so that every method is scored on the same pixels; outside the holes the same figure measures
the warp itself. Hole PSNR is against the real right view on that union; full PSNR on the whole frame.

Printed, in one run, per pair: ``fast`` (:func:`fast_fill`), ``row-copy`` (the straightforward reference: every
hole pixel copies the nearest valid pixel of the row on its far side, no blending, no smoothing), iw3's
``forward_fill`` (nunif d23721f) as published constants (this script cannot import nunif: the figures were
measured side by side with the same warp input and mask, see ``IW3_FIGURES``), and the ``mono2stereo`` diffusion
fill with tiny random components (its temporal reuse on: the 1.02 frame follows the d frame in the same shot).

Pairs: Middlebury motorcycle (``skimage.data.stereo_motorcycle()``) and Middlebury 2006 Aloe from ``--aloe DIR``
(default ``tests/data/aloe``: OpenCV's ``samples/data`` copies ``aloeL.jpg``, ``aloeR.jpg``, ``aloeGT.png``, full
size 1282x1110, disparity in pixels, 0 = unknown); with ``--aloe-iw3-holes PNG`` its iw3 hole mask is added to the
union (default: ``tests/data/steadiness/aloe_iw3_holes.png``).

``fast`` is called with the left view and its disparity (``fast_fill(..., left=left, disparity=d)``, as
``synthesize_view`` does). Figures on this machine (numpy, one frame pair): motorcycle steadiness 1.95 in the union
(iw3 3.13), hole PSNR 17.00, full PSNR 23.84 dB; Aloe 0.30 (iw3 0.34), 18.59, 24.80 dB. What is left on Aloe is
mostly the warp's own change on the pixels that only iw3 leaves empty (about half of the 0.30).

Run: ``python benchmarks/bench_steadiness.py [--aloe DIR] [--no-diffusion]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from skimage import data
from skimage.metrics import peak_signal_noise_ratio

from mono2stereo_conv.synthesis import fast_fill, forward_warp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from middlebury import motorcycle_disparity  # noqa: E402

SCALE = 1.02  # the second frame's disparity gain
REPO = Path(__file__).resolve().parents[1]
MOTORCYCLE_IW3_HOLES = REPO / "tests" / "data" / "steadiness" / "motorcycle_iw3_holes.png"

ALOE_IW3_HOLES = REPO / "tests" / "data" / "steadiness" / "aloe_iw3_holes.png"

# Measured, not computed here: iw3 (nunif d23721f) ``apply_divergence_forward_warp(method="forward_fill",
# synthetic_view="right", return_mask=True)`` on the same left view and densified GT disparity (depth = d / max d,
# divergence = 100 max d / W so that the shift is exactly d, convergence 0), scored by this script's ``measure`` with
# iw3's own outputs for o1 / o2 and our compensation field: steadiness in / outside the union holes, steadiness
# in our holes, hole PSNR, full PSNR (dB). Its mask (> 0) is the committed iw3 hole mask.
IW3_FIGURES = {
    "motorcycle": (3.13, 1.11, 1.83, 14.63, 22.19),
    "aloe": (0.34, 0.74, 0.14, 16.35, 23.10),
}

# (left, disparity, warped, holes, order) -> filled
Fill = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Pair:
    name: str
    left: np.ndarray  # (H, W, 3) uint8
    right: np.ndarray  # (H, W, 3) uint8, the real right view
    disparity: np.ndarray  # (H, W) float32, densified (finite everywhere)
    iw3_holes: np.ndarray | None  # (H, W) bool or None


def densify(ground_truth: np.ndarray) -> np.ndarray:
    """GT disparity with non-finite = unknown -> finite (see ``tests/middlebury.py``; a row with none known is 0)."""
    dense, _ = motorcycle_disparity(ground_truth)
    return np.where(np.isfinite(dense), dense, 0.0).astype(np.float32)


def read_mask(path: Path) -> np.ndarray:
    mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise FileNotFoundError(f"cannot read the hole mask {path}")
    return mask > 0


def motorcycle() -> Pair:
    left, right, ground_truth = data.stereo_motorcycle()
    holes = read_mask(MOTORCYCLE_IW3_HOLES) if MOTORCYCLE_IW3_HOLES.exists() else None
    return Pair("motorcycle", left, right, densify(ground_truth), holes)


def aloe(folder: Path, iw3_holes: Path | None = ALOE_IW3_HOLES) -> Pair:
    images = [cv2.imread(str(folder / name), cv2.IMREAD_UNCHANGED) for name in ("aloeL.jpg", "aloeR.jpg", "aloeGT.png")]
    if any(image is None for image in images):
        raise FileNotFoundError(f"{folder} must hold aloeL.jpg, aloeR.jpg and aloeGT.png (OpenCV samples/data)")
    left, right, gt = images
    ground_truth = np.where(gt > 0, gt.astype(np.float32), np.inf)
    return Pair("aloe", np.ascontiguousarray(left[..., ::-1]), np.ascontiguousarray(right[..., ::-1]),
                densify(ground_truth), read_mask(iw3_holes) if iw3_holes else None)


def compensation(order: np.ndarray, holes: np.ndarray) -> np.ndarray:
    """The warped disparity; at holes the nearest valid value to the right in the row (the far side of a
    disocclusion), else to the left (0 in a row with no valid pixel)."""
    height, width = holes.shape
    cols = np.arange(width)[None, :]
    rows = np.arange(height)[:, None]
    right_col = np.minimum.accumulate(np.where(holes, width, cols)[:, ::-1], axis=1)[:, ::-1]
    left_col = np.maximum.accumulate(np.where(holes, -1, cols), axis=1)
    from_right = order[rows, np.clip(right_col, 0, width - 1)]
    from_left = order[rows, np.clip(left_col, 0, width - 1)]
    at_holes = np.where(right_col < width, from_right, np.where(left_col >= 0, from_left, 0.0))
    return np.where(holes, at_holes, order).astype(np.float32)


def row_copy_fill(left: np.ndarray, disparity: np.ndarray, warped: np.ndarray, holes: np.ndarray,
                  order: np.ndarray) -> np.ndarray:
    """The straightforward reference: each hole pixel copies the nearest valid pixel of its row on the side whose
    warped disparity is smaller (farther); one side only at the border; rows with none stay 0."""
    height, width = holes.shape
    cols = np.arange(width)[None, :]
    rows = np.arange(height)[:, None]
    left_col = np.maximum.accumulate(np.where(holes, -1, cols), axis=1)
    right_col = np.minimum.accumulate(np.where(holes, width, cols)[:, ::-1], axis=1)[:, ::-1]
    have_left, have_right = left_col >= 0, right_col < width
    left_safe, right_safe = np.clip(left_col, 0, width - 1), np.clip(right_col, 0, width - 1)
    take_right = have_right & (~have_left | (order[rows, right_safe] <= order[rows, left_safe]))
    source = np.where(take_right, right_safe, left_safe)
    filled = np.where((holes & (have_left | have_right))[..., None], warped[rows, source], warped)
    return filled.astype(np.uint8)


def fast(left: np.ndarray, disparity: np.ndarray, warped: np.ndarray, holes: np.ndarray,
         order: np.ndarray) -> np.ndarray:
    return fast_fill(warped, holes, order, left=left, disparity=disparity)  # as synthesize_view calls it


def measure(pair: Pair, fill: Fill) -> dict[str, float]:
    """Steadiness inside / outside the union hole mask and inside our own holes (what the fill alone decides: the
    union also holds pixels where only iw3 has holes and our warp's output is scored), hole PSNR, full PSNR, and
    the fill's seconds for one frame."""
    disparity2 = pair.disparity * np.float32(SCALE)
    warped1, holes1, order1 = forward_warp(pair.left, pair.disparity, return_depth_order=True)
    warped2, holes2, order2 = forward_warp(pair.left, disparity2, return_depth_order=True)
    start = time.perf_counter()
    out1 = fill(pair.left, pair.disparity, warped1, holes1, order1)
    seconds = time.perf_counter() - start
    out2 = fill(pair.left, disparity2, warped2, holes2, order2)
    height, width = holes1.shape
    c = compensation(order1, holes1)
    map_x = np.arange(width, dtype=np.float32)[None, :] - np.float32(SCALE - 1.0) * c
    map_y = np.repeat(np.arange(height, dtype=np.float32)[:, None], width, axis=1)
    out2c = cv2.remap(out2, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    union = holes1 if pair.iw3_holes is None else holes1 | pair.iw3_holes
    change = np.abs(out1.astype(np.float64) - out2c.astype(np.float64))
    return {"steady_in": float(change[union].mean()), "steady_out": float(change[~union].mean()),
            "steady_ours": float(change[holes1].mean()),
            "hole_psnr": float(peak_signal_noise_ratio(pair.right[union], out1[union], data_range=255)),
            "full_psnr": float(peak_signal_noise_ratio(pair.right, out1, data_range=255)),
            "seconds": seconds, "holes": float(union.mean())}


def tiny_diffusion_fill() -> Fill:
    """The Mono2Stereo filler with tiny random components (seeded), 2 DDIM steps, default reuse settings."""
    import torch
    from diffusers import AutoencoderKL, DDIMScheduler, UNet2DConditionModel

    from mono2stereo_conv.inpaint import FillConfig, Mono2StereoInpainter
    from mono2stereo_conv.inpaint.components import Mono2StereoComponents

    torch.manual_seed(0)
    unet = UNet2DConditionModel(sample_size=8, in_channels=12, out_channels=4, layers_per_block=1,
                                block_out_channels=[8, 16], down_block_types=["CrossAttnDownBlock2D", "DownBlock2D"],
                                up_block_types=["UpBlock2D", "CrossAttnUpBlock2D"], cross_attention_dim=16,
                                attention_head_dim=2, norm_num_groups=4, use_linear_projection=True)
    vae = AutoencoderKL(in_channels=3, out_channels=3, latent_channels=4, block_out_channels=[4, 8, 8, 8],
                        down_block_types=["DownEncoderBlock2D"] * 4, up_block_types=["UpDecoderBlock2D"] * 4,
                        layers_per_block=1, norm_num_groups=2)
    scheduler = DDIMScheduler(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", clip_sample=False,
                              prediction_type="v_prediction", set_alpha_to_one=False, steps_offset=1)
    components = Mono2StereoComponents(unet, vae, scheduler, torch.randn(1, 2, 16))
    inpainter = Mono2StereoInpainter(components, FillConfig(method="mono2stereo", steps=2), device="cpu")
    calls = {"n": 0}

    def fill(left, disparity, warped, holes, order):
        calls["n"] += 1
        return inpainter(left, warped, holes, new_shot=calls["n"] % 2 == 1)  # each measured pair is one shot

    return fill


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--aloe", type=Path, default=REPO / "tests" / "data" / "aloe",
                        help="folder with aloeL.jpg, aloeR.jpg, aloeGT.png [default: tests/data/aloe]")
    parser.add_argument("--aloe-iw3-holes", type=Path, default=ALOE_IW3_HOLES,
                        help="iw3's hole mask PNG for Aloe (mask > 0; default: the committed one)")
    parser.add_argument("--no-diffusion", action="store_true", help="skip the tiny diffusion fill")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    pairs = [motorcycle()] + ([aloe(args.aloe, args.aloe_iw3_holes)] if args.aloe else [])
    fills: dict[str, Fill] = {"fast": fast, "row-copy": row_copy_fill}
    if not args.no_diffusion:
        fills["mono2stereo (tiny random)"] = tiny_diffusion_fill()
    print(f"load average {os.getloadavg()[0]:.1f}; steadiness = mean |o1 - o2c| (0-255) under d -> {SCALE} d")
    for pair in pairs:
        mask_note = "union with iw3's" if pair.iw3_holes is not None else "ours only (no iw3 mask given)"
        print(f"\n{pair.name} {pair.left.shape[1]}x{pair.left.shape[0]}, hole mask: {mask_note}")
        print(f"{'fill':30s} {'steady in':>10s} {'steady out':>11s} {'in ours':>8s} {'hole PSNR':>10s} "
              f"{'full PSNR':>10s} {'fill ms':>8s}")
        for name, fill in fills.items():
            m = measure(pair, fill)
            print(f"{name:30s} {m['steady_in']:10.2f} {m['steady_out']:11.2f} {m['steady_ours']:8.2f} "
                  f"{m['hole_psnr']:10.2f} {m['full_psnr']:10.2f} {m['seconds'] * 1000:8.1f}")
        iw3 = IW3_FIGURES.get(pair.name)
        if iw3:
            print(f"{'iw3 forward_fill (constants)':30s} {iw3[0]:10.2f} {iw3[1]:11.2f} {iw3[2]:8.2f} {iw3[3]:10.2f} "
                  f"{iw3[4]:10.2f}")


if __name__ == "__main__":
    main()
