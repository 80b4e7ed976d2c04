"""Per-shot grading (`m2s convert --shots FILE`): exactly the graded shots change, 2d gives identical eyes, and a
resume after an edit re-renders the affected segments only."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from media import decoded_frames
from shot_media import W, shots_clip

from mono2stereo_conv.cli import main
from mono2stereo_conv.config import GradingConfig, ShotOverride, build_config
from mono2stereo_conv.errors import ConfigError
from mono2stereo_conv.grading import Grading, load_shots

N, CUTS = 48, (12, 24, 36)  # four shots of 12 frames
LOSSLESS = ["--crf", "0", "--encoder-preset", "ultrafast", "--no-progress", "--segment-frames", "6"]
SHOTS_TOML = """
[[shot]]
shot = 2
convergence = 0.2
strength = 1.5

[[shot]]
shot = 4
2d = true
"""


def run(src, depth, out, *extra):
    result = CliRunner().invoke(main, ["convert", str(src), "-o", str(out), "--depth", str(depth), *LOSSLESS, *extra])
    assert result.exit_code == 0, result.output
    return np.stack(decoded_frames(out)).astype(int)


@pytest.fixture(scope="module")
def film(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("graded")
    src, depth = shots_clip(tmp / "film", N, CUTS, audio=False)
    return tmp, src, depth, run(src, depth, tmp / "plain.mkv")


def test_exactly_the_graded_shots_change_and_2d_gives_identical_eyes(film):
    tmp, src, depth, plain = film
    (tmp / "shots.toml").write_text(SHOTS_TOML)
    graded = run(src, depth, tmp / "graded.mkv", "--shots", str(tmp / "shots.toml"))
    changed = [i for i in range(N) if not np.array_equal(graded[i], plain[i])]
    print(f"frames changed by the grading: {changed}")
    assert changed == list(range(12, 24)) + list(range(36, 48))
    left, right = graded[36:, :, :W], graded[36:, :, W:]
    assert np.array_equal(left, right) and np.array_equal(left, plain[36:, :, :W])  # both eyes the source
    assert not np.array_equal(plain[36:, :, :W], plain[36:, :, W:])


def test_a_csv_file_is_the_same_grading(tmp_path):
    (tmp_path / "s.toml").write_text(SHOTS_TOML)
    (tmp_path / "s.csv").write_text("shot,start,end,convergence,strength,2d\n2,,,0.2,1.5,\n4,,,,,true\n")
    assert load_shots(tmp_path / "s.csv") == load_shots(tmp_path / "s.toml")
    grading = Grading(load_shots(tmp_path / "s.toml"))
    assert grading.entry(0, 0.0) is None and grading.entry(3, 99.0).two_d
    assert grading.entry(1, 0.6).stereo(build_config().stereo, metric=False).effective_divergence == 3.0


@pytest.mark.parametrize("text, message", [
    ("[[shot]]\nshot = 0\n", "integer >= 1"),
    ("[[shot]]\nshot = 2\nconvergence = 3\n", "convergence"),
    ("[[shot]]\nstart = 4\nend = 2\n", "start < end"),
    ("[[shot]]\nshot = 2\ncolour = 1\n", "unknown key"),
    ("[[shot]]\nshot = 2\nparallax_front = 50\n", "parallax_front must be"),
])
def test_bad_shots_files_are_one_line_errors(tmp_path, text, message):
    (tmp_path / "bad.toml").write_text(text)
    src = tmp_path / "x.mp4"
    src.write_bytes(b"")
    result = CliRunner().invoke(main, ["convert", str(src), "-o", str(tmp_path / "o.mkv"), "--shots",
                                       str(tmp_path / "bad.toml")])
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output


def test_the_grading_round_trips_through_the_config_dict():
    cfg = build_config(overrides={"grading": {"overrides": (ShotOverride(shot=3, two_d=True),)}})
    assert type(cfg).from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ConfigError):
        GradingConfig(({"shot": 1, "hue": 2},))


def _cmd(src, dst, depth, shots, *extra, slow=False):
    runner = [str(Path(__file__).with_name("slow_convert.py"))] if slow else ["-m", "mono2stereo_conv.cli"]
    return [sys.executable, *runner, "convert", str(src), "-o", str(dst), "--depth", str(depth), "--shots", str(shots),
            *LOSSLESS, *extra]


def test_an_edit_then_resume_after_kill_converts_the_edited_shots_again(film):
    tmp, src, depth, plain = film
    v1, v2 = tmp / "v1.toml", tmp / "v2.toml"
    v1.write_text(SHOTS_TOML)
    v2.write_text(SHOTS_TOML.replace("convergence = 0.2", "convergence = 0.9"))  # shot 2 graded anew
    ref = {}
    for name, shots in (("v1", v1), ("v2", v2)):
        subprocess.run(_cmd(src, tmp / f"ref_{name}.mkv", depth, shots), check=True, capture_output=True)
        ref[name] = np.stack(decoded_frames(tmp / f"ref_{name}.mkv")).astype(int)
    assert not np.array_equal(ref["v1"][12:24], ref["v2"][12:24]) and np.array_equal(ref["v1"][24:], ref["v2"][24:])
    shots = tmp / "edited.toml"
    shots.write_text(SHOTS_TOML)
    dst = tmp / "edited.mkv"
    proc = subprocess.Popen(_cmd(src, dst, depth, shots, slow=True), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    manifest = tmp / ".edited.mkv.m2s-work" / "manifest.json"
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            if len(json.loads(manifest.read_text())["segments"]) >= 5:  # shots 1, 2 and half of 3
                break
        except (OSError, json.JSONDecodeError, KeyError):
            pass
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = json.loads(manifest.read_text())["segments"]
    assert 5 <= len(done) < 8 and not dst.exists()
    shots.write_text(v2.read_text())  # the edit
    r = subprocess.run(_cmd(src, dst, depth, shots, "--resume"), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    print(r.stdout, r.stderr)
    assert f"2 of {len(done)} finished segment(s) converted again (shot(s) 2)" in r.stderr
    out = np.stack(decoded_frames(dst)).astype(int)
    assert np.array_equal(out, ref["v2"])  # one grading, never two spliced


def test_the_torch_path_grades_as_numpy_does():
    """Both backends: the scene of tests/test_floating_window.py with shot 1 regraded and shot 2 in 2d."""
    from test_floating_window import SHOT_A, convert

    grading = {"overrides": ({"shot": 1, "convergence": 0.8, "parallax_front": 1.5}, {"shot": 2, "two_d": True})}
    numpy_outs, _ = convert(grading=grading)
    torch_outs, _ = convert(grading=grading, synthesis={"backend": "torch"})
    plain, _ = convert()
    for a, b in zip(numpy_outs, torch_outs, strict=True):
        assert np.abs(a.left.astype(int) - b.left.astype(int)).max() <= 1
        assert np.abs(a.right.astype(int) - b.right.astype(int)).max() <= 1
    assert all(np.array_equal(o.left, o.right) and np.array_equal(o.left, o.frame.rgb) for o in torch_outs[SHOT_A:])
    assert all(o.disparity.max() <= 0.015 * o.disparity.shape[1] + 1e-4 for o in numpy_outs[:SHOT_A])
    # convergence 0.8: the screen plane near the box, so the box stands less far in front than at the film's plane
    assert max(o.disparity.max() for o in numpy_outs[:SHOT_A]) < max(o.disparity.max() for o in plain[:SHOT_A]) - 1
