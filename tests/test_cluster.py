"""Conversion on a local Ray cluster equals the single-process conversion, also after killed workers and drivers.

One loopback-only Ray instance (2 CPUs) serves the whole module. Its workers are instrumented by
tests/cluster_hooks.py: the pictures handed to the encoder are hashed (what the two runs encode is compared
picture for picture), and depth can be slowed down so that a process can be killed mid-unit.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

import cluster_hooks  # noqa: E402
from media import decoded_frames, packet_payloads, video_pts  # noqa: E402
from shot_media import lossless_config, shots_clip  # noqa: E402

from mono2stereo_conv.cluster import convert_on_cluster  # noqa: E402
from mono2stereo_conv.engine import convert_file  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def hashes(tmp_path_factory):
    return tmp_path_factory.mktemp("hashes")


@pytest.fixture(scope="module")
def cluster(hashes):
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # Ray's single-machine switch: loopback only
    env = {"PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")]), "M2S_TEST_HASH_DIR": str(hashes),
           "OMP_NUM_THREADS": "1", "TQDM_DISABLE": "1", "HF_HUB_OFFLINE": "1"}
    runtime_env = {"env_vars": env, "worker_process_setup_hook": "cluster_hooks.setup"}
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
    yield {"address": ray.get_runtime_context().gcs_address}
    ray.shutdown()


@pytest.fixture()
def pictures(hashes):
    cluster_hooks.collect(hashes)
    (hashes / "slow").unlink(missing_ok=True)
    yield hashes
    (hashes / "slow").unlink(missing_ok=True)


def single_run(src, dst, cfg, hashes, monkeypatch) -> dict:
    """The single-process reference; its encoder input is hashed the same way."""
    with monkeypatch.context() as m:
        m.setenv("M2S_TEST_HASH_DIR", str(hashes))
        m.setattr(cluster_hooks.segments.SegmentEncoder, "encode", cluster_hooks._hashing_encode)
        report = convert_file(src, dst, cfg, progress=False)
    assert report.status == "ok", report.message
    return dict(cluster_hooks.collect(hashes))


def assert_same_output(single: Path, multi: Path):
    a, b = decoded_frames(single), decoded_frames(multi)
    assert len(a) == len(b)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))  # crf 0 is lossless
    assert video_pts(single) == video_pts(multi)
    assert packet_payloads(single, "audio") == packet_payloads(multi, "audio")


def test_batch_of_three_files_equals_the_single_process_run(cluster, tmp_path, pictures, monkeypatch):
    clips = [shots_clip(tmp_path / f"clip{i}", n, cuts)[0] for i, (n, cuts) in
             enumerate([(30, (7, 19)), (30, ()), (30, (5, 6, 15))])]
    _, depth = shots_clip(tmp_path / "depth", 30)  # one --depth for the batch: one map per frame of each clip
    cfg = lossless_config(depth)
    single = {}
    for src in clips:
        single.update(single_run(src, tmp_path / "single" / f"{src.stem}.mkv", cfg, pictures, monkeypatch))
    jobs = [(src, tmp_path / "multi" / f"{src.stem}.mkv") for src in clips]
    reports = convert_on_cluster(cfg, jobs, "local:2", unit_frames=6, progress=False)
    assert [r.status for r in reports] == ["ok"] * 3, [r.message for r in reports]
    assert [r.frames for r in reports] == [30, 30, 30]
    multi = cluster_hooks.collect(pictures)
    assert len(multi) == len(single) and dict(multi) == single  # every picture, once, identical
    for src in clips:
        assert_same_output(tmp_path / "single" / f"{src.stem}.mkv", tmp_path / "multi" / f"{src.stem}.mkv")
    assert not any((tmp_path / "multi").glob(".*.m2s-work"))


def test_one_clip_of_several_shots_and_a_split_long_shot(cluster, tmp_path, pictures, monkeypatch):
    # shots 0-8, 9-16, 17-46 (30 frames: split in pieces with warm-up), 47-59; unit_frames 6
    src, depth = shots_clip(tmp_path / "film", 60, (9, 17, 47))
    cfg = lossless_config(depth)
    single = single_run(src, tmp_path / "single" / "film.mkv", cfg, pictures, monkeypatch)
    out = tmp_path / "multi" / "film.mkv"
    reports = convert_on_cluster(cfg, [(src, out)], "local:2", unit_frames=6, progress=False, keep_work=True)
    assert reports[0].status == "ok", reports[0].message
    plan = json.loads((out.parent / ".film.mkv.m2s-work" / "plan.json").read_text())
    firsts = [u["first"] for u in plan["units"]]
    assert {9, 17, 47} <= set(firsts) and len(firsts) >= 8
    assert any(u["first"] != u["shot_start"] for u in plan["units"])  # the long shot was split mid-shot
    assert dict(cluster_hooks.collect(pictures)) == single
    assert_same_output(tmp_path / "single" / "film.mkv", out)


def _busy_unit_workers() -> list[int]:
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and (proc / "cmdline").read_bytes().startswith(b"ray::_run_unit"):
                pids.append(int(proc.name))
        except OSError:
            continue
    return pids


def _wait_for(predicate, timeout: float = 60.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_a_worker_killed_mid_unit_costs_that_unit_only(cluster, tmp_path, pictures, monkeypatch):
    src, depth = shots_clip(tmp_path / "film", 40, (10, 20, 30))
    cfg = lossless_config(depth)
    single = single_run(src, tmp_path / "single" / "film.mkv", cfg, pictures, monkeypatch)
    (pictures / "slow").touch()
    out = tmp_path / "multi" / "film.mkv"
    work = out.parent / ".film.mkv.m2s-work"
    killed = []

    def kill_one_mid_unit():
        # a unit with a finished segment and no entry yet is mid-unit; kill a worker running a unit then
        _wait_for(lambda: any(not (work / "units" / f"{d.name}.json").exists() and any(d.glob("seg_*.mkv"))
                              for d in work.glob("unit_*")), what="a unit in progress")
        pid = _wait_for(_busy_unit_workers, what="a busy worker")[0]
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    killer = threading.Thread(target=kill_one_mid_unit)
    killer.start()
    reports = convert_on_cluster(cfg, [(src, out)], "local:2", unit_frames=10, progress=False)
    killer.join()
    assert killed and reports[0].status == "ok", reports[0].message
    encoded = cluster_hooks.collect(pictures)
    assert len(encoded) > 40, "the killed unit was not converted again"
    assert dict(encoded) == single
    assert_same_output(tmp_path / "single" / "film.mkv", out)


def test_driver_killed_then_resume_reuses_finished_units(cluster, tmp_path, pictures, monkeypatch):
    src, depth = shots_clip(tmp_path / "film", 48, (8, 16, 24, 32, 40))
    cfg = lossless_config(depth)
    single = single_run(src, tmp_path / "single" / "film.mkv", cfg, pictures, monkeypatch)
    (pictures / "slow").touch()
    out = tmp_path / "multi" / "film.mkv"
    entries = out.parent / ".film.mkv.m2s-work" / "units"
    preset = tmp_path / "window3.toml"
    preset.write_text('description = "test"\n[temporal]\nwindow = 3\n')
    cmd = [sys.executable, str(ROOT / "tests" / "cluster_driver.py"), cluster["address"], "convert", str(src),
           "-o", str(out), "--depth", str(depth), "--codec", "libx264", "--encoder-preset", "ultrafast",
           "--crf", "0", "--segment-frames", "4", "--device", "cpu", "--unit-frames", "8", "--no-progress",
           "--preset", str(preset)]
    driver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env={**os.environ, "M2S_TEST_HASH_DIR": str(pictures)})
    try:
        _wait_for(lambda: len(list(entries.glob("unit_*.json"))) >= 2, timeout=120, what="two finished units")
    finally:
        driver.kill()  # SIGKILL
        driver.wait()
    assert not out.exists()
    finished = {p.name: p.stat().st_mtime_ns for p in entries.glob("unit_*.json")}
    assert 2 <= len(finished) < 6
    (pictures / "slow").unlink()
    cluster_hooks.collect(pictures)
    reports = convert_on_cluster(cfg, [(src, out)], "local:2", unit_frames=8, resume=True, progress=False,
                                 keep_work=True)
    assert reports[0].status == "ok", reports[0].message
    reused = int(reports[0].message.split(" of ")[0])
    assert reused >= len(finished) and reports[0].message.endswith("of 6 units reused")
    assert all((entries / name).stat().st_mtime_ns == t for name, t in finished.items())  # not redone
    resumed = dict(cluster_hooks.collect(pictures))
    assert len(resumed) == 48 - 8 * reused and resumed.items() <= single.items()
    assert_same_output(tmp_path / "single" / "film.mkv", out)


def test_temporal_fill_on_the_cluster_equals_the_single_process_run(cluster, tmp_path, pictures, monkeypatch):
    import dataclasses

    from mono2stereo_conv.config import FillConfig

    src, depth = shots_clip(tmp_path / "film", 40, (9, 17))
    cfg = dataclasses.replace(lossless_config(depth), fill=FillConfig(method="temporal", temporal_frames=3))
    single = single_run(src, tmp_path / "single" / "film.mkv", cfg, pictures, monkeypatch)
    out = tmp_path / "multi" / "film.mkv"
    reports = convert_on_cluster(cfg, [(src, out)], "local:2", unit_frames=6, progress=False, keep_work=True)
    assert reports[0].status == "ok", reports[0].message
    plan = json.loads((out.parent / ".film.mkv.m2s-work" / "plan.json").read_text())
    assert all(u["first"] == u["shot_start"] for u in plan["units"])  # whole shots: no unit needs a look-back
    assert dict(cluster_hooks.collect(pictures)) == single
    assert_same_output(tmp_path / "single" / "film.mkv", out)
