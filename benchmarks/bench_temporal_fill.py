"""Benchmark: the temporal hole fill against the fast fill (and iw3's forward_fill) on rendered stereo video.

The sequences (``tests/synthetic_scenes.py``): layered planes textured with scikit-image photographs; ``lateral``
(the camera moves right past a near disc and a mid rectangle), ``crossing`` (a near object crosses a still
background), ``static`` (nothing moves), ``cut`` (a lateral move and pan, then a cut to another, green-tinted
shot). Every frame's right view is RENDERED from the scene (no holes), so every disocclusion has a ground truth.

Per sequence and method, over all frames: hole PSNR (the pixels our warp leaves empty) and full PSNR against the
rendered right view (dB); steadiness = mean over the hole pixels of frame t (first frames of shots skipped) of the
fill's change from t-1, |out_t - out_t-1|, minus the ground truth's own change |gt_t - gt_t-1| on the same pixels
(grey levels; lower is steadier; a fill that invents a flat colour can go below 0), and ``tdiff``, the mean of
| (out_t - out_t-1) - (gt_t - gt_t-1) | (how far the fill's change is from the true one; 0 is perfect).

Speed: milliseconds per 1080p frame of the ``lateral`` scene, view synthesis only (warp + fill; the temporal fill's
flows included), both in one run, and the fast fill alone; the ratio the issue targets is
(temporal synthesis - warp) / fast fill.

iw3 (nunif d23721f ``apply_divergence_forward_warp(method="forward_fill", synthetic_view="right")``, its own warp
and fill, depth = d / max d, divergence = 100 max d / W so that the shift is d) runs with ``--nunif DIR``: a folder
outside this repository holding ``iw3/forward_warp.py`` and ``nunif/modules/replication_pad2d.py`` from
github.com/nagadomi/nunif (nothing of iw3 is in this repository).

Run: ``python benchmarks/bench_temporal_fill.py [--size 270x480] [--frames 24] [--nunif DIR] [--no-timing]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from mono2stereo_conv.config import FillConfig, StereoConfig
from mono2stereo_conv.io.reader import Frame
from mono2stereo_conv.stages.records import DisparityRecord
from mono2stereo_conv.stages.temporal import TemporalViewSynthesis
from mono2stereo_conv.synthesis import fast_fill, forward_warp, synthesize_view

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from synthetic_scenes import Sequence, scenes  # noqa: E402


def records(seq: Sequence) -> list[DisparityRecord]:
    return [DisparityRecord(Frame(rgb=seq.left[i], index=i), seq.disparity[i], i == 0 or i in seq.cuts, {})
            for i in range(len(seq.left))]


def run_fast(seq: Sequence) -> list[np.ndarray]:
    return [synthesize_view(seq.left[i], seq.disparity[i])[0] for i in range(len(seq.left))]


def run_temporal(seq: Sequence, fill: FillConfig) -> list[np.ndarray]:
    return [out.right for out in TemporalViewSynthesis(StereoConfig(), fill)(records(seq))]


def iw3_runner(folder: Path):
    sys.path.insert(0, str(folder))
    import torch
    from iw3.forward_warp import apply_divergence_forward_warp

    def run(seq: Sequence) -> list[np.ndarray]:
        outs = []
        for left, d in zip(seq.left, seq.disparity, strict=True):
            top = float(d.max())
            c = torch.from_numpy(left).permute(2, 0, 1)[None].float() / 255
            depth = torch.from_numpy(d / top)[None, None].float()
            _, right = apply_divergence_forward_warp(c, depth, 100 * top / d.shape[1], 0.0, method="forward_fill",
                                                     synthetic_view="right")
            outs.append(np.clip(np.rint(right[0].permute(1, 2, 0).numpy() * 255), 0, 255).astype(np.uint8))
        return outs

    return run


def psnr(errors: list[np.ndarray]) -> float:
    mse = float(np.concatenate(errors).mean()) if errors else 0.0
    return 10 * np.log10(255.0**2 / max(mse, 1e-12))


def measure(seq: Sequence, outs: list[np.ndarray]) -> dict[str, float]:
    hole_err, full_err, change, truth, tdiff = [], [], [], [], []
    starts = {0, *seq.cuts}
    for i, out in enumerate(outs):
        _, holes = synthesize_view(seq.left[i], seq.disparity[i], "none")
        err = (out.astype(np.float64) - seq.right[i]) ** 2
        hole_err.append(err[holes].ravel())
        full_err.append(err.ravel())
        if i not in starts and holes.any():
            d_out = out.astype(np.float64) - outs[i - 1]
            d_gt = seq.right[i].astype(np.float64) - seq.right[i - 1]
            change.append(np.abs(d_out)[holes].ravel())
            truth.append(np.abs(d_gt)[holes].ravel())
            tdiff.append(np.abs(d_out - d_gt)[holes].ravel())
    steady = float(np.concatenate(change).mean() - np.concatenate(truth).mean()) if change else float("nan")
    return {"hole": psnr(hole_err), "full": psnr(full_err), "steady": steady,
            "tdiff": float(np.concatenate(tdiff).mean()) if tdiff else float("nan")}


def timing(fill: FillConfig, repeats: int = 2) -> dict[str, float]:
    seq = scenes((1080, 1920), 2 * fill.temporal_frames + 3)["lateral"]
    n = len(seq.left)
    t0 = time.perf_counter()
    for _ in range(repeats):
        run_fast(seq)
    fast_ms = (time.perf_counter() - t0) / (repeats * n) * 1e3
    t0 = time.perf_counter()
    for _ in range(repeats):
        run_temporal(seq, fill)
    temporal_ms = (time.perf_counter() - t0) / (repeats * n) * 1e3
    warp_ms = fill_ms = 0.0
    for i in range(n):
        t0 = time.perf_counter()
        warped, holes, order = forward_warp(seq.left[i], seq.disparity[i], return_depth_order=True)
        t1 = time.perf_counter()
        fast_fill(warped, holes, order, left=seq.left[i], disparity=seq.disparity[i])
        warp_ms += (t1 - t0) * 1e3 / n
        fill_ms += (time.perf_counter() - t1) * 1e3 / n
    return {"fast": fast_ms, "temporal": temporal_ms, "warp": warp_ms, "fill": fill_ms}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="270x480", help="HxW of the quality sequences")
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--temporal-frames", type=int, default=FillConfig().temporal_frames)
    parser.add_argument("--nunif", type=Path, help="folder with iw3/forward_warp.py (see the module docstring)")
    parser.add_argument("--no-timing", action="store_true")
    args = parser.parse_args()
    height, width = (int(v) for v in args.size.split("x"))
    fill = FillConfig(method="temporal", temporal_frames=args.temporal_frames)
    methods = {"fast": run_fast, "temporal": lambda s: run_temporal(s, fill)}
    if args.nunif:
        methods["iw3 forward_fill"] = iw3_runner(args.nunif)
    print(f"{height}x{width}, {args.frames} frames, temporal_frames {fill.temporal_frames}, "
          f"flow width {fill.temporal_flow_width}")
    print(f"{'sequence':10s} {'method':18s} {'hole PSNR':>9s} {'full PSNR':>9s} {'steadiness':>10s} {'tdiff':>7s}")
    for name, seq in scenes((height, width), args.frames).items():
        for label, run in methods.items():
            m = measure(seq, run(seq))
            print(f"{name:10s} {label:18s} {m['hole']:9.2f} {m['full']:9.2f} {m['steady']:10.2f} {m['tdiff']:7.2f}")
    if not args.no_timing:
        t = timing(fill)
        print(f"1080p ms/frame: fast synthesis {t['fast']:.1f}, temporal synthesis {t['temporal']:.1f} "
              f"(warp {t['warp']:.1f}, fast fill alone {t['fill']:.1f}); (temporal - warp) / fast fill = "
              f"{(t['temporal'] - t['warp']) / t['fill']:.2f}, temporal / fast synthesis = "
              f"{t['temporal'] / t['fast']:.2f}")


if __name__ == "__main__":
    main()
