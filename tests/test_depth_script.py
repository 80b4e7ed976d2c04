"""`m2s analyze`: the depth script of a multi-shot film, checked against the conversion's own per-frame numbers."""

from __future__ import annotations

import csv
import json

import numpy as np
from click.testing import CliRunner
from shot_media import shots_clip

from mono2stereo_conv import StereoConverter
from mono2stereo_conv.cli import main
from mono2stereo_conv.config import build_config
from mono2stereo_conv.io.reader import open_input
from mono2stereo_conv.stages.window import window_widths

CUTS = (30, 55, 80)
N = 96


def engine_frames(src, depth):
    """Every output of the full conversion path (warp and fill included) of ``src``, numpy."""
    cfg = build_config(overrides={"depth": {"source": "file", "path": str(depth)}, "device": "cpu"})
    reader = open_input(src)
    conv = StereoConverter(cfg)
    conv.start(reader.info)
    try:
        return list(conv.process(reader.frames())), reader.info.width
    finally:
        reader.close()


def test_analyze_writes_the_numbers_of_the_conversion(tmp_path, monkeypatch):
    monkeypatch.delenv("TQDM_DISABLE", raising=False)  # the default path: the progress bar on
    src, depth = shots_clip(tmp_path / "film", N, CUTS, audio=False)
    out = tmp_path / "script"
    result = CliRunner().invoke(main, ["analyze", str(src), "--depth", str(depth), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "4 shot(s)" in result.output and "suggestions:" in result.output
    for name in ("script.png", "script.csv", "script.json", "summary.txt"):
        assert (out / name).stat().st_size > 0
    rows = list(csv.DictReader(open(out / "script.csv", encoding="utf-8")))
    doc = json.loads((out / "script.json").read_text())
    frames, width = engine_frames(src, depth)
    assert len(rows) == len(frames) == len(doc["frames"]) == N
    pct = 100.0 / width
    for row, item, js in zip(rows, frames, doc["frames"], strict=True):
        d = item.disparity
        mapping = item.state["mapping"]["last"]
        far, near = np.percentile(d[::4, ::4], [2, 98])
        assert int(row["index"]) == item.index == js["index"]
        assert int(row["shot"]) == item.state["shots"]["shot"]
        assert abs(float(row["near_after_pct"]) - near * pct) < 1e-6 and abs(float(row["far_after_pct"]) - far * pct) < 1e-6
        assert abs(float(row["gain"]) - mapping["gain"]) < 1e-9
        plane = mapping["shift_px"] / mapping["gain"]
        assert abs(float(row["near_before_pct"]) - (mapping["s_high"] - plane) * pct) < 1e-6
        assert abs(float(row["window_left_pct"]) - window_widths(item.state)[0] * pct) < 1e-9
        assert abs(float(row["window_right_pct"]) - window_widths(item.state)[1] * pct) < 1e-9
        assert abs(float(row["edge_left_px"]) - max(0.0, float(d[:, 0].max()))) < 1e-5
        assert js["near_after_pct"] == float(row["near_after_pct"])
    shots = doc["shots"]
    assert [s["first_frame"] for s in shots] == [0, *CUTS]
    assert [s["frames"] for s in shots] == [30, 25, 25, 16]
    assert shots[1]["near_after_pct"] == max(float(r["near_after_pct"]) for r in rows[30:55])
    # the output never leaves the comfort limits, the robust range before the fit may
    assert all(s["near_after_pct"] <= 1.0 + 1e-6 and s["far_after_pct"] >= -2.0 - 1e-6 for s in shots)
    assert any(s["min_gain"] < 1 for s in shots) and "flatten" in (out / "summary.txt").read_text()


def test_analyze_refuses_a_missing_input(tmp_path):
    result = CliRunner().invoke(main, ["analyze", str(tmp_path / "nope.mp4"), "--depth", str(tmp_path / "d.mkv")])
    assert result.exit_code != 0 and "no such file" in result.output and "Traceback" not in result.output


def test_convert_report_writes_the_same_script_as_analyze(tmp_path):
    src, depth = shots_clip(tmp_path / "film", 40, (20,), audio=False)
    out = tmp_path / "film_3d.mkv"
    args = ["--depth", str(depth), "--no-progress", "--encoder-preset", "ultrafast"]
    result = CliRunner().invoke(main, ["convert", str(src), "-o", str(out), "--report", *args])
    assert result.exit_code == 0, result.output
    assert out.exists() and "depth script written" in result.output
    converted = list(csv.DictReader(open(tmp_path / "film_3d.script" / "script.csv", encoding="utf-8")))
    result = CliRunner().invoke(main, ["analyze", str(src), "-o", str(tmp_path / "a"), *args[:3]])
    assert result.exit_code == 0, result.output
    analysed = list(csv.DictReader(open(tmp_path / "a" / "script.csv", encoding="utf-8")))
    assert converted == analysed and len(converted) == 40


def test_the_template_lists_every_shot_and_is_a_no_op(tmp_path):
    from media import decoded_frames

    from mono2stereo_conv.grading import load_shots

    src, depth = shots_clip(tmp_path / "film", 40, (14, 27), audio=False)
    args = ["--depth", str(depth), "--no-progress"]
    result = CliRunner().invoke(main, ["analyze", str(src), "-o", str(tmp_path / "s"), *args])
    assert result.exit_code == 0, result.output
    template = tmp_path / "s" / "shots.toml"
    text = template.read_text()
    assert "from 0.583 s (frame 14)" in text and "thumbs/shot_0003.jpg" in text
    assert [o.shot for o in load_shots(template).overrides] == [1, 2, 3]
    assert sorted(p.name for p in (tmp_path / "s" / "thumbs").iterdir()) == [f"shot_000{i}.jpg" for i in (1, 2, 3)]
    lossless = ["--crf", "0", "--encoder-preset", "ultrafast"]
    for name, extra in (("plain", []), ("templated", ["--shots", str(template)])):
        result = CliRunner().invoke(main, ["convert", str(src), "-o", str(tmp_path / f"{name}.mkv"), *args, *lossless,
                                           *extra])
        assert result.exit_code == 0, result.output
    a, b = decoded_frames(tmp_path / "plain.mkv"), decoded_frames(tmp_path / "templated.mkv")
    assert len(a) == 40 and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_analyze_of_a_folder_of_films_with_their_depth_folder(tmp_path):
    """`m2s analyze films/ --depth depths/`: one depth script per film, mirrored, each from its own depth file (the
    one `m2s convert --depth DIR` would use), the same numbers as analysing the film alone; a film without a depth
    file is one FAILED line naming where it was looked for, and the others are still analysed."""
    films, depths = tmp_path / "films", tmp_path / "depths"
    (films / "sub").mkdir(parents=True)
    (depths / "sub").mkdir(parents=True)
    a, a_depth = shots_clip(films / "a", 20, (9,), audio=False)
    b, b_depth = shots_clip(films / "sub" / "b", 16, (), audio=False)
    shots_clip(films / "c", 12, (), audio=False)[1].unlink()  # no depth for c
    a_depth.rename(depths / "a.depth.mkv")  # the name m2s depth writes
    b_depth.rename(depths / "sub" / "b_depth.mkv")  # another tool's convention
    out = tmp_path / "scripts"
    result = CliRunner().invoke(main, ["analyze", str(films), "-r", "--depth", str(depths), "-o", str(out)])
    assert result.exit_code == 1, result.output
    assert "2 of 3 file(s) converted, 1 failed" in result.output
    assert "c.mp4" in result.output and "no depth for it" in result.output
    alone = tmp_path / "alone"
    assert CliRunner().invoke(main, ["analyze", str(a), "--depth", str(depths / "a.depth.mkv"), "-o",
                                     str(alone)]).exit_code == 0
    assert (out / "a.script" / "script.csv").read_text() == (alone / "script.csv").read_text()
    rows = list(csv.DictReader(open(out / "sub" / "b.script" / "script.csv", encoding="utf-8")))
    assert len(rows) == 16 and not (out / "c.script").exists()
