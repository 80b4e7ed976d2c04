"""Scale-out on Ray: 1 worker vs 2 workers, and the cost of the planning pass and of the join. Not a test.

A 1080p clip of several shots is converted with the ``file`` depth source and the ``fast`` fill (full SBS,
libx264 veryfast), all in this run on this machine:

1. the single-process conversion (``engine.convert_file``): the reference time T (run first and last; the
   faster of the two, the machine being shared);
2. the same job on a local Ray instance with 1 CPU worker and with 2 (Ray start-up excluded; the driver's
   time from submission to the joined file): the speed-up of 2 workers over 1 (ceiling: the core count);
3. the decode-only planning pass and the final join alone, as fractions of T;
4. per-stage costs of the single process (decode, depth file read, statistics+mapping+synthesis, pack,
   encode; ms per frame), the input of the README's projection.

    python benchmarks/bench_cluster.py [--frames 144] [--shots 6] [--unit-frames 24]

``--loads [--before REV]``: instead, model loads per job, before (the code of git revision REV, default main,
extracted to a temporary folder) and after (this tree), in one run: the tiny StereoVGGT model (tests/tiny_specs.py)
on the ``auto`` device, a local Ray instance declaring 2 GPUs (no hardware: the workers resolve to the CPU), a
job of a film of 8 units and 3 short files; every real ``StereoConverter.load`` in a worker is counted and timed
by a setup hook, independently of the code under test.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import av
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from media import make_depth_video  # noqa: E402


def make_clip(path: Path, n: int, shots: int, w: int = 1920, h: int = 1080, fps: int = 24) -> None:
    """Moving, textured, mildly noisy footage; every shot another colour scheme and direction (hard cuts)."""
    out = av.open(str(path), "w")
    vs = out.add_stream("libx264", rate=fps, options={"preset": "ultrafast", "crf": "18"})
    vs.width, vs.height, vs.pix_fmt = w, h, "yuv420p"
    a = out.add_stream("aac", rate=48000)
    a.layout = "stereo"
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([(x * 255 // w), (y * 255 // h), ((x // 40 + y // 40) % 2) * 200], -1).astype(np.int16)
    for i in range(n):
        shot = i * shots // n
        img = np.roll(base[:, :, np.roll([0, 1, 2], shot)], (4 if shot % 2 else -4) * i, axis=1)
        img = (img if shot % 2 == 0 else 255 - img) + rng.integers(-12, 13, (h, w, 1), dtype=np.int16)
        f = av.VideoFrame.from_ndarray(np.clip(img, 0, 255).astype(np.uint8), format="rgb24")
        f.pts = i
        for p in vs.encode(f):
            out.mux(p)
    for p in vs.encode():
        out.mux(p)
    tone = (0.2 * np.sin(2 * np.pi * 440 * np.arange(48000 * n // fps) / 48000.0)).astype(np.float32)
    for start in range(0, len(tone), 1024):
        af = av.AudioFrame.from_ndarray(np.stack([tone[start:start + 1024]] * 2), format="fltp", layout="stereo")
        af.sample_rate, af.pts = 48000, start
        for p in a.encode(af):
            out.mux(p)
    for p in a.encode():
        out.mux(p)
    out.close()


def depth_maps(n: int, w: int = 480, h: int = 270) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    base = np.tile(np.linspace(0.1, 0.5, w, dtype=np.float32), (h, 1))
    maps = []
    for i in range(n):
        m = base.copy()
        m[h // 4: 3 * h // 4, (i * 3) % (w // 2): (i * 3) % (w // 2) + w // 3] = 0.8
        maps.append(np.rint(m * rng.uniform(0.7, 1.0) * 65535).astype(np.uint16))
    return maps


def stage_costs(src: Path, cfg, frames: int) -> dict[str, float]:
    """ms per frame of each stage of the single process, run one after the other on all frames."""
    from mono2stereo_conv.converter import StereoConverter
    from mono2stereo_conv.io.reader import open_input
    from mono2stereo_conv.io.segments import SegmentEncoder
    from mono2stereo_conv.planner import plan_output

    reader = open_input(src)
    t = time.perf_counter()
    decoded = list(reader.frames())
    costs = {"decode": time.perf_counter() - t}
    conv = StereoConverter(cfg)
    conv.start(reader.info)
    t = time.perf_counter()
    depth = conv.depth_source.predict([f.rgb for f in decoded], [f.index for f in decoded])
    costs["depth (file read)"] = time.perf_counter() - t
    conv.start(reader.info)
    t = time.perf_counter()
    stereo = list(conv.process(decoded))
    costs["depth+shots+statistics+mapping+synthesis"] = time.perf_counter() - t
    plan = plan_output(reader.info, Path(tempfile.mkdtemp()) / "x.mkv", cfg)
    t = time.perf_counter()
    packed = [plan.layout.pack(s.left, s.right)[0] for s in stereo]
    costs["pack"] = time.perf_counter() - t
    enc = SegmentEncoder(Path(tempfile.mkdtemp()) / "seg.mkv", plan.encode)
    t = time.perf_counter()
    for s, img in zip(stereo, packed, strict=True):
        enc.encode([img], s.frame.pts)
    enc.close()
    costs["encode"] = time.perf_counter() - t
    reader.close()
    del depth
    return {k: round(1000 * v / frames, 1) for k, v in costs.items()}


def cluster_run(cfg, src: Path, dst: Path, workers: int, unit_frames: int) -> tuple[float, dict]:
    import ray

    from mono2stereo_conv.cluster import ClusterDriver

    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"OMP_NUM_THREADS": "1", "PYTHONPATH": os.environ.get("PYTHONPATH", "")}})
    try:
        driver = ClusterDriver(ray, cfg, unit_frames=unit_frames, progress=False, keep_work=True)
        t = time.perf_counter()
        report = driver.run([(src, dst)])[0]
        seconds = time.perf_counter() - t
    finally:
        ray.shutdown()
    assert report.status == "ok", report.message
    return seconds, json.loads((dst.parent / f".{dst.name}.m2s-work" / "plan.json").read_text())


def _count_loads() -> None:
    """Ray worker setup hook: append the seconds of every real converter load to ``$M2S_BENCH_LOADS/<pid>``."""
    from mono2stereo_conv.converter import StereoConverter

    real = StereoConverter.load

    def load(self):
        if self._loaded:
            return real(self)
        started = time.perf_counter()
        real(self)
        with open(Path(os.environ["M2S_BENCH_LOADS"]) / str(os.getpid()), "a") as fh:
            fh.write(f"{time.perf_counter() - started}\n")

    StereoConverter.load = load


def loads_child(tree: Path, folder: Path) -> dict:
    """One job on a fresh local Ray instance with ``tree``'s code; its converter loads."""
    import ray

    from mono2stereo_conv.cluster import ClusterDriver
    from mono2stereo_conv.config import build_config

    spec = json.loads((folder / "job.json").read_text())
    loads = Path(tempfile.mkdtemp(prefix="loads_", dir=folder))
    env = {"PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "M2S_BENCH_LOADS": str(loads), "M2S_SKIP_VERIFY": "1",
           "M2S_CACHE_DIR": str(folder / "cache"), "HF_HUB_OFFLINE": "1"}
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    ray.init(num_cpus=2, num_gpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": env, "worker_process_setup_hook": _count_loads})
    try:
        cfg = build_config(overrides=spec["config"])
        out = Path(tempfile.mkdtemp(prefix="out_", dir=folder))
        started = time.perf_counter()
        reports = ClusterDriver(ray, cfg, unit_frames=spec["unit_frames"], progress=False).run(
            [(src, out / f"{Path(src).stem}.mkv") for src in spec["inputs"]])
        seconds = time.perf_counter() - started
    finally:
        ray.shutdown()
    assert all(r.status == "ok" for r in reports), [r.message for r in reports]
    times = [float(t) for f in loads.iterdir() for t in f.read_text().split()]
    return {"job_s": round(seconds, 2), "worker_processes_that_loaded": len(list(loads.iterdir())),
            "model_loads": len(times), "load_s_total": round(sum(times), 2),
            "load_s_each": round(sum(times) / max(1, len(times)), 3)}


def bench_loads(before: str) -> None:
    import subprocess

    from shot_media import shots_clip
    from tiny_specs import tiny_spec, write_tiny_weights

    root = Path(__file__).resolve().parents[1]
    folder = Path(tempfile.mkdtemp(prefix="bench_loads_"))
    old = folder / "before"
    old.mkdir()
    archive = subprocess.run(["git", "-C", str(root), "archive", before], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
    weights, spec = write_tiny_weights(folder / "weights"), tiny_spec(folder / "specs", "stereovggt")
    inputs = [shots_clip(folder / "film", 96, range(12, 96, 12))[0]]  # 8 shots of 12 frames: 8 units
    inputs += [shots_clip(folder / f"clip{i}", 24, (12,))[0] for i in range(3)]
    config = {"depth": {"source": "stereovggt", "pipeline": str(spec), "weights_dir": str(weights),
                        "num_tokens": 64, "batch_size": 4}, "temporal": {"window": 3}, "device": "auto",
              "output": {"codec": "libx264", "preset": "ultrafast", "crf": 18}}
    (folder / "job.json").write_text(json.dumps({"inputs": [str(p) for p in inputs], "config": config,
                                                 "unit_frames": 12}))
    result = {"job": "film of 96 frames (8 units of 12) + 3 files of 24 frames (2 units each), 64x48, tiny "
                     "StereoVGGT, local Ray: 2 CPUs, 2 declared GPUs", "before_revision": before}
    env = {**os.environ, "M2S_SKIP_VERIFY": "1", "M2S_CACHE_DIR": str(folder / "cache")}
    for name, tree in (("before", old), ("after", root)):
        run = subprocess.run([sys.executable, __file__, "--loads-child", str(tree), str(folder)], check=True,
                             capture_output=True, text=True, env={**env, "PYTHONPATH": str(tree)})
        result[name] = json.loads(run.stdout.strip().splitlines()[-1])
    print(json.dumps(result, indent=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=144)
    ap.add_argument("--shots", type=int, default=6)
    ap.add_argument("--unit-frames", type=int, default=24)
    ap.add_argument("--loads", action="store_true", help="model loads per job, before and after (see above)")
    ap.add_argument("--before", default="main", help="with --loads: the git revision of 'before'")
    ap.add_argument("--loads-child", nargs=2, metavar=("TREE", "FOLDER"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.loads_child:
        print(json.dumps(loads_child(Path(args.loads_child[0]), Path(args.loads_child[1]))))
        return
    if args.loads:
        bench_loads(args.before)
        return
    from mono2stereo_conv.cluster.driver import plan_file
    from mono2stereo_conv.cluster.worker import segment_paths, UnitResult
    from mono2stereo_conv.config import build_config
    from mono2stereo_conv.engine import convert_file
    from mono2stereo_conv.io.join import join_segments

    tmp = Path(tempfile.mkdtemp(prefix="bench_cluster_"))
    src, depth = tmp / "film.mp4", tmp / "film_depth.mkv"
    make_clip(src, args.frames, args.shots)
    make_depth_video(depth, depth_maps(args.frames))
    cfg = build_config(overrides={"depth": {"source": "file", "path": str(depth)}, "device": "cpu",
                                  "output": {"codec": "libx264", "preset": "veryfast", "crf": 20}})
    def single_run() -> float:
        t = time.perf_counter()
        assert convert_file(src, tmp / "single.mkv", cfg, progress=False).status == "ok"
        return time.perf_counter() - t

    singles = [single_run()]  # measured before and after the cluster runs (the machine is shared: the min)
    t = time.perf_counter()
    plan = plan_file(str(src), cfg, args.unit_frames)
    planning = time.perf_counter() - t
    one, _ = cluster_run(cfg, src, tmp / "one" / "film.mkv", 1, args.unit_frames)
    two, _ = cluster_run(cfg, src, tmp / "two" / "film.mkv", 2, args.unit_frames)
    work = tmp / "two" / ".film.mkv.m2s-work"
    entries = [UnitResult(**json.loads(p.read_text())) for p in sorted((work / "units").glob("unit_*.json"))]
    t = time.perf_counter()
    join_segments([p for e in entries for p in segment_paths(work, e)], str(src), [tmp / "joined.mkv"])
    join = time.perf_counter() - t
    singles.append(single_run())
    single = min(singles)
    print(json.dumps({
        "frames": args.frames, "size": "1920x1080 -> 3840x1080 sbs-full", "cores": os.cpu_count(),
        "units": len(plan.units), "shot_starts": sorted({u.shot_start for u in plan.units}),
        "single_process_s": round(single, 2), "single_runs_s": [round(x, 2) for x in singles], "single_fps": round(args.frames / single, 2),
        "cluster_1_worker_s": round(one, 2), "cluster_2_workers_s": round(two, 2),
        "speedup_2_over_1": round(one / two, 2), "speedup_2_over_single": round(single / two, 2),
        "planning_pass_s": round(planning, 2), "planning_fraction_of_single": round(planning / single, 3),
        "join_s": round(join, 2), "join_fraction_of_single": round(join / single, 3),
        "stage_ms_per_frame": stage_costs(src, cfg, args.frames),
    }, indent=1))


if __name__ == "__main__":
    main()
