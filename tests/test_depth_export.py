"""``m2s depth``: the depth source's raw output written as 16-bit FFV1 and read back by ``--depth``."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest
from click.testing import CliRunner
from shot_media import depth_maps, lossless_config, shots_clip

from mono2stereo_conv.cli import main
from mono2stereo_conv.depth.export import write_depth_video
from mono2stereo_conv.config import build_config
from mono2stereo_conv.converter import StereoConverter
from mono2stereo_conv.depth.base import DisparityFrame
from mono2stereo_conv.depth.export import (
    DepthWriter,
    is_depth_export,
    open_depth_export,
    quantise,
    read_depth_export,
)
from mono2stereo_conv.io.reader import open_input


def _pixel_disparities(src, cfg):
    reader = open_input(src)
    conv = StereoConverter(cfg)
    conv.start(reader.info)
    out = [(o.disparity, o.right) for o in conv.process(reader.frames())]
    reader.close()
    return out


def test_writer_round_trip_keeps_values_metric_flag_and_focal(tmp_path):
    rng = np.random.default_rng(0)
    frames = [DisparityFrame((rng.random((12, 20)) * 40 + 1).astype(np.float32), metric=True, focal_px=50.0 + i)
              for i in range(5)]
    frames.append(DisparityFrame(np.zeros((12, 20), np.float32), metric=True, focal_px=None))
    path = tmp_path / "d.mkv"
    with DepthWriter(path, metric=True, source="test", time_base=None) as writer:
        for i, f in enumerate(frames):
            writer.write(f, i)
    assert is_depth_export(path) and not is_depth_export(tmp_path / "missing.mkv")
    back = list(read_depth_export(path))
    assert len(back) == 6 and all(b.metric for b in back)
    assert [b.focal_px for b in back] == [50.0, 51.0, 52.0, 53.0, 54.0, None]
    for a, b in zip(frames, back):
        _, scale = quantise(a.disparity)
        assert np.abs(a.disparity - b.disparity).max() <= scale / 2 + 1e-6 * a.disparity.max()
    assert [b.focal_px for b in read_depth_export(path, start=4)] == [54.0, None]


def test_stereovggt_depth_written_then_read_back_gives_the_same_pixel_disparity(tiny_setup, tmp_path):
    weights_dir, spec_path = tiny_setup
    src, _ = shots_clip(tmp_path / "film", 10, (5,), audio=False)
    model = build_config(overrides={
        "depth": {"source": "stereovggt", "pipeline": str(spec_path), "weights_dir": str(weights_dir),
                  "num_tokens": 64, "batch_size": 4}, "temporal": {"window": 3}, "device": "cpu"})
    depth = tmp_path / "film_depth.mkv"
    assert write_depth_video(src, depth, model, progress=False) == 10
    reused = build_config(overrides={"depth": {"source": "file", "path": str(depth)}, "temporal": {"window": 3},
                                     "device": "cpu"})
    direct, from_file = _pixel_disparities(src, model), _pixel_disparities(src, reused)
    assert len(direct) == len(from_file) == 10
    worst = max(float(np.abs(a[0] - b[0]).max()) for a, b in zip(direct, from_file))
    spread = max(float(np.abs(a[0]).max()) for a in direct)
    assert spread > 0.01  # the prior moved pixels (a random tiny model: a flat scene, inside the comfort limits)
    assert worst <= 1e-3 * spread, (worst, spread)  # 16-bit quantisation, not another mapping
    # the metric prior (not the divergence mapping of a plain depth video) was used
    plain = build_config(overrides={"depth": {"source": "file", "path": str(tmp_path / "plain.mkv")},
                                    "temporal": {"window": 3}, "device": "cpu"})
    from media import make_depth_video

    make_depth_video(tmp_path / "plain.mkv", [np.rint(f.disparity / f.disparity.max() * 65535).astype(np.uint16)
                                              for f in read_depth_export(depth)])
    relative = _pixel_disparities(src, plain)
    assert max(float(np.abs(a[0] - b[0]).max()) for a, b in zip(direct, relative)) > 10 * worst


def test_m2s_depth_cli_reencodes_a_depth_video(tmp_path):
    src, depth = shots_clip(tmp_path / "film", 8, (), audio=False)
    out = tmp_path / "exported.mkv"
    result = CliRunner().invoke(main, ["depth", str(src), "-o", str(out), "--depth", str(depth), "--no-progress",
                                       "--device", "cpu"])
    assert result.exit_code == 0, result.output
    assert "8 depth frames" in result.output and is_depth_export(out)
    back = list(read_depth_export(out))
    assert not back[0].metric and back[0].focal_px is None
    originals = depth_maps(8)
    assert all(np.abs(b.disparity - m / 255.0).max() < 1e-4 for b, m in zip(back, originals))
    a = _pixel_disparities(src, lossless_config(depth))
    b = _pixel_disparities(src, lossless_config(out))
    assert max(float(np.abs(x[0] - y[0]).max()) for x, y in zip(a, b)) < 0.01  # pixels, 16-bit quantisation
    bad = CliRunner().invoke(main, ["depth", str(src), "-o", str(tmp_path / "d.mp4"), "--depth", str(depth)])
    assert bad.exit_code == 2 and ".mkv" in bad.output


@pytest.mark.parametrize("values", [np.zeros((3, 4), np.float32), np.full((3, 4), 7.5, np.float32)])
def test_quantise_edge_cases(values):
    q, scale = quantise(values)
    assert q.dtype == np.uint16 and np.allclose(q * scale, values, atol=scale / 2 + 1e-9)


def _numbered_export(path, n, time_base=Fraction(1, 90000), step=3003):
    """An m2s depth video whose frame i is the constant disparity i + 1, at pts i * step (NTSC times by default:
    not whole milliseconds, as Matroska stores them)."""
    with DepthWriter(path, metric=True, source="test", time_base=time_base, rate=Fraction(30000, 1001)) as writer:
        for i in range(n):
            writer.write(DisparityFrame(np.full((6, 8), i + 1.0, np.float32), metric=True, focal_px=None), i * step)
    return [i * step * time_base for i in range(n)]


def _values(frames):
    return [round(float(f.disparity.mean()), 3) for f in frames]


def test_reading_from_a_frame_seeks_to_its_time(tmp_path):
    path = tmp_path / "d.mkv"
    times = _numbered_export(path, 60)
    for start in (1, 25, 59):
        frames, method = open_depth_export(path, start, times[start])
        assert method == "seek"
        assert _values(frames) == list(range(start + 1, 61))
    # a time the file holds no frame at (another source's, say): counted from the start, the same frames
    frames, method = open_depth_export(path, 25, times[25] + Fraction(1, 100))
    assert method == "from start" and _values(frames) == list(range(26, 61))
    frames, method = open_depth_export(path, 25)  # no time known
    assert method == "from start" and _values(itertools.islice(frames, 3)) == [26, 27, 28]


def test_a_resumed_conversion_seeks_the_depth_file(tmp_path, monkeypatch):
    """The engine, the cluster worker and the preview hand the resume frame's time to the depth source."""
    src, _ = shots_clip(tmp_path / "film", 12, (), audio=False)
    depth = tmp_path / "film_depth.mkv"
    with open_input(src) as reader:
        frames = list(reader.frames())
    with DepthWriter(depth, metric=False, source="test", time_base=frames[0].time_base, rate=None) as writer:
        for f in frames:
            writer.write(DisparityFrame(np.full((6, 8), f.index + 1.0, np.float32), metric=False), f.pts)
    cfg = build_config(overrides={"depth": {"source": "file", "path": str(depth)}, "temporal": {"window": 3},
                                  "device": "cpu"})
    conv = StereoConverter(cfg)
    with open_input(src) as reader:
        conv.start(reader.info, resume_index=7, resume_time=frames[7].exact_time)
        assert conv.depth_source.resume_method == "seek"
        got = conv.depth_source.predict([f.rgb for f in frames[7:9]], [7, 8])
    assert _values(got) == [8, 9]
    from mono2stereo_conv import converter as converter_module

    seen = []
    real_start = converter_module.StereoConverter.start

    def start(self, info, *, resume_index=0, resume_time=None):
        seen.append((resume_index, resume_time))
        return real_start(self, info, resume_index=resume_index, resume_time=resume_time)

    monkeypatch.setattr(converter_module.StereoConverter, "start", start)
    from mono2stereo_conv.preview import render_frame

    render_frame(src, cfg, at=float(frames[5].exact_time))
    assert seen[-1][1] == frames[seen[-1][0]].exact_time and seen[-1][0] > 0



