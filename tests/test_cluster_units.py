"""Work units without Ray: the split, the claim that a unit starting at a cut needs no state, warm-ups, seams.

The driver's seam check is run through a synchronous in-process stand-in for Ray (``FakeRay``), so that the
plan's warm-up can be shortened with monkeypatch and the re-run from the predecessor's state exercised.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import cluster_hooks
from media import decoded_frames
from shot_media import lossless_config, shots_clip

from mono2stereo_conv.cluster import units as units_module
from mono2stereo_conv.cluster.connect import parse_cluster
from mono2stereo_conv.cluster.driver import ClusterDriver
from mono2stereo_conv.cluster.units import split_units, warmup_frames
from mono2stereo_conv.cluster.worker import convert_unit
from mono2stereo_conv.config import TemporalConfig
from mono2stereo_conv.converter import StereoConverter
from mono2stereo_conv.engine import convert_file
from mono2stereo_conv.errors import ConfigError
from mono2stereo_conv.io.reader import open_input


def test_split_units_cover_the_film_at_cuts_with_aligned_decode_ranges():
    starts = [0, 5, 9, 30, 31, 80]
    units = split_units(100, starts, unit_frames=10, batch=4, window=3, warmup=6)
    assert [u.first for u in units][0] == 0 and units[-1].end == 100
    assert all(a.end == b.first for a, b in zip(units[:-1], units[1:]))
    assert (units[0].first, units[0].end) == (0, 9)  # short shots are packed together
    assert {9, 30, 31, 80} <= {u.first for u in units}  # shot cuts start units
    for u in units:
        assert u.decode_from % 4 == 0 and u.decode_from <= u.warm_from <= u.first < u.end <= u.decode_to <= 100
        assert 1 <= u.frames <= 20
        if u.first in starts:
            assert u.warm_from == u.first and u.exact
        else:  # inside the shots longer than 2 units (9..29, 31..79): a warm-up of 6 frames, not before the shot
            assert u.shot_start in (9, 31) and u.warm_from == max(u.shot_start, u.first - 6)
        if u.end not in starts and u.end != 100:
            assert u.decode_to >= u.end + 2  # the statistics window of the last frames
    assert not split_units(0, [0], unit_frames=10, batch=4, window=3, warmup=6)
    whole = split_units(100, starts, unit_frames=10, batch=4, window=3, warmup=6, split_shots=False)
    assert all(u.first in starts for u in whole)  # a stateful filler: shots are never split


def test_warmup_covers_the_ema_memory():
    assert warmup_frames(TemporalConfig(ema_decay=0.9)) == 395  # 0.9^395 < 2^-60
    assert warmup_frames(TemporalConfig(ema_decay=0.0)) == 0
    assert warmup_frames(TemporalConfig(enabled=False)) == 0


def test_workers_get_the_settings_that_choose_the_model_files(monkeypatch):
    """A worker on another node must look for the weights where the driver does and load the same revisions."""
    import types

    from mono2stereo_conv.cluster.connect import ClusterSpec, connect, forwarded_environment

    env = {"M2S_WEIGHTS_DIR": "/shared/weights", "M2S_REVISION_VGGT_1B": "main", "HF_HUB_OFFLINE": "1",
           "HF_HOME": "/shared/hf", "HF_TOKEN": "hf_secret", "PATH": "/usr/bin", "CUDA_VISIBLE_DEVICES": "0"}
    assert forwarded_environment(env) == {"HF_HOME": "/shared/hf", "HF_HUB_OFFLINE": "1",
                                          "M2S_REVISION_VGGT_1B": "main", "M2S_WEIGHTS_DIR": "/shared/weights"}
    calls = []
    fake = types.SimpleNamespace(is_initialized=lambda: False, init=lambda **kw: calls.append(kw))
    monkeypatch.setitem(sys.modules, "ray", fake)
    monkeypatch.setenv("M2S_WEIGHTS_DIR", "/shared/weights")
    for spec in (ClusterSpec("local", cpus=2), ClusterSpec("address", address="head:6379")):
        connect(spec)
        assert calls[-1]["runtime_env"]["env_vars"]["M2S_WEIGHTS_DIR"] == "/shared/weights"
        assert "PATH" not in calls[-1]["runtime_env"]["env_vars"]


def test_cluster_values_parse():
    assert parse_cluster("local").kind == "local" and parse_cluster("local:3").cpus == 3
    assert parse_cluster("auto").address == "auto"
    assert parse_cluster("ray://head:10001").address == "ray://head:10001"
    assert parse_cluster("10.0.0.5:6379").kind == "address"
    for bad in ("local:0", "remote", "host"):
        with pytest.raises(ConfigError, match="--cluster"):
            parse_cluster(bad)


def _outputs(src, cfg, first: int = 0, end: int | None = None, state=None):
    """(left, right) of frames [first, end) converted from a fresh (or the given) state."""
    reader = open_input(src)
    conv = StereoConverter(cfg)
    conv.start(reader.info, resume_index=first)
    frames = (f for f in reader.frames() if f.index >= first and (end is None or f.index < end))
    out = [(o.left, o.right) for o in conv.process(frames, state)]
    reader.close()
    return out


def test_a_unit_starting_at_a_cut_from_a_fresh_state_gives_the_single_run_frames(tmp_path):
    cuts = (6, 13, 14, 21)
    src, depth = shots_clip(tmp_path / "film", 28, cuts, audio=False)
    cfg = lossless_config(depth)
    full = _outputs(src, cfg)
    for a, b in zip((0, *cuts), (*cuts, 28)):
        part = _outputs(src, cfg, a, b)
        assert len(part) == b - a
        assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(part, full[a:b]))
    # inside a shot a fresh state is NOT the single run's (the EMA restarts): what the warm-up is for
    inside = _outputs(src, cfg, 17, 21)
    assert not all(np.array_equal(x[1], y[1]) for x, y in zip(inside, full[17:21]))


class _Ref:
    def __init__(self, fn, args):
        self.fn, self.args = fn, args


class _Remote:
    def __init__(self, fn):
        self.fn = fn

    def options(self, **_):
        return self

    def remote(self, *args):
        if isinstance(self.fn, type):
            return _Actor(self.fn(*args))
        return _Ref(self.fn, args)


class _Actor:
    def __init__(self, obj):
        self.obj = obj

    def __getattr__(self, name):
        return _Remote(getattr(self.obj, name))


class FakeRay:
    """Runs every task at ``get`` time, in submission order, in this process."""

    def remote(self, *args, **_):
        return _Remote(args[0]) if args else _Remote

    def cluster_resources(self):
        return {"CPU": 1}

    def wait(self, refs, num_returns=1, timeout=None):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        return [self.get(r) for r in ref] if isinstance(ref, list) else ref.fn(*ref.args)

    def kill(self, actor):
        pass


def test_a_short_warmup_is_caught_at_the_seam_and_rerun_from_the_predecessor_state(tmp_path, monkeypatch):
    src, depth = shots_clip(tmp_path / "film", 40, (5,))  # one long shot 5..39, split in pieces
    cfg = lossless_config(depth, ema_decay=0.8)
    monkeypatch.setenv("M2S_TEST_HASH_DIR", str(tmp_path))
    monkeypatch.setattr(cluster_hooks.segments.SegmentEncoder, "encode", cluster_hooks._hashing_encode)
    assert convert_file(src, tmp_path / "single" / "film.mkv", cfg, progress=False).status == "ok"
    single = dict(cluster_hooks.collect(tmp_path))  # keys: (output name, pts)
    reports = {}
    real_warmup = units_module.warmup_frames
    for warmup in (2, None):  # 2 frames: the EMA has not forgotten its start; None: the real warm-up
        monkeypatch.setattr(units_module, "warmup_frames", real_warmup if warmup is None else lambda t: warmup)
        out = tmp_path / f"multi{warmup}" / "film.mkv"
        driver = ClusterDriver(FakeRay(), cfg, unit_frames=6, progress=False)
        reports[warmup] = driver.run([(src, out)])[0]
        assert reports[warmup].status == "ok", reports[warmup].message
        assert dict(cluster_hooks.collect(tmp_path)) == single
        a, b = decoded_frames(tmp_path / "single" / "film.mkv"), decoded_frames(out)
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert "re-run from the predecessor's state" in reports[2].message
    assert "re-run" not in reports[None].message  # the full warm-up converges: no seam re-run


def test_a_seeded_unit_equals_the_single_run(tmp_path):
    src, depth = shots_clip(tmp_path / "film", 24, (), audio=False)
    cfg = lossless_config(depth)
    units = split_units(24, [0], unit_frames=6, batch=4, window=3, warmup=0)
    assert len(units) == 4 and units[1].warm_from == units[1].first == 6  # no warm-up at all
    first = convert_unit(src, tmp_path / "out.mkv", cfg, units[0], tmp_path / "work")
    second = convert_unit(src, tmp_path / "out.mkv", cfg, units[1], tmp_path / "work", state=first.end_state)
    assert second.seeded and second.frames == 6 and second.seam_state is None
    full, seeded = _outputs(src, cfg), _outputs(src, cfg, 6, None, first.end_state)[:6]  # with look-ahead
    assert all(np.array_equal(x[1], y[1]) for x, y in zip(seeded, full[6:12], strict=True))


def test_convert_without_cluster_does_not_import_ray(tmp_path):
    src, depth = shots_clip(tmp_path / "film", 6, (), audio=False)
    code = ("import sys\nfrom mono2stereo_conv.cli import main\n"
            f"try:\n    main(['convert', {str(src)!r}, '-o', {str(tmp_path / 'o.mkv')!r}, '--depth', {str(depth)!r},"
            " '--no-progress'])\nexcept SystemExit as e:\n    assert e.code == 0, e.code\n"
            "assert 'ray' not in sys.modules, 'ray imported'\nprint('no ray')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and "no ray" in r.stdout, r.stderr


def test_unit_resources_follow_the_model_and_the_cpu_share():
    from mono2stereo_conv.cluster.driver import unit_resources
    from mono2stereo_conv.config import build_config

    file_depth = build_config(overrides={"depth": {"source": "file", "path": "d.mkv"}, "device": "cuda"})
    model = build_config(overrides={"device": "cuda"})
    assert unit_resources(file_depth, cluster_gpus=8) == {"num_cpus": 1, "num_gpus": 0}  # no model: CPU workers
    assert unit_resources(model, cluster_gpus=8, cpus_per_unit=6) == {"num_cpus": 6, "num_gpus": 1}
    assert unit_resources(model, cluster_gpus=0) == {"num_cpus": 1, "num_gpus": 0}  # a CPU-only cluster
    with pytest.raises(ValueError, match="cpus_per_unit"):
        unit_resources(model, cluster_gpus=8, cpus_per_unit=0)


def _as_depth_export(plain, src, path):
    """The plain depth video ``plain`` rewritten as an ``m2s depth`` video stamped with ``src``'s frame times."""
    from mono2stereo_conv.depth.base import DisparityFrame
    from mono2stereo_conv.depth.export import DepthWriter
    from mono2stereo_conv.depth.file_source import FileDepthSource

    with open_input(src) as reader:
        frames = list(reader.frames())
    source = FileDepthSource(plain)
    source.seek(0)
    maps = source.predict([f.rgb for f in frames], [f.index for f in frames])
    with DepthWriter(path, metric=False, source="plain", time_base=frames[0].time_base, rate=None) as writer:
        for f, m in zip(frames, maps, strict=True):
            writer.write(DisparityFrame(m.disparity, metric=False), f.pts)
    return path


