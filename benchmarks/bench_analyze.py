"""`m2s analyze` against `m2s convert` of the same 1080p film with `--depth`: analyze runs depth, shots,
statistics, mapping and the floating window only (no warp, fill or encode). Not a test: prints figures.
Target: analyze at least 3x as fast as the conversion. Both are timed as subprocesses of `m2s`, in this run.

    python benchmarks/bench_analyze.py [--frames 48]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_engine import make_clip  # noqa: E402
from media import depth_ramp, make_depth_video  # noqa: E402


def timed(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mono2stereo_conv.cli", *args], check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=48)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src, depth = tmp / "film.mp4", tmp / "depth.mkv"
        make_clip(src, args.frames, 1920, 1080, fps=24)
        make_depth_video(depth, depth_ramp(960, 540, args.frames))
        common = [str(src), "--depth", str(depth), "--device", "cpu", "--backend", "numpy", "--no-progress"]
        analyze = timed(["analyze", *common, "-o", str(tmp / "script")])
        convert = timed(["convert", *common, "-o", str(tmp / "out.mkv")])
    print(json.dumps({"frames": args.frames, "size": "1920x1080", "analyze_s": round(analyze, 2),
                      "convert_s": round(convert, 2), "ratio": round(convert / analyze, 2)}))


if __name__ == "__main__":
    main()
