"""A bug met by a command is one line, not a traceback (``m2s -v`` logs the traceback), and it costs one file of
a batch, not the batch."""

from __future__ import annotations

import logging

from click.testing import CliRunner

from mono2stereo_conv import engine
from mono2stereo_conv.depth import export as depth_export
from mono2stereo_conv.cli import main

from media import depth_ramp, make_depth_video, make_video


def _bug(*_args, **_kwargs):
    raise ZeroDivisionError("Fraction(0, 0)")


def test_an_unexpected_error_is_one_line_and_its_traceback_is_logged(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(depth_export, "write_depth_video", _bug)
    caplog.set_level(logging.DEBUG, logger="mono2stereo_conv")
    r = CliRunner().invoke(main, ["depth", str(tmp_path / "in.mp4"), "-o", str(tmp_path / "d.mkv")])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert r.output.strip().splitlines() == [r.output.strip()]  # one line
    assert r.output.startswith("Error: unexpected ZeroDivisionError: Fraction(0, 0)") and "m2s -v" in r.output
    assert any(rec.exc_info and rec.exc_info[0] is ZeroDivisionError for rec in caplog.records)


def test_an_unexpected_error_fails_its_file_not_the_batch(tmp_path, monkeypatch):
    films = tmp_path / "films"
    films.mkdir()
    for name in ("a.mp4", "b.mp4"):
        make_video(films / name, n_frames=4, width=32, height=32, audio=False)
    make_depth_video(tmp_path / "d.mkv", depth_ramp(32, 32, 4))
    real = engine.convert_file
    monkeypatch.setattr(engine, "convert_file", lambda src, *a, **k: _bug() if src.name == "a.mp4" else
                        real(src, *a, **k))
    r = CliRunner().invoke(main, ["convert", str(films), "-o", str(tmp_path / "3d"),
                                  "--depth", str(tmp_path / "d.mkv")])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "FAILED  " + str(films / "a.mp4") + " : unexpected ZeroDivisionError" in r.output
    assert (tmp_path / "3d" / "b_LRF_Full_SBS.mkv").exists() and "1 of 2 file(s) converted, 1 failed" in r.output
