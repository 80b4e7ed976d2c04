"""Benchmark: forward warp + fast fill on a 1920×1080 frame, against a per-pixel Python reference, same run.

What is measured:
* ``forward_warp`` (torch, CPU) and ``fast_fill`` (numpy + OpenCV) on a synthetic 1080p frame: a natural image
  (skimage's astronaut, resized) with a layered disparity (a slanted floor ramp plus near boxes, 2-40 px), so that
  about 4 % of the right view are disocclusions and border. Median of ``--repeats`` runs after one warm-up.
* The same on a real picture: Middlebury motorcycle (``skimage.data.stereo_motorcycle()``, its ground truth
  densified as in the tests, ``tests/middlebury.py``) resized to 1920x1080, its disparity spread linearly over the
  default 3 % depth budget (2 % of the width behind the screen to 1 % in front: -38.4 .. +19.2 px), about 5 %
  holes along real, ragged depth edges.
* The reference: a straightforward per-pixel implementation in plain Python (one loop iteration per left pixel:
  round x - d, z-test, write; then per hole pixel: walk to the nearest valid pixel on each side and copy the
  farther one). It runs on ``--reference-rows`` rows of the same frame and is scaled to 1080 rows (the work is
  per row, so the scaling is linear).

Run: ``python benchmarks/bench_warp.py [--threads 1] [--repeats 5]``. Torch intra-op threads are set with
``--threads`` (on a shared, loaded CPU one thread is fastest; the result is identical for any count). Both the
wall-clock time and the process CPU time are printed: on a machine shared with other jobs the wall clock
includes waiting for a core, the CPU time is what the work costs (with one thread it is the unloaded wall time).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from skimage import data

from mono2stereo_conv.synthesis import fast_fill, forward_warp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from middlebury import motorcycle_disparity  # noqa: E402

HEIGHT, WIDTH = 1080, 1920
BUDGET_BEHIND, BUDGET_FRONT = 0.02, 0.01  # the default parallax_behind_pct / parallax_front_pct, as fractions


def make_frame() -> tuple[np.ndarray, np.ndarray]:
    image = cv2.resize(data.astronaut(), (WIDTH, HEIGHT), interpolation=cv2.INTER_CUBIC)
    ys = np.mgrid[0:HEIGHT, 0:WIDTH][0].astype(np.float32)
    disparity = 2.0 + 14.0 * ys / HEIGHT  # floor ramp, nearer at the bottom
    rng = np.random.default_rng(0)
    for _ in range(12):
        x0, y0 = rng.integers(0, WIDTH - 300), rng.integers(0, HEIGHT - 300)
        w, h = rng.integers(60, 300), rng.integers(60, 300)
        depth = rng.uniform(18.0, 40.0)
        box = disparity[y0:y0 + h, x0:x0 + w]
        np.maximum(box, depth, out=box)
    return image, disparity.astype(np.float32)


def make_motorcycle() -> tuple[np.ndarray, np.ndarray]:
    """Middlebury motorcycle at 1080p, its disparity spread over the default depth budget (-2 % .. +1 % of W)."""
    left, _, ground_truth = data.stereo_motorcycle()
    disparity, _ = motorcycle_disparity(ground_truth)
    image = cv2.resize(left, (WIDTH, HEIGHT), interpolation=cv2.INTER_CUBIC)
    disparity = cv2.resize(disparity, (WIDTH, HEIGHT), interpolation=cv2.INTER_LINEAR)
    unit = (disparity - disparity.min()) / (disparity.max() - disparity.min())
    return image, (WIDTH * (-BUDGET_BEHIND + (BUDGET_FRONT + BUDGET_BEHIND) * unit)).astype(np.float32)


def time_warp_fill(image: np.ndarray, disparity: np.ndarray, repeats: int) -> tuple[tuple, tuple, float]:
    """(warp wall, CPU), (fill wall, CPU), hole fraction of the frame."""
    state = {}

    def warp() -> None:
        state["warp"] = forward_warp(image, disparity, return_depth_order=True)

    def fill() -> None:
        warped, holes, order = state["warp"]
        state["filled"] = fast_fill(warped, holes, order, left=image, disparity=disparity)  # as synthesize_view does

    warp_times = time_it(warp, repeats)
    return warp_times, time_it(fill, repeats), float(state["warp"][1].mean())


def reference_warp_fill(image: np.ndarray, disparity: np.ndarray) -> np.ndarray:
    """Per-pixel Python loops: nearest-integer z-buffer splat, then far-side copy of the nearest valid pixel."""
    height, width = disparity.shape
    out = np.zeros_like(image)
    zbuf = [[-1e9] * width for _ in range(height)]
    for y in range(height):
        row_z, row_d = zbuf[y], disparity[y].tolist()
        for x in range(width):
            t = round(x - row_d[x])
            if 0 <= t < width and row_d[x] > row_z[t]:
                row_z[t] = row_d[x]
                out[y, t] = image[y, x]
    for y in range(height):
        row_z = zbuf[y]
        for x in range(width):
            if row_z[x] > -1e9:
                continue
            left, right = x - 1, x + 1
            while left >= 0 and row_z[left] == -1e9:
                left -= 1
            while right < width and row_z[right] == -1e9:
                right += 1
            candidates = [c for c in (left, right) if 0 <= c < width]
            if candidates:
                source = min(candidates, key=lambda c: row_z[c])
                out[y, x] = out[y, source]
    return out


def time_it(function, repeats: int) -> tuple[float, float]:
    """Median wall-clock and median CPU (process) seconds per call, after one warm-up call."""
    function()  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        start_wall, start_cpu = time.perf_counter(), time.process_time()
        function()
        wall.append(time.perf_counter() - start_wall)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--reference-rows", type=int, default=24)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    image, disparity = make_frame()
    (warp_wall, warp_cpu), (fill_wall, fill_cpu), holes = time_warp_fill(image, disparity, args.repeats)
    (m_warp_wall, m_warp_cpu), (m_fill_wall, m_fill_cpu), m_holes = time_warp_fill(*make_motorcycle(), args.repeats)
    rows = args.reference_rows
    start_wall, start_cpu = time.perf_counter(), time.process_time()
    reference_warp_fill(image[:rows], disparity[:rows])
    reference_wall = (time.perf_counter() - start_wall) * HEIGHT / rows
    reference_cpu = (time.process_time() - start_cpu) * HEIGHT / rows
    total_wall, total_cpu = warp_wall + fill_wall, warp_cpu + fill_cpu
    print(f"frame {WIDTH}x{HEIGHT}, holes {holes * 100:.1f} % (synthetic), {m_holes * 100:.1f} % (motorcycle), "
          f"torch threads {torch.get_num_threads()}, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print("                     wall ms/frame   CPU ms/frame")
    print(f"forward_warp         {warp_wall * 1000:10.1f}   {warp_cpu * 1000:10.1f}")
    print(f"fast_fill            {fill_wall * 1000:10.1f}   {fill_cpu * 1000:10.1f}")
    print(f"warp + fast fill     {total_wall * 1000:10.1f}   {total_cpu * 1000:10.1f}   (target <= 200 ms)")
    print(f"motorcycle warp      {m_warp_wall * 1000:10.1f}   {m_warp_cpu * 1000:10.1f}")
    print(f"motorcycle fill      {m_fill_wall * 1000:10.1f}   {m_fill_cpu * 1000:10.1f}")
    print(f"motorcycle total     {(m_warp_wall + m_fill_wall) * 1000:10.1f}   {(m_warp_cpu + m_fill_cpu) * 1000:10.1f}")
    print(f"per-pixel reference  {reference_wall * 1000:10.1f}   {reference_cpu * 1000:10.1f}   "
          f"(plain Python, {rows} rows scaled to {HEIGHT})")
    print(f"speed-up vs reference: {reference_wall / total_wall:.1f}x wall, {reference_cpu / total_cpu:.1f}x CPU")


if __name__ == "__main__":
    main()