def test_units_seek_an_m2s_depth_video_and_give_the_single_run(tmp_path, monkeypatch):
    """Each unit after the first seeks the depth video to its first frame's time (no decode from the start)."""
    from mono2stereo_conv.depth.file_source import FileDepthSource

    src, plain = shots_clip(tmp_path / "film", 24, (9,), audio=False)
    cfg = lossless_config(_as_depth_export(plain, src, tmp_path / "film_m2s_depth.mkv"))
    methods, real_seek = [], FileDepthSource.seek

    def seek(self, index, time=None):
        real_seek(self, index, time)
        methods.append((index, self.resume_method))

    monkeypatch.setattr(FileDepthSource, "seek", seek)
    assert convert_file(src, tmp_path / "single" / "film.mkv", cfg, progress=False).status == "ok"
    out = tmp_path / "multi" / "film.mkv"
    report = ClusterDriver(FakeRay(), cfg, unit_frames=6, progress=False).run([(src, out)])[0]
    assert report.status == "ok", report.message
    mid_film = [(i, m) for i, m in methods if i > 0]
    assert mid_film and all(m == "seek" for _, m in mid_film), methods
    a, b = decoded_frames(tmp_path / "single" / "film.mkv"), decoded_frames(out)
    assert len(a) == 24 and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


