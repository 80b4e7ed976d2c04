"""Conversion on a local Ray cluster equals the single-process conversion, also after killed workers and drivers.

One loopback-only Ray instance (2 CPUs, 2 declared GPUs: Ray schedules on them without the hardware, and the
workers' ``auto`` device still resolves to the CPU) serves the whole module. Its workers are instrumented by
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
from media import decoded_frames, make_depth_video, packet_payloads, video_pts  # noqa: E402
from shot_media import lossless_config, shots_clip  # noqa: E402

from tiny_specs import tiny_spec, write_tiny_weights  # noqa: E402

from mono2stereo_conv.cluster import ClusterDriver, convert_on_cluster  # noqa: E402
from mono2stereo_conv.config import build_config, merge  # noqa: E402
from mono2stereo_conv.engine import convert_file  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def hashes(tmp_path_factory):
    return tmp_path_factory.mktemp("hashes")


@pytest.fixture(scope="module")
def model_env(tmp_path_factory):
    """What the tiny StereoVGGT checkpoints need in every process: skip the released-size check, a merge cache."""
    return {"M2S_SKIP_VERIFY": "1", "M2S_CACHE_DIR": str(tmp_path_factory.mktemp("cache"))}


@pytest.fixture(scope="module")
def cluster(hashes, model_env):
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # Ray's single-machine switch: loopback only
    env = {"PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")]), "M2S_TEST_HASH_DIR": str(hashes),
           "OMP_NUM_THREADS": "1", "TQDM_DISABLE": "1", "HF_HUB_OFFLINE": "1", **model_env}
    runtime_env = {"env_vars": env, "worker_process_setup_hook": "cluster_hooks.setup"}
    ray.init(num_cpus=2, num_gpus=2, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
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
    clash = (clips[1], tmp_path / "multi" / "CLIP0.mkv")  # the output of clips[0] (ignoring case): refused
    reports = convert_on_cluster(cfg, [*jobs, clash], "local:2", unit_frames=6, progress=False)
    assert [r.status for r in reports] == ["ok"] * 3 + ["failed"], [r.message for r in reports]
    assert "also the output of" in reports[3].message and not (tmp_path / "multi" / "CLIP0.mkv").exists()
    assert [r.frames for r in reports] == [30, 30, 30, 0]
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
            if proc.name.isdigit() and (proc / "cmdline").read_bytes().startswith(b"ray::UnitWorker.unit"):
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


def kill_one_mid_unit(work: Path, killed: list[int]) -> None:
    """A unit with a finished segment and no entry yet is mid-unit: SIGKILL a worker running a unit then."""
    _wait_for(lambda: any(not (work / "units" / f"{d.name}.json").exists() and any(d.glob("seg_*.mkv"))
                          for d in work.glob("unit_*")), what="a unit in progress")
    pid = _wait_for(_busy_unit_workers, what="a busy worker")[0]
    os.kill(pid, signal.SIGKILL)
    killed.append(pid)


def test_a_worker_killed_mid_unit_costs_that_unit_only(cluster, tmp_path, pictures, monkeypatch):
    src, depth = shots_clip(tmp_path / "film", 40, (10, 20, 30))
    cfg = lossless_config(depth)
    single = single_run(src, tmp_path / "single" / "film.mkv", cfg, pictures, monkeypatch)
    (pictures / "slow").touch()
    out = tmp_path / "multi" / "film.mkv"
    work = out.parent / ".film.mkv.m2s-work"
    killed = []
    killer = threading.Thread(target=kill_one_mid_unit, args=(work, killed))
    killer.start()
    reports = convert_on_cluster(cfg, [(src, out)], "local:2", unit_frames=10, progress=False)
    killer.join()
    assert killed and reports[0].status == "ok", reports[0].message
    encoded = cluster_hooks.collect(pictures)
    # the busy worker killed may hold a unit that had encoded nothing yet (then no frame is encoded twice): that
    # every frame is there, each with the single process's picture, is what shows its unit was converted again
    assert len(encoded) >= 40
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


def test_3d_subtitles_on_the_cluster_equal_the_single_process_track(cluster, tmp_path, pictures, monkeypatch):
    """Each unit records the disparity under the subtitles for its own frames; the join places every event from
    all of them: the track equals the single-process one (events that span units included)."""
    plain, _ = shots_clip(tmp_path / "film", 40, (9, 22))
    near_bottom = np.full((48, 64), 40, np.uint8)
    near_bottom[24:] = 230
    depth = tmp_path / "depth.mkv"
    make_depth_video(depth, [np.roll(near_bottom, i % 7, axis=1) for i in range(40)])
    script = tmp_path / "s.srt"
    script.write_text("".join(f"{k + 1}\n00:00:00,{k * 300:03d} --> 00:00:00,{k * 300 + 280:03d}\nLine {k}\n\n"
                              for k in range(3)) + "4\n00:00:00,900 --> 00:00:01,600\nAcross units\n\n")
    src = tmp_path / "film.mkv"
    subprocess.run(["ffmpeg", "-v", "error", "-i", str(plain), "-i", str(script), "-map", "0", "-map", "1", "-c",
                    "copy", str(src)], check=True)
    cfg = merge(lossless_config(depth), {"stereo": {"parallax_front_pct": 5.0}})  # 3.2 px: whole-pixel shifts
    single_run(src, tmp_path / "single" / "film.mkv", cfg, pictures, monkeypatch)
    out = tmp_path / "multi" / "film.mkv"
    reports = convert_on_cluster(cfg, [(src, out)], "local:2", unit_frames=10, progress=False)
    assert reports[0].status == "ok", reports[0].message
    subs = packet_payloads(out, "subtitle")
    assert len(subs) == 8 and subs == packet_payloads(tmp_path / "single" / "film.mkv", "subtitle")
    left, right = (p.split(b",")[4:6] for p in subs[:2])
    assert left[0] != right[0], "the two eyes' copies should be apart (the subtitles are over near content)"


def test_a_graded_film_with_the_floating_window_equals_the_single_process_run(cluster, tmp_path, pictures,
                                                                                monkeypatch):
    """--shots entries by shot number and the floating window's look-ahead and state across unit seams."""
    import dataclasses

    from mono2stereo_conv.config import GradingConfig, ShotOverride

    src, depth = shots_clip(tmp_path / "film", 60, (9, 17, 47))
    grading = GradingConfig((ShotOverride(shot=2, convergence=0.9, strength=1.5), ShotOverride(shot=3, two_d=True),
                             ShotOverride(start=2.1, end=2.3, floating_window="off")))
    cfg = dataclasses.replace(lossless_config(depth), grading=grading)
    single = single_run(src, tmp_path / "single" / "film.mkv", cfg, pictures, monkeypatch)
    out = tmp_path / "multi" / "film.mkv"
    reports = convert_on_cluster(cfg, [(src, out)], "local:2", unit_frames=6, progress=False)
    assert reports[0].status == "ok", reports[0].message
    assert dict(cluster_hooks.collect(pictures)) == single
    assert_same_output(tmp_path / "single" / "film.mkv", out)
    frames = decoded_frames(out)
    width = frames[0].shape[1] // 2
    assert all(np.array_equal(f[:, :width], f[:, width:]) for f in frames[17:47])  # shot 3 is 2d
    assert not np.array_equal(frames[5][:, :width], frames[5][:, width:])


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    return write_tiny_weights(root / "weights"), tiny_spec(root / "specs", "stereovggt")


