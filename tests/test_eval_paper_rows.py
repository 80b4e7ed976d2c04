"""Every README invocation of a paper table row runs end to end, with small random checkpoints.

Each shipped spec named by an invocation is replaced by a copy with the test checkpoints' dimensions
(:func:`tiny_specs.tiny_spec`); the weights come from a weights folder laid out as for ``--weights-dir``; the
production path (spec, weights resolution, EMWM merge, model, evaluation) is otherwise unchanged.
"""

from __future__ import annotations

import json
import math
import shlex

import pytest
from click.testing import CliRunner
from paper_invocations import PAPER_INVOCATIONS
from test_eval_datasets import WRITERS
from tiny_specs import tiny_spec, write_tiny_weights

from mono2stereo_conv.cli.eval import eval_group
from mono2stereo_conv.pipeline_spec import list_pipelines


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    root = tmp_path_factory.mktemp("paper")
    weights = write_tiny_weights(root / "weights", moge_noise=0.05)
    dataset = WRITERS["folder"](root / "dataset")  # left/right/disparity and a calibration
    return weights, dataset, root / "specs"


@pytest.mark.parametrize(("row", "command"), PAPER_INVOCATIONS, ids=[row for row, _ in PAPER_INVOCATIONS])
def test_paper_row_invocation_runs(tiny_world, row, command, tmp_path, monkeypatch):
    weights, dataset, specs = tiny_world
    monkeypatch.setenv("M2S_SKIP_VERIFY", "1")  # the small files do not have the released sizes
    monkeypatch.setenv("M2S_CACHE_DIR", str(specs.parent / "cache"))
    monkeypatch.setenv("M2S_WEIGHTS_DIR", str(weights))  # as a user with offline copies
    words = shlex.split(command)
    assert words[:2] == ["m2s", "eval"]
    args, names = [], []
    for index, word in enumerate(words[2:]):
        if word == "DATASET":
            word = str(dataset)
        elif index and words[2 + index - 1] == "--pipeline":
            assert word in list_pipelines(), f"{row}: {word} is not a shipped spec"
            names.append(word)
            word = str(tiny_spec(specs, word))
        args.append(word)
    out = tmp_path / "r.json"
    result = CliRunner().invoke(eval_group, [*args, "--num-tokens", "64", "--json", str(out)])
    assert result.exit_code == 0, f"{row}\n{result.output}\n{result.exception!r}"
    methods = json.loads(out.read_text())["methods"]
    assert [m["method"] for m in methods] == names
    task = words[2]
    wanted = {"disparity": "epe", "fov": "fov_y_error_mean_deg", "structure": "pca_ssim", "conversion": "rmse"}[task]
    values = [m["summary"][wanted] for m in methods]
    low, high = {"disparity": (0, math.inf), "fov": (0, 180), "structure": (-1, 1), "conversion": (0, 255)}[task]
    assert all(isinstance(v, float) and math.isfinite(v) and low <= v <= high for v in values), values