PLANNED = ["packed_b_avi", "h264_ts_offset", "mpeg2_ts", "vfr_mkv", "mp4_editlist", "h264_mkv", "interlaced_mpeg2",
           "corrupt_packet"]


@pytest.mark.parametrize("kind", PLANNED)
def test_the_planning_pass_in_parts_equals_one_pass(kind, corpus):
    """Real files (packed B-frames, MPEG-TS with an offset, VFR, an edit list, a corrupt packet): the planning pass
    decoded in time ranges, each from the reader's exact seek, joins into the one-pass plan, frame for frame."""
    from mono2stereo_conv.cluster.driver import join_plan, plan_file, plan_part
    from mono2stereo_conv.cluster.units import scan_ranges

    src = corpus.path(kind)
    cfg = lossless_config(src)  # any config: the plan reads the temporal and depth batch settings only
    one = plan_file(str(src), cfg, 6)
    with open_input(src) as reader:
        ranges = scan_ranges(reader.info, 3)
    assert len(ranges) == 3
    parts = [plan_part(str(src), cfg, start, end) for start, end in ranges]
    assert all(part.pts for part in parts)  # every range holds frames
    assert join_plan(parts, cfg, 6) == one


def test_a_cluster_job_plans_in_parts_and_gives_the_single_run(tmp_path, monkeypatch):
    src, depth = shots_clip(tmp_path / "film", 28, (6, 13, 14, 21), audio=False)
    cfg = lossless_config(depth)
    assert convert_file(src, tmp_path / "single" / "film.mkv", cfg, progress=False).status == "ok"
    plans = {}
    for parts in (1, 4):
        out = tmp_path / f"parts{parts}" / "film.mkv"
        driver = ClusterDriver(FakeRay(), cfg, unit_frames=6, progress=False, keep_work=True, plan_parts=parts)
        submitted = []
        real_submit = driver._submit
        monkeypatch.setattr(driver, "_submit", lambda fn, args, job, kind, number=-1: (
            submitted.append(kind), real_submit(fn, args, job, kind, number)))
        report = driver.run([(src, out)])[0]
        assert report.status == "ok", report.message
        plans[parts] = json.loads((out.parent / ".film.mkv.m2s-work" / "plan.json").read_text())
        assert submitted.count("part") == (0 if parts == 1 else 4) and submitted.count("plan") == (parts == 1)
        a, b = decoded_frames(tmp_path / "single" / "film.mkv"), decoded_frames(out)
        assert len(a) == 28 and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert plans[1] == plans[4]


