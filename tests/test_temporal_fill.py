"""The temporal hole fill: background from nearby frames of the shot, on rendered synthetic stereo video."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from mono2stereo_conv.cli import main
from mono2stereo_conv.config import ConfigError, StereoConfig, build_config
from mono2stereo_conv.engine import convert_file
from mono2stereo_conv.io.reader import Frame
from mono2stereo_conv.stages.records import DisparityRecord
from mono2stereo_conv.stages.temporal import TemporalViewSynthesis
from mono2stereo_conv.synthesis import synthesize_view

from media import decoded_frames
from synthetic_scenes import scenes, write_clip


@pytest.fixture(scope="module")
def sequences():
    return scenes((120, 200), 12)


def _records(seq, first=0, end=None):
    end = len(seq.left) if end is None else end
    return [DisparityRecord(Frame(rgb=seq.left[i], index=i), seq.disparity[i], i == first or i in seq.cuts,
                            {"frame": i}) for i in range(first, end)]


def _temporal(seq, first=0, end=None, **fill):
    cfg = build_config(overrides={"fill": {"method": "temporal", **fill}})
    return [out.right for out in TemporalViewSynthesis(StereoConfig(), cfg.fill)(_records(seq, first, end))]


def _hole_psnr(outputs, seq, start=0):
    errors = []
    for i, right in enumerate(outputs, start=start):
        _, holes = synthesize_view(seq.left[i], seq.disparity[i], "none")
        errors.append(((right.astype(np.float64) - seq.right[i]) ** 2)[holes])
    return 10 * np.log10(255.0**2 / np.concatenate(errors).mean())


def _fast(seq):
    return [synthesize_view(seq.left[i], seq.disparity[i])[0] for i in range(len(seq.left))]


@pytest.mark.parametrize("name", ["lateral", "crossing"])
def test_temporal_beats_fast_on_hole_psnr_where_the_background_is_seen(sequences, name):
    seq = sequences[name]
    temporal, fast = _hole_psnr(_temporal(seq), seq), _hole_psnr(_fast(seq), seq)
    assert temporal > fast + 1.0, (temporal, fast)


def test_static_shot_is_the_fast_fill_exactly(sequences):
    seq = sequences["static"]
    for a, b in zip(_temporal(seq), _fast(seq), strict=True):
        assert np.array_equal(a, b)  # nothing moves: no frame shows more than this one, the fast fill does it all


def test_never_uses_pixels_across_a_cut(sequences):
    seq = sequences["cut"]
    cut = seq.cuts[0]
    together = _temporal(seq)
    assert all(np.array_equal(a, b) for a, b in zip(together[:cut], _temporal(seq, 0, cut), strict=True))
    assert all(np.array_equal(a, b) for a, b in zip(together[cut:], _temporal(seq, cut), strict=True))

    def green(img):  # the second shot's tint: red and blue at a quarter of green
        rgb = img.astype(np.float64)
        return (rgb[..., 1] > 60) & (rgb[..., 0] < 0.3 * rgb[..., 1]) & (rgb[..., 2] < 0.3 * rgb[..., 1])

    for i, right in enumerate(together[:cut]):
        _, holes = synthesize_view(seq.left[i], seq.disparity[i], "none")
        assert not (green(right) & holes).any(), f"frame {i}: a green pixel of the next shot in a hole"
    assert green(together[cut]).mean() > 0.3  # the test can see the second shot's colour


def test_look_back_and_look_ahead_are_settings(sequences):
    seq = sequences["lateral"]
    one, four = _temporal(seq, temporal_frames=1), _temporal(seq, temporal_frames=4)
    assert _hole_psnr(four, seq) > _hole_psnr(one, seq) + 0.5


def test_a_resumed_run_starts_from_its_look_back(sequences):
    seq = sequences["crossing"]
    cfg = build_config(overrides={"fill": {"method": "temporal", "temporal_frames": 4}})
    full = list(TemporalViewSynthesis(StereoConfig(), cfg.fill)(_records(seq)))
    resume_at = 7
    lookback = full[resume_at - 1].state["temporal_fill"]
    assert lookback["index"] == resume_at - cfg.fill.temporal_frames
    assert lookback["state"] == {"frame": lookback["index"] - 1}
    rest = list(TemporalViewSynthesis(StereoConfig(), cfg.fill, lookback["state"], resume_at)(
        _records(seq, lookback["index"])))
    assert [o.index for o in rest] == list(range(resume_at, len(seq.left)))
    for a, b in zip(full[resume_at:], rest, strict=True):
        assert np.array_equal(a.right, b.right) and a.state == b.state


def test_config_checks():
    with pytest.raises(ConfigError, match="numpy"):
        build_config(overrides={"fill": {"method": "temporal"}, "synthesis": {"backend": "torch"}})
    with pytest.raises(ConfigError, match="temporal_frames"):
        build_config(overrides={"fill": {"temporal_frames": 0}})


def test_auto_on_cuda_picks_the_numpy_backend_for_the_temporal_fill(monkeypatch):
    import torch

    import mono2stereo_conv.devices as devices
    from mono2stereo_conv.backend import NumpyBackend, TorchBackend, choose_backend

    monkeypatch.setattr(devices, "resolve_device", lambda device: torch.device("cuda"))
    for method, kind in (("temporal", NumpyBackend), ("fast", TorchBackend)):
        assert type(choose_backend(build_config(overrides={"fill": {"method": method}}))) is kind


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    folder = tmp_path_factory.mktemp("temporal_clip")
    seq = scenes((96, 160), 20)["crossing"]
    video, depth = folder / "crossing.mp4", folder / "crossing_depth.mkv"
    write_clip(seq, video, depth)
    return video, depth


def _config(depth, method):
    return build_config(overrides={
        "depth": {"source": "file", "path": str(depth)}, "fill": {"method": method}, "device": "cpu",
        "output": {"codec": "libx264", "preset": "ultrafast", "crf": 0, "segment_frames": 4}})


def test_an_interrupted_conversion_resumed_is_the_uninterrupted_one(clip, tmp_path, monkeypatch):
    from mono2stereo_conv.io import segments

    video, depth = clip
    ref, dst = tmp_path / "ref.mkv", tmp_path / "out.mkv"
    assert convert_file(video, ref, _config(depth, "temporal"), progress=False).status == "ok"
    fast = tmp_path / "fast.mkv"
    assert convert_file(video, fast, _config(depth, "fast"), progress=False).status == "ok"
    assert any(not np.array_equal(a, b) for a, b in zip(decoded_frames(ref), decoded_frames(fast), strict=True))
    real_write, calls = segments.SegmentWriter.write, []

    def interrupted(self, *a, **k):
        calls.append(1)
        if len(calls) == 11:  # two segments of 4 finished, the third open
            raise KeyboardInterrupt
        return real_write(self, *a, **k)

    monkeypatch.setattr(segments.SegmentWriter, "write", interrupted)
    with pytest.raises(KeyboardInterrupt):
        convert_file(video, dst, _config(depth, "temporal"), progress=False)
    monkeypatch.setattr(segments.SegmentWriter, "write", real_write)
    report = convert_file(video, dst, _config(depth, "temporal"), progress=False, resume=True)
    assert report.status == "ok" and report.resumed_from == 8
    for a, b in zip(decoded_frames(dst), decoded_frames(ref), strict=True):
        assert np.array_equal(a, b)


def test_cli_default_options_with_progress_bars(clip, tmp_path, monkeypatch):
    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    video, depth = clip
    out = tmp_path / "out.mkv"
    r = CliRunner().invoke(main, ["convert", str(video), "-o", str(out), "--depth", str(depth),
                                  "--inpaint", "temporal"])
    assert r.exit_code == 0, r.output
    frames = decoded_frames(out)
    assert len(frames) == 20 and frames[0].shape == (96, 320, 3)


def test_symmetric_stereo_fills_both_eyes(sequences):
    from mono2stereo_conv.synthesis import synthesize_pair

    stereo = StereoConfig(symmetric=True)
    fill = build_config(overrides={"fill": {"method": "temporal"}}).fill
    for name in ("static", "crossing"):
        seq = sequences[name]
        outs = list(TemporalViewSynthesis(stereo, fill)(_records(seq)))
        pairs = [synthesize_pair(seq.left[i], seq.disparity[i], stereo) for i in range(len(seq.left))]
        same = [np.array_equal(o.left, p[0]) and np.array_equal(o.right, p[1])
                for o, p in zip(outs, pairs, strict=True)]
        # static: nothing to find, so exactly the fast fill's pair; crossing: both eyes take background from the film
        assert all(same) if name == "static" else not any(same)
        if name == "crossing":
            assert any(not np.array_equal(o.left, p[0]) for o, p in zip(outs, pairs, strict=True))


def test_a_regraded_shot_resumes_each_gap_from_its_look_back(tmp_path):
    """Four shots of 10 frames, segments of 6: regrading shot 2 (frames 10-19) re-renders the gap [6, 24), which
    starts and ends mid-shot; it decodes from the look-back of frame 6 and emits from 6 on, the kept segments stay. The
    result is the conversion made with the new grading from the start."""
    import dataclasses

    from mono2stereo_conv.config import GradingConfig, ShotOverride
    from synthetic_scenes import Sequence

    cut = scenes((96, 160), 20)["cut"]
    seq = Sequence("four", *(np.concatenate([getattr(cut, f)] * 2) for f in ("left", "right", "disparity")),
                   [10, 20, 30])
    video, depth = tmp_path / "four.mp4", tmp_path / "four_depth.mkv"
    write_clip(seq, video, depth)
    base = build_config(overrides={
        "depth": {"source": "file", "path": str(depth)}, "fill": {"method": "temporal", "temporal_frames": 3},
        "device": "cpu", "output": {"codec": "libx264", "preset": "ultrafast", "crf": 0, "segment_frames": 6}})
    v1, v2 = (dataclasses.replace(base, grading=GradingConfig((ShotOverride(shot=2, convergence=c),)))
              for c in (0.2, 0.9))
    ref, dst = tmp_path / "ref.mkv", tmp_path / "out.mkv"
    assert convert_file(video, ref, v2, progress=False).status == "ok"
    assert convert_file(video, dst, v1, progress=False, keep_work=True).status == "ok"
    first = decoded_frames(dst)
    report = convert_file(video, dst, v2, progress=False, resume=True)
    assert report.status == "ok", report.message
    out, expected = decoded_frames(dst), decoded_frames(ref)
    assert not all(np.array_equal(a, b) for a, b in zip(first[10:20], expected[10:20], strict=True))
    assert len(out) == len(expected) == 40
    for i, (a, b) in enumerate(zip(out, expected, strict=True)):
        assert np.array_equal(a, b), i


def test_the_floating_window_masks_the_temporal_fills_views():
    """The scene of tests/test_floating_window.py: the same bands as with the fast fill, black over the eye."""
    from test_floating_window import convert

    from mono2stereo_conv.stages.window import window_widths

    outs, _ = convert(fill={"method": "temporal", "temporal_frames": 2})
    fast, _ = convert()
    assert [window_widths(o.state) for o in outs] == [window_widths(o.state) for o in fast]
    masked = [o for o in outs if window_widths(o.state)[0] >= 3]
    assert masked and all((o.left[:, :int(window_widths(o.state)[0])] == 0).all() for o in masked)
    assert any(not np.array_equal(o.right, f.right) for o, f in zip(outs, fast, strict=True))
