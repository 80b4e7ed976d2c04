"""Disk cost of stored depth (``m2s depth``): bytes per frame of the 16-bit FFV1 depth video, per hour of film.

Depth content: the Middlebury Motorcycle ground-truth disparity (scikit-image ``stereo_motorcycle``, unknown pixels
filled as for the warp tests), a real scene's depth with sharp object edges and smooth surfaces; each frame a
crop panning 3 px per frame across it (FFV1 is intra-only: a frame's size depends on its content, not on its
neighbours). Written by the production :class:`~mono2stereo_conv.depth.export.DepthWriter` at 1920x1080 (a
``frame``-sized export) and at 644x362 (the network grid StereoVGGT's default 1200-token budget gives a 16:9
frame: 26x46 patches of 14 px, the size ``m2s depth`` stores), then extrapolated to an hour at 24 fps.

    python benchmarks/bench_depth_disk.py [--frames 48]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from fractions import Fraction
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from middlebury import motorcycle_disparity  # noqa: E402

from mono2stereo_conv.depth.base import DisparityFrame  # noqa: E402
from mono2stereo_conv.depth.export import DepthWriter  # noqa: E402


def frames(width: int, height: int, n: int) -> list[np.ndarray]:
    from skimage.data import stereo_motorcycle

    disparity, _ = motorcycle_disparity(stereo_motorcycle()[2])
    disparity = np.nan_to_num(disparity, nan=float(np.nanmin(disparity)), posinf=0.0)
    scale = (width + 3 * n) / disparity.shape[1]  # wide enough for the pan
    big = np.asarray(Image.fromarray(disparity).resize((width + 3 * n, max(height, round(disparity.shape[0] * scale))),
                                                       Image.BILINEAR))
    top = (big.shape[0] - height) // 2
    return [np.ascontiguousarray(big[top:top + height, 3 * i:3 * i + width]) for i in range(n)]


def bytes_per_frame(width: int, height: int, n: int, folder: Path) -> float:
    path = folder / f"depth_{width}x{height}.mkv"
    with DepthWriter(path, metric=True, source="bench", time_base=Fraction(1, 24), rate=Fraction(24)) as writer:
        for i, d in enumerate(frames(width, height, n)):
            writer.write(DisparityFrame(d.astype(np.float32), metric=True, focal_px=1000.0), i)
    return path.stat().st_size / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=48)
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench_depth_disk_"))
    result = {"frames": args.frames, "content": "Middlebury Motorcycle GT disparity, panning 3 px/frame"}
    for w, h in ((1920, 1080), (644, 362)):
        per = bytes_per_frame(w, h, args.frames, folder)
        result[f"{w}x{h}"] = {"bytes_per_frame": round(per), "bits_per_pixel": round(8 * per / (w * h), 2),
                              "GB_per_hour_24fps": round(per * 24 * 3600 / 1e9, 2)}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
