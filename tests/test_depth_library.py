"""Depth once, convert many times: ``m2s depth`` over a folder tree, then ``m2s convert TREE --depth DIR``.

The two-pass outputs are compared with the one-pass conversion of the same files (tiny StereoVGGT checkpoints,
the real loading path) through FFmpeg as the independent reader: the same frames and timestamps, the pictures
within what the 16-bit depth quantisation moves. ``m2s`` runs as a subprocess, as a user runs it, with its
progress bars on (and off).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from shot_media import H, W, shots_clip

from mono2stereo_conv.depth.export import read_depth_export

LOSSLESS = ["--codec", "libx264", "--encoder-preset", "ultrafast", "--crf", "0", "--device", "cpu"]
# the tiny random model's depth is nearly flat: divergence mode stretches its range to 4 % of the width, so that
# the views differ (~4 levels on average) and the depth's quantisation is what the comparison sees
STRONG = ["--stereo-mode", "divergence", "--divergence", "4"]


def m2s(*args, progress: bool = True, check: bool = True, **kw) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "TQDM_DISABLE"} | {"OMP_NUM_THREADS": "1"}
    if progress:
        env |= {"TQDM_MININTERVAL": "0", "TQDM_MINITERS": "1"}  # a redraw at every frame, as with a slow model
    else:
        args = (*args, "--no-progress")
    run = subprocess.run([sys.executable, "-m", "mono2stereo_conv.cli", *map(str, args)], env=env,
                         capture_output=True, text=True, timeout=600, **kw)
    assert not check or run.returncode == 0, run.stderr[-3000:]
    return run


def model_args(tiny_setup) -> list[str]:
    weights_dir, spec_path = tiny_setup
    return ["--pipeline", str(spec_path), "--weights-dir", str(weights_dir)]


def ffprobe_times(path: Path) -> list[str]:
    out = subprocess.run(["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries", "frame=pts_time",
                          "-of", "default=nw=1:nk=1", str(path)], capture_output=True, text=True, check=True).stdout
    return out.split()


def ffmpeg_frames(path: Path, width: int, height: int) -> np.ndarray:
    raw = subprocess.run(["ffmpeg", "-v", "error", "-i", str(path), "-map", "0:v:0", "-fps_mode", "passthrough", "-f", "rawvideo", "-pix_fmt",
                          "rgb24", "-"], capture_output=True, check=True).stdout
    return np.frombuffer(raw, np.uint8).reshape(-1, height, width, 3)


def films_tree(root: Path) -> list[Path]:
    """films/a.mp4 (2 shots) and films/season/b.mp4 (3 shots), H.264 + AAC; their plain depth videos removed."""
    made = [shots_clip(root / "a", 14, (7,)), shots_clip(root / "season" / "b", 18, (5, 11))]
    for _, plain in made:
        plain.unlink()
    return [src for src, _ in made]


@pytest.mark.parametrize("progress", [True, False])
def test_depth_once_then_convert_from_the_stored_depth_equals_one_pass(progress, tiny_setup, tmp_path):
    films = tmp_path / "films"
    (films / "season").mkdir(parents=True)
    sources = films_tree(films)
    depths, two, one = tmp_path / "depths", tmp_path / "two", tmp_path / "one"
    run = m2s("depth", films, "-r", "-o", depths, *model_args(tiny_setup), "--device", "cpu", progress=progress)
    assert "2 of 2 file(s) converted" in run.stdout
    assert ("14/14" in run.stderr and "18/18" in run.stderr) == progress  # the per-file bars, to the last frame
    stored = sorted(p.relative_to(depths) for p in depths.rglob("*.mkv"))
    assert stored == [Path("a.depth.mkv"), Path("season/b.depth.mkv")]  # the mirrored tree, no partial left
    assert not list(depths.rglob(".*"))
    assert [len(list(read_depth_export(depths / p))) for p in stored] == [14, 18]
    m2s("convert", films, "-r", "-o", two, "--depth", depths, *LOSSLESS, *STRONG, progress=progress)
    m2s("convert", films, "-r", "-o", one, *model_args(tiny_setup), *LOSSLESS, *STRONG, progress=progress)
    for src in sources:
        rel = src.relative_to(films).with_name(f"{src.stem}_LRF_Full_SBS.mkv")
        times = ffprobe_times(one / rel)
        assert ffprobe_times(two / rel) == times and len(times) == len(ffprobe_times(src))  # frames and times
        a, b = ffmpeg_frames(one / rel, 2 * W, H).astype(int), ffmpeg_frames(two / rel, 2 * W, H).astype(int)
        diff = np.abs(a - b)
        assert len(a) == len(b) == len(times) and np.abs(a[:, :, W:] - a[:, :, :W]).mean() > 1  # stereo
        # the stored depth is the model's within scale/2 per pixel: a few edge pixels of the warp move a level
        # or two (measured: mean 0.002-0.003, max 4)
        assert diff.mean() < 0.02 and (diff > 8).mean() < 1e-4, (diff.mean(), (diff > 8).mean(), diff.max())


def test_a_missing_depth_fails_its_file_only_and_a_depth_beside_the_input_is_found(tmp_path):
    films = tmp_path / "films"
    films.mkdir()
    a, a_plain = shots_clip(films / "a", 8, (), audio=False)  # films/a_depth.mkv: beside the input
    b, b_plain = shots_clip(films / "b", 8, (), audio=False)
    c, c_plain = shots_clip(films / "c", 8, (), audio=False)
    depths = tmp_path / "depths"
    depths.mkdir()
    b_plain.rename(depths / "b.depth.mkv")  # the name m2s depth writes
    c_plain.unlink()  # no depth for c anywhere
    run = m2s("convert", films, "-o", tmp_path / "out", "--depth", depths, *LOSSLESS, check=False)
    assert run.returncode == 1
    failed = [line for line in run.stderr.splitlines() if line.startswith("FAILED")]
    assert len(failed) == 1 and failed[0].startswith(f"FAILED  {c} : no depth for it in {depths} (looked for "
                                                     f"{depths / 'c.depth.mkv'}, ")
    assert str(films / "c_depth.*") in failed[0] and "Traceback" not in run.stderr
    assert "2 of 3 file(s) converted, 1 failed" in run.stdout  # a_depth.mkv was not taken as an input
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a_LRF_Full_SBS.mkv", "b_LRF_Full_SBS.mkv"]
    # preview finds the depth the same way, and says which one is missing
    assert m2s("preview", b, "--depth", depths, "-o", tmp_path / "b.png").returncode == 0
    bad = m2s("preview", c, "--depth", depths, "-o", tmp_path / "c.png", check=False)
    assert bad.returncode == 1 and "no depth for it in" in bad.stderr and "Traceback" not in bad.stderr
    assert (tmp_path / "b.png").is_file() and not (tmp_path / "c.png").exists()


def test_kill_9_of_m2s_depth_then_resume_finishes_without_redoing_finished_files(tiny_setup, tmp_path):
    films = tmp_path / "films"
    films.mkdir()
    for name, n in (("a", 10), ("b", 60), ("c", 60)):
        shots_clip(films / name, n, (), audio=False)[1].unlink()
    depths = tmp_path / "depths"
    env = {k: v for k, v in os.environ.items() if k != "TQDM_DISABLE"} | {"OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "mono2stereo_conv.cli", "depth", str(films), "-o", str(depths),
           *model_args(tiny_setup), "--device", "cpu"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        partial = depths / ".b.depth.mkv.partial"  # a finished, b under way
        while not ((depths / "a.depth.mkv").exists() and partial.exists() and partial.stat().st_size) \
                and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    done = {p.name: p.stat().st_mtime_ns for p in depths.glob("*.depth.mkv")}
    assert "a.depth.mkv" in done and len(done) < 3, done  # killed mid-batch
    assert list(depths.glob(".*.partial"))  # the interrupted file is a hidden partial, not a finished name
    run = m2s("depth", films, "-o", depths, *model_args(tiny_setup), "--device", "cpu", "--resume")
    assert run.stdout.count("SKIPPED") == len(done) and run.stdout.count("OK ") == 3 - len(done)
    assert all((depths / name).stat().st_mtime_ns == t for name, t in done.items())  # not redone
    assert [len(list(read_depth_export(depths / f"{n}.depth.mkv"))) for n in "abc"] == [10, 60, 60]
    assert not list(depths.glob(".*"))
    assert run.stdout.splitlines()[-1] == "3 of 3 file(s) converted"


def test_m2s_depth_refuses_a_folder_of_stored_depth_in_one_line(tmp_path):
    """``m2s depth films --depth DIR`` would re-encode per-film depth files that convert reads as they are: one
    usage line saying so, nothing written (it used to fail every file with "depth folder holds no images")."""
    from click.testing import CliRunner

    from mono2stereo_conv.cli import main

    films = tmp_path / "films"
    films.mkdir()
    shots_clip(films / "a", 6, ())
    result = CliRunner().invoke(main, ["depth", str(films), "-o", str(tmp_path / "out"), "--depth", str(films)])
    assert result.exit_code == 2 and "a folder of stored depth needs no export" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "out").exists()
