"""The missing-weights error of `m2s convert` with its defaults: a short block read at a glance, every fact kept."""

from __future__ import annotations

import pickle

from click.testing import CliRunner

from mono2stereo_conv import weights
from mono2stereo_conv.cli import main

from media import make_video


def test_missing_weights_is_a_short_table_with_the_command_the_folder_and_the_alternative(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setenv("M2S_WEIGHTS_DIR", str(tmp_path / "w"))
    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    make_video(tmp_path / "in.mp4", n_frames=3, width=32, height=32, audio=False)
    r = CliRunner().invoke(main, ["convert", str(tmp_path / "in.mp4"), "-o", str(tmp_path / "out.mkv")])
    assert r.exit_code == 2, r.output
    lines = r.output.rstrip("\n").splitlines()
    assert len(lines) <= 14 and max(map(len, lines)) <= 150, r.output  # no line of 1,900 characters
    vggt, moge = weights.REGISTRY["vggt-1b"], weights.REGISTRY["moge-2-vitl-normal"]
    assert lines[0] == "Error: the stereovggt depth source (pipeline 'stereovggt') cannot find its weights:"
    assert lines[1].startswith("Why: ") and "HF_HUB_OFFLINE" in lines[1]
    header = next(i for i, line in enumerate(lines) if line.split() == ["checkpoint", "file", "size", "licence"])
    for line, entry, size in zip(lines[header + 1:header + 3], (vggt, moge), ("unknown", "1.32GB"), strict=True):
        # one row per checkpoint: key, file @ revision, size, licence, in the header's columns
        assert line.split()[:4] == [entry.key, f"{entry.repo_id}/{entry.filename}", "@", entry.revision[:12]]
        assert line.index(size) == lines[header].index("size") and line.endswith(entry.license)
    fetch = [line for line in lines if line.startswith("Fetch")]
    assert len(fetch) == 1 and fetch[0].endswith(": m2s weights download vggt-1b moge-2-vitl-normal")
    assert "--weights-dir" in r.output and "M2S_WEIGHTS_DIR" in r.output
    for entry in (vggt, moge):
        assert f"  {entry.url}" in lines and f"    -> {tmp_path / 'w'}/{entry.repo_id}/{entry.filename}" in lines
    assert lines[-1].startswith("Or, without these files") and "--depth PATH" in lines[-1]


def test_a_missing_checkpoint_error_survives_pickling(tmp_path):
    # a cluster worker's error reaches the driver pickled
    error = weights.MissingWeights(weights.REGISTRY["vggt-1b"], tmp_path, "not here", "main", hub_failed=True)
    back = pickle.loads(pickle.dumps(error))
    assert str(back) == str(error) and back.entry == error.entry and back.hub_failed
