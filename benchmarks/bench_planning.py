"""Benchmark: the cluster's planning pass in one piece against the same pass in time ranges on Ray workers.

The planning pass decodes the whole film once (cut-probe histograms, pts) before any unit can start; split into
``--parts`` time ranges, each decoded from the reader's exact seek by its own worker on a local Ray instance of
``--parts`` CPUs, it should take about 1 / parts of the time when the parts get cores of their own (a cluster's nodes), and give
the same plan. On a machine whose decoder threads already use every core the parts gain nothing: the figure then
shows the overhead (seek margins, transfers).
The clip is ``bench_cluster.py``'s synthetic 1080p footage of several shots. Ray start-up is not counted.

    python benchmarks/bench_planning.py [--frames 240] [--parts 2]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from bench_cluster import make_clip

from mono2stereo_conv.cluster.connect import ClusterSpec, connect
from mono2stereo_conv.cluster.driver import join_plan, plan_file, plan_part, plan_ranges
from mono2stereo_conv.config import build_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--shots", type=int, default=6)
    parser.add_argument("--parts", type=int, default=2)
    parser.add_argument("--unit-frames", type=int, default=48)
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench_planning_"))
    src = folder / "film.mp4"
    make_clip(src, args.frames, args.shots)
    cfg = build_config(overrides={"depth": {"source": "file", "path": str(src)}, "device": "cpu"})
    t = time.perf_counter()
    one = plan_file(str(src), cfg, args.unit_frames)
    one_s = time.perf_counter() - t
    ray = connect(ClusterSpec("local", cpus=args.parts))
    task = ray.remote(num_cpus=1)(plan_part)
    ray.get([task.remote(str(src), cfg, None, 0) for _ in range(args.parts)])  # start the workers (imports)
    t = time.perf_counter()
    ranges = plan_ranges(src, cfg, args.parts, args.parts)
    parts = ray.get([task.remote(str(src), cfg, start, end) for start, end in ranges])
    joined = join_plan(parts, cfg, args.unit_frames)
    parts_s = time.perf_counter() - t
    ray.shutdown()
    print(json.dumps({"frames": args.frames, "size": "1920x1080", "cores": os.cpu_count(), "parts": len(ranges),
                      "one_pass_s": round(one_s, 2), "in_parts_s": round(parts_s, 2),
                      "speedup": round(one_s / parts_s, 2), "same_plan": joined == one,
                      "units": len(one.units)}, indent=1))


if __name__ == "__main__":
    main()