def model_config(tiny_model):
    """The tiny StereoVGGT model on the ``auto`` device (a GPU worker on a cluster with GPUs), lossless x264."""
    weights, spec = tiny_model
    return build_config(overrides={
        "depth": {"source": "stereovggt", "pipeline": str(spec), "weights_dir": str(weights), "num_tokens": 64,
                  "batch_size": 4},
        "temporal": {"window": 3}, "device": "auto",
        "output": {"codec": "libx264", "preset": "ultrafast", "crf": 0, "segment_frames": 4}})


def _model_run(cfg, jobs, **kw) -> tuple[list, list[dict]]:
    driver = ClusterDriver(ray, cfg, unit_frames=6, progress=False, **kw)
    assert driver.resources == {"num_cpus": 1, "num_gpus": 1} and driver.workers == 2  # one worker per GPU
    reports = driver.run(jobs)
    assert all(r.status == "ok" for r in reports), [r.message for r in reports]
    return reports, driver.worker_stats


def test_the_model_loads_once_per_gpu_worker_for_a_film_and_for_a_batch(cluster, model_env, tiny_model, tmp_path,
                                                                         pictures, monkeypatch):
    for key, value in model_env.items():
        monkeypatch.setenv(key, value)
    cfg = model_config(tiny_model)
    film = shots_clip(tmp_path / "film", 36, (6, 12, 18, 24, 30))[0]  # 6 units of 6 frames
    clips = [shots_clip(tmp_path / f"clip{i}", 12, cuts)[0] for i, cuts in enumerate([(6,), (), (4, 9)])]
    for sources in ([film], clips):
        single = {}
        for src in sources:
            single.update(single_run(src, tmp_path / "single" / f"{src.stem}.mkv", cfg, pictures, monkeypatch))
        jobs = [(src, tmp_path / "multi" / f"{src.stem}.mkv") for src in sources]
        _, stats = _model_run(cfg, jobs)
        assert dict(cluster_hooks.collect(pictures)) == single
        for src in sources:
            assert_same_output(tmp_path / "single" / f"{src.stem}.mkv", tmp_path / "multi" / f"{src.stem}.mkv")
        assert sum(s["units"] for s in stats) >= (6 if sources == [film] else 3)
        assert [s["loads"] for s in stats] == [1, 1] and all(s["units"] for s in stats), stats  # once per worker
        assert sorted(s["gpu"] for s in stats) == ["0", "1"]  # each worker holds its own (declared) GPU


