"""Batches (mono2stereo_conv.batch) run as a user runs them: `m2s convert FOLDER -o OUT` with default options and
progress bars on. Two inputs never share an output; a batch never reads its own outputs as inputs."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from mono2stereo_conv import batch
from mono2stereo_conv.cli import main
from mono2stereo_conv.config import build_config

from media import depth_ramp, make_depth_video, make_video

W, H, N = 64, 48, 6


def _films(tmp_path: Path, *names: str) -> tuple[Path, Path]:
    films = tmp_path / "films"
    for name in names:
        (films / name).parent.mkdir(parents=True, exist_ok=True)
        make_video(films / name, n_frames=N, width=W, height=H, audio=False)
    depth = tmp_path / "d.mkv"
    make_depth_video(depth, depth_ramp(W, H, N))
    return films, depth


def _m2s(monkeypatch, *args: str):
    monkeypatch.delenv("TQDM_DISABLE", raising=False)  # the default: progress bars on
    return CliRunner().invoke(main, ["convert", *args])


def test_two_inputs_with_one_stem_are_not_converted_to_one_output(tmp_path, monkeypatch):
    films, depth = _films(tmp_path, "a.mp4", "a.mkv", "b.mp4")
    out = tmp_path / "3d"
    r = _m2s(monkeypatch, str(films), "-o", str(out), "--depth", str(depth))
    assert r.exit_code == 1, r.output
    refusal = next(line for line in r.output.splitlines() if "not converted" in line)
    # the refusal names both inputs and the output, and comes before anything was converted
    assert refusal.startswith(f"FAILED  {films / 'a.mp4'} ") and str(films / "a.mkv") in refusal, refusal
    assert "a_LRF_Full_SBS.mkv" in refusal and r.output.index(refusal) < r.output.index("OK      ")
    assert sorted(p.name for p in out.iterdir()) == ["a_LRF_Full_SBS.mkv", "b_LRF_Full_SBS.mkv"]
    assert r.output.count("OK      ") == 2 and "2 of 3 file(s) converted, 1 failed" in r.output


def test_collisions_are_found_ignoring_case_for_every_output_and_input():
    cfg = build_config(overrides={"output": {"layout": "two-stream"}})
    # two-stream in MP4: two files per output, o/A_L.mp4 and o/A_R.mp4
    jobs = [(Path("f/A.mp4"), Path("o/A.mp4")), (Path("f/a.mkv"), Path("o/a.mp4")),
            (Path("f/c.mp4"), Path("f/d.mp4")), (Path("f/D_R.mp4"), Path("o/D.mp4"))]  # f/d_R.mp4 is an input
    refused = batch.refuse_collisions(jobs, cfg)
    assert sorted(refused) == [1, 2]
    assert "f/A.mp4" in refused[1].message and "o/a_L.mp4" in refused[1].message.replace("\\", "/")
    assert "d_R.mp4 is the input f/D_R.mp4" in refused[2].message.replace("\\", "/")
    assert batch.refuse_collisions(jobs[:1] + [(Path("f/b.mkv"), Path("o/b.mp4"))], cfg) == {}


def test_output_folder_inside_the_input_tree_is_not_read_as_input(tmp_path, monkeypatch):
    films, depth = _films(tmp_path, "a.mp4", "sub/b.mkv")
    out = films / "3d"
    args = [str(films), "-o", str(out), "--recursive", "--depth", str(depth)]
    r = _m2s(monkeypatch, *args)
    assert r.exit_code == 0, r.output
    made = sorted(p.relative_to(out).as_posix() for p in out.rglob("*.mkv"))
    assert made == ["a_LRF_Full_SBS.mkv", "sub/b_LRF_Full_SBS.mkv"]
    r = _m2s(monkeypatch, *args, "--skip-existing")
    assert r.exit_code == 0, r.output
    assert r.output.count("SKIPPED") == 2 and "2 of 2 file(s) converted" in r.output
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*.mkv")) == made


def test_outputs_and_work_folders_elsewhere_in_the_tree_are_skipped(tmp_path):
    films, _ = _films(tmp_path, "a.mp4", "old/a_LRF_Full_SBS.mkv", "old/b.3D.HSBS.mp4")
    work = films / "old" / ".c_LR.mkv.m2s-work"
    work.mkdir()
    make_video(work / "seg_0000.mkv", n_frames=2, width=W, height=H, audio=False)
    make_video(films / "old" / ".c_LR.partial.mkv", n_frames=2, width=W, height=H, audio=False)
    items, scanned, skipped = batch.collect_inputs([films], recursive=True)
    assert scanned and [rel.as_posix() for _, rel in items] == ["a.mp4"]
    assert sorted(p.name for p in skipped) == ["a_LRF_Full_SBS.mkv", "b.3D.HSBS.mp4"]
    # a file named on the command line is always an input
    items, _, _ = batch.collect_inputs([films / "old" / "a_LRF_Full_SBS.mkv"])
    assert [p.name for p, _ in items] == ["a_LRF_Full_SBS.mkv"]
