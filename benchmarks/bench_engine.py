"""Throughput and memory of the conversion engine. Not a test: prints figures.

1. Throughput: a 1080p clip converted with the ``file`` depth source and the ``fast`` fill to full SBS with
   libx264 ``veryfast``, as a ratio against a bare PyAV decode + encode of the same output size (3840x1080,
   libx264 veryfast), both measured in this run. Target: ratio >= 0.7 (``--inpaint temporal``: the temporal fill,
   target >= 0.6).
2. Memory: peak RSS of a full conversion of a 10 s and a 60 s clip (each in a fresh process); the peak must
   not grow with the length (within 10 %).

    python benchmarks/bench_engine.py [--frames 90] [--mem-size 640x360] [--inpaint fast|temporal]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import av
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from media import depth_ramp, make_depth_video  # noqa: E402


def make_clip(path: Path, n: int, w: int, h: int, fps: int = 30) -> None:
    """A moving, textured, mildly noisy clip (closer to footage than flat colours)."""
    out = av.open(str(path), "w")
    vs = out.add_stream("libx264", rate=fps, options={"preset": "ultrafast", "crf": "18"})
    vs.width, vs.height, vs.pix_fmt = w, h, "yuv420p"
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([(x * 255 // w), (y * 255 // h), ((x // 40 + y // 40) % 2) * 200], -1).astype(np.int16)
    for i in range(n):
        img = np.roll(base, 4 * i, axis=1) + rng.integers(-12, 13, (h, w, 1), dtype=np.int16)
        f = av.VideoFrame.from_ndarray(np.clip(img, 0, 255).astype(np.uint8), format="rgb24")
        f.pts = i
        for p in vs.encode(f):
            out.mux(p)
    for p in vs.encode():
        out.mux(p)
    out.close()


def make_depth(path: Path, n: int, w: int, h: int) -> None:
    maps = depth_ramp(w, h, 1, near_value=0.9)
    # a moving near square, stored once per frame
    frames = []
    for i in range(n):
        m = maps[0].copy()
        m = np.roll(m, 3 * i, axis=1)
        frames.append(m)
    make_depth_video(path, frames)


def bare_decode_encode(src: Path, dst: Path) -> float:
    t0 = time.perf_counter()
    with av.open(str(src)) as inp, av.open(str(dst), "w") as out:
        ivs = inp.streams.video[0]
        ivs.thread_type = "AUTO"
        vs = out.add_stream("libx264", rate=ivs.average_rate, options={"preset": "veryfast", "crf": "18"})
        vs.width, vs.height, vs.pix_fmt = 2 * ivs.codec_context.width, ivs.codec_context.height, "yuv420p"
        n = 0
        for frame in inp.decode(ivs):
            rgb = frame.to_ndarray(format="rgb24")
            sbs = np.concatenate([rgb, rgb], axis=1)
            of = av.VideoFrame.from_ndarray(sbs, format="rgb24")
            of.pts = frame.pts
            for p in vs.encode(of):
                out.mux(p)
            n += 1
        for p in vs.encode():
            out.mux(p)
    return n / (time.perf_counter() - t0)


def ours(src: Path, depth: Path, dst: Path, inpaint: str = "fast") -> float:
    from mono2stereo_conv.config import build_config
    from mono2stereo_conv.engine import convert_file

    cfg = build_config(overrides={"depth": {"source": "file", "path": str(depth)}, "fill": {"method": inpaint},
                                  "output": {"layout": "sbs-full", "codec": "libx264", "preset": "veryfast", "crf": 18},
                                  "device": "cpu"})
    rep = convert_file(src, dst, cfg, progress=False)
    if rep.status != "ok":
        raise SystemExit(rep.summary())
    return rep.frames / rep.seconds


def memory_run(args: argparse.Namespace) -> None:
    """Child process: convert and print the peak RSS."""
    ours(Path(args.src), Path(args.depth), Path(args.dst))
    # VmHWM is this process's own peak; ru_maxrss would also count the parent's peak inherited at fork + exec
    status = Path("/proc/self/status").read_text()
    if "VmHWM:" in status:
        peak_mb = int(status.split("VmHWM:")[1].split()[0]) / 1024
    else:  # not Linux
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"peak_rss_mb": peak_mb}))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--mem-size", default="640x360")
    ap.add_argument("--child", action="store_true")
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--skip-throughput", action="store_true")
    ap.add_argument("--inpaint", default="fast", choices=["fast", "temporal"], help="the fill of the throughput run")
    ap.add_argument("--src"), ap.add_argument("--depth"), ap.add_argument("--dst")
    args = ap.parse_args()
    if args.child:
        memory_run(args)
        return
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if not args.skip_throughput:
            throughput(args, tmp)
        if args.skip_memory:
            return
        memory(args, tmp)


def throughput(args: argparse.Namespace, tmp: Path) -> None:
    src, depth = tmp / "clip1080.mp4", tmp / "depth1080.mkv"
    make_clip(src, args.frames, 1920, 1080)
    make_depth(depth, args.frames, 1920, 1080)
    from mono2stereo_conv.synthesis import forward_warp

    forward_warp(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), np.float32))  # compile the CPU kernel once
    base = bare_decode_encode(src, tmp / "bare.mp4")
    mine = ours(src, depth, tmp / "ours.mp4", args.inpaint)
    base2 = bare_decode_encode(src, tmp / "bare2.mp4")
    base = (base + base2) / 2
    print(f"1080p -> 3840x1080 SBS, libx264 veryfast, {args.frames} frames")
    print(f"  bare PyAV decode+encode : {base:6.2f} fps")
    print(f"  m2s (file depth, {args.inpaint:8s}): {mine:6.2f} fps")
    print(f"  ratio                   : {mine / base:6.3f}  (target >= 0.7)")


def memory(args: argparse.Namespace, tmp: Path) -> None:
    w, h = (int(v) for v in args.mem_size.split("x"))
    peaks = {}
    for seconds in (10, 60):
        n = 30 * seconds
        s, d = tmp / f"m{seconds}.mp4", tmp / f"md{seconds}.mkv"
        make_clip(s, n, w, h)
        make_depth(d, n, w, h)
        out = subprocess.run([sys.executable, __file__, "--child", "--src", str(s), "--depth", str(d),
                              "--dst", str(tmp / f"mo{seconds}.mkv")], capture_output=True, text=True, check=True)
        peaks[seconds] = json.loads(out.stdout.strip().splitlines()[-1])["peak_rss_mb"]
    print(f"peak RSS at {w}x{h}: 10 s clip {peaks[10]:.0f} MB, 60 s clip {peaks[60]:.0f} MB, "
          f"growth {100 * (peaks[60] / peaks[10] - 1):+.1f} % (target within 10 %)")


if __name__ == "__main__":
    main()
