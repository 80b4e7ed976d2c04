"""Benchmark: reaching frame N of an ``m2s depth`` video, by seeking to its time against counting from the start.

A cluster unit (or a resumed run) with ``--depth FILE`` starts in the middle of the depth video. Counting frames
from the start decodes every FFV1 frame before it, so over a film cut into many units the depth is decoded
quadratically often; the seek decodes from the key frame before the unit. The video is synthetic (smooth random
16-bit maps, NTSC timestamps), ``--frames`` long at ``--size``; both ways read ``--read`` frames from each start.

Run: ``python benchmarks/bench_depth_seek.py [--frames 3000] [--size 640x360]``.
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from mono2stereo_conv.depth.base import DisparityFrame
from mono2stereo_conv.depth.export import DepthWriter, open_depth_export

TIME_BASE, STEP = Fraction(1, 90000), 3003  # 29.97 fps


def write(path: Path, frames: int, width: int, height: int) -> None:
    rng = np.random.default_rng(0)
    base = cv2.resize(rng.random((height // 16, width // 16)).astype(np.float32), (width, height)) * 40 + 1
    with DepthWriter(path, metric=True, source="bench", time_base=TIME_BASE, rate=Fraction(30000, 1001)) as w:
        for i in range(frames):
            w.write(DisparityFrame(base + np.float32(i % 50) * 0.1, metric=True, focal_px=500.0), i * STEP)


def read(path: Path, start: int, count: int, by_time: bool) -> tuple[float, str]:
    t0 = time.perf_counter()
    frames, method = open_depth_export(path, start, start * STEP * TIME_BASE if by_time else None)
    for frame in itertools.islice(frames, count):
        assert frame.disparity.shape[0] > 0
    frames.close()
    return time.perf_counter() - t0, method


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--size", default="640x360")
    parser.add_argument("--read", type=int, default=10)
    args = parser.parse_args()
    width, height = map(int, args.size.split("x"))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "depth.mkv"
        write(path, args.frames, width, height)
        print(f"{args.frames} frames {width}x{height}, FFV1 16-bit, {path.stat().st_size / 1e6:.0f} MB")
        print(f"{'start frame':>12s} {'seek s':>8s} {'count s':>8s}  ratio")
        for start in (args.frames // 10, args.frames // 2, args.frames - args.read):
            seek, method = read(path, start, args.read, by_time=True)
            count, _ = read(path, start, args.read, by_time=False)
            assert method == "seek"
            print(f"{start:12d} {seek:8.3f} {count:8.3f}  {count / seek:5.1f}x")


if __name__ == "__main__":
    main()