@pytest.mark.parametrize("source", ["file", "stereovggt"])
def test_m2s_depth_with_its_default_progress_bar(source, tiny_setup, tmp_path):
    # the default: the progress bar is shown, and every frame must reach the depth stage (not tqdm's return
    # value); a subprocess, as a user runs m2s, so that tqdm reads a redraw at every frame (as with a slow model)
    # from the environment when it is imported
    src, depth = shots_clip(tmp_path / "film", 6, (), audio=False)
    out = tmp_path / "exported.mkv"
    if source == "file":
        args = ["--depth", str(depth)]
    else:  # the production loading path, pointed at tiny checkpoints
        weights_dir, spec_path = tiny_setup
        args = ["--pipeline", str(spec_path), "--weights-dir", str(weights_dir)]
    env = {k: v for k, v in os.environ.items() if k != "TQDM_DISABLE"} | {"TQDM_MININTERVAL": "0", "TQDM_MINITERS": "1"}
    run = subprocess.run([sys.executable, "-m", "mono2stereo_conv.cli", "depth", str(src), "-o", str(out), *args],
                         env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "6 depth frames" in run.stdout and "6/6" in run.stderr  # the bar was drawn, to the last frame
    back = list(read_depth_export(out))
    assert len(back) == 6 and back[0].metric == (source == "stereovggt")