def test_a_killed_gpu_worker_is_replaced_and_the_output_is_unchanged(cluster, model_env, tiny_model, tmp_path,
                                                                     pictures, monkeypatch):
    for key, value in model_env.items():
        monkeypatch.setenv(key, value)
    # segments of 2 frames: a unit is "in progress" (a finished segment, no entry) for 4 of its 6 frames
    cfg = merge(model_config(tiny_model), {"output": {"segment_frames": 2}})
    src = shots_clip(tmp_path / "film", 36, (6, 12, 18, 24, 30))[0]
    single = single_run(src, tmp_path / "single" / "film.mkv", cfg, pictures, monkeypatch)
    (pictures / "slow").touch()
    out = tmp_path / "multi" / "film.mkv"
    killed: list[int] = []
    killer = threading.Thread(target=kill_one_mid_unit, args=(out.parent / ".film.mkv.m2s-work", killed))
    killer.start()
    _, stats = _model_run(cfg, [(src, out)])
    killer.join()
    encoded = cluster_hooks.collect(pictures)
    # the busy worker killed may hold a unit that had encoded nothing yet (then no frame is encoded twice): that
    # every frame is there, each with the single process's picture, is what shows its unit was converted again
    assert killed and len(encoded) >= 36
    assert dict(encoded) == single
    assert_same_output(tmp_path / "single" / "film.mkv", out)
    assert killed[0] not in [s["pid"] for s in stats]  # the killed worker was replaced by a new process,
    assert [s["loads"] for s in stats] == [1, 1]  # which loaded the model once too


def test_depth_of_a_folder_on_the_cluster_then_a_conversion_from_it(cluster, model_env, tiny_model, tmp_path,
                                                                    pictures, monkeypatch):
    """``m2s depth films -o depths --cluster`` (a file per GPU worker) writes what the local export writes, and
    ``m2s convert films --depth depths --cluster`` gives the local conversion from the same depth files."""
    from click.testing import CliRunner

    from mono2stereo_conv.cli import main
    from mono2stereo_conv.depth.export import read_depth_export, write_depth_video

    for key, value in model_env.items():
        monkeypatch.setenv(key, value)
    films, depths = tmp_path / "films", tmp_path / "depths"
    films.mkdir()
    for name, n, cuts in (("a", 12, (6,)), ("b", 10, ())):
        shots_clip(films / name, n, cuts)[1].unlink()
    weights, spec = tiny_model
    env = {**os.environ, **model_env, "M2S_TEST_HASH_DIR": str(pictures)}
    driver = [sys.executable, str(ROOT / "tests" / "cluster_driver.py"), cluster["address"]]
    run = subprocess.run([*driver, "depth", str(films), "-o", str(depths), "--pipeline", str(spec), "--weights-dir",
                          str(weights), "--no-progress"], env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0 and "2 of 2 file(s) converted" in run.stdout, run.stdout + run.stderr
    cfg = build_config(overrides={"depth": {"source": "stereovggt", "pipeline": str(spec), "weights_dir": str(weights)},
                                  "device": "auto"})
    for name in ("a", "b"):
        local = tmp_path / f"{name}.local.mkv"
        write_depth_video(films / f"{name}.mp4", local, cfg, progress=False)
        ours, theirs = list(read_depth_export(depths / f"{name}.depth.mkv")), list(read_depth_export(local))
        assert len(ours) == len(theirs) and all(np.array_equal(x.disparity, y.disparity)
                                                for x, y in zip(ours, theirs, strict=True))
    args = ["convert", str(films), "--depth", str(depths), "--codec", "libx264", "--encoder-preset", "ultrafast",
            "--crf", "0", "--device", "cpu", "--no-progress"]
    run = subprocess.run([*driver, *args, "-o", str(tmp_path / "multi"), "--unit-frames", "6"], env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0 and "2 of 2 file(s) converted" in run.stdout, run.stdout + run.stderr
    local = CliRunner().invoke(main, [*args, "-o", str(tmp_path / "single")])
    assert local.exit_code == 0, local.output
    for name in ("a", "b"):
        out = f"{name}_LRF_Full_SBS.mkv"
        assert_same_output(tmp_path / "single" / out, tmp_path / "multi" / out)