def test_the_planning_pass_is_split_only_over_nodes(corpus, monkeypatch):
    """On one machine the decoder's threads already use every core: one pass. Over nodes: one range per node,
    at most one per ``PLAN_PART_FRAMES`` frames; an image sequence is never split."""
    from mono2stereo_conv.cluster import driver as driver_module
    from mono2stereo_conv.cluster import planning

    src = corpus.path("h264_mkv")
    cfg = lossless_config(src)
    monkeypatch.setattr(planning, "PLAN_PART_FRAMES", 5)
    assert len(planning.plan_ranges(src, cfg, None, nodes=1)) == 1
    assert len(planning.plan_ranges(src, cfg, None, nodes=3)) == 3
    with open_input(src) as reader:
        frames = reader.info.frame_count
    assert len(planning.plan_ranges(src, cfg, None, nodes=1000)) == -(-frames // 5)
    assert len(planning.plan_ranges(src, cfg, 2, nodes=1)) == 2  # asked for explicitly
    assert driver_module._node_count(FakeRay()) == 1


def test_a_saved_plan_reads_back_and_a_stale_one_is_planned_again(tmp_path):
    """``plan.json`` is the plan's JSON form with its version; --resume reads back exactly that plan, and gets
    None (plan again) for a missing, unreadable, other-version or other-``unit_frames`` file."""
    from mono2stereo_conv.cluster.planning import PLAN_VERSION, FilePlan, plan_file, save_plan, saved_plan

    src, depth = shots_clip(tmp_path / "film", 14, (6,), audio=False)
    plan = plan_file(str(src), lossless_config(depth), 6)
    assert isinstance(plan, FilePlan) and plan.total == 14 and [u.first for u in plan.units] == [0, 6]
    folder = tmp_path / "work"
    folder.mkdir()
    assert saved_plan(folder, 6) is None  # nothing saved
    save_plan(folder, plan)
    data = json.loads((folder / "plan.json").read_text())
    assert data["version"] == PLAN_VERSION and data["units"][1]["first"] == 6 and data["total"] == 14
    assert saved_plan(folder, 6) == plan and FilePlan.from_dict(data) == plan
    assert saved_plan(folder, 7) is None  # planned for other units
    (folder / "plan.json").write_text(json.dumps({**data, "version": PLAN_VERSION - 1}))
    assert saved_plan(folder, 6) is None
    for broken in ("{", "[]", json.dumps({k: v for k, v in data.items() if k != "units"})):
        (folder / "plan.json").write_text(broken)
        assert saved_plan(folder, 6) is None
