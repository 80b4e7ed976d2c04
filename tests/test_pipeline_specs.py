"""pipelines/*.toml: every shipped spec is valid and reproduces its paper row's settings."""

from __future__ import annotations

from dataclasses import replace

import pytest

from mono2stereo_conv import weights
from mono2stereo_conv.errors import ConfigError
from mono2stereo_conv.models.merge import PAPER_FIXED_LAMBDAS
from mono2stereo_conv.models.stereovggt import NECK_ABLATIONS, NeckConfig, StereoVGGTConfig
from mono2stereo_conv.pipeline_spec import list_pipelines, load_pipeline, pipeline_dir

EXPECTED = {
    "stereovggt", "vggt-only", "vggt-dino", "moge-dino", "neck-1", "neck-2", "neck-3", "neck-4", "neck-5",
    *(f"lambda-{lv:.1f}-{lm:.1f}" for lv, lm in PAPER_FIXED_LAMBDAS),
    "no-mde-neck", *(f"alpha-{a}" for a in ("0.1", "0.3", "0.4", "0.5", "0.8", "1.0")),
}


def test_every_variant_is_shipped_inside_the_package():
    assert set(list_pipelines()) == EXPECTED
    assert (pipeline_dir() / "stereovggt.toml").is_file()  # importlib.resources, not the working directory


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_spec_is_valid(name):
    spec = load_pipeline(name)
    assert spec.name == name and spec.description and spec.paper
    assert spec.weights["vggt"] in weights.REGISTRY and spec.weights["moge"] in weights.REGISTRY
    config = spec.model_config()
    assert isinstance(config, StereoVGGTConfig)
    assert spec.architecture == {}  # the shipped specs describe the released checkpoints
    assert config.aggregator == StereoVGGTConfig().aggregator and config.depth_head == StereoVGGTConfig().depth_head
    assert "size" not in (pipeline_dir() / f"{name}.toml").read_text()  # no test switch in the shipped format


def test_lambda_rows_are_fixed_interpolations():
    for lv, lm in PAPER_FIXED_LAMBDAS:
        merge = load_pipeline(f"lambda-{lv:.1f}-{lm:.1f}").merge_config()
        assert merge.mode == "fixed" and merge.lambda_vggt == lv and merge.token()["lambda_mde"] == pytest.approx(lm)
    assert load_pipeline("stereovggt").merge_config().mode == "emwm"
    assert load_pipeline("vggt-dino").merge_config().lambda_vggt == 1.0
    moge = load_pipeline("moge-dino")
    assert moge.merge_config().lambda_vggt == 0.0
    assert moge.model_config().dino.num_register_tokens == 0  # exactly MoGe-2's encoder
    assert load_pipeline("stereovggt").model_config().dino.num_register_tokens == 4


def test_neck_rows_and_vggt_only():
    for number, neck in NECK_ABLATIONS.items():
        assert load_pipeline(f"neck-{number}").model_config().neck == neck
    assert load_pipeline("neck-2").model_config().focal_source == "fixed"
    plain = load_pipeline("vggt-only")
    assert plain.model_config().neck == NECK_ABLATIONS[1] and plain.merge_config().lambda_vggt == 1.0


def test_spec_from_a_path_with_explicit_dimensions(tmp_path):
    from tiny_specs import tiny_spec

    spec = load_pipeline(str(tiny_spec(tmp_path, "neck-2")))
    assert spec.name == "neck-2" and spec.architecture
    tiny = StereoVGGTConfig.tiny()
    config = spec.model_config()
    # the test file spells out StereoVGGTConfig.tiny(), and the pipeline's own tables still apply on top of it
    assert config == replace(tiny, neck=NECK_ABLATIONS[2], focal_source="fixed")
    assert load_pipeline(str(tiny_spec(tmp_path / "a", "stereovggt"))).model_config() == tiny
    text = tiny_spec(tmp_path / "b", "stereovggt").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[architecture.camera_head]", "[architecture.camera_head]\nwings = 2"))
    with pytest.raises(ConfigError, match="wings"):
        load_pipeline(str(bad))
    bad.write_text(text.replace("\n[architecture]\n", "\n[architecture]\nneck = 1\n"))
    with pytest.raises(ConfigError, match=r"\[architecture\] key"):
        load_pipeline(str(bad))


def test_new_ablation_rows():
    row = load_pipeline("no-mde-neck").model_config()
    assert row.neck == NeckConfig(mde_neck=False, frame_attention=True, global_attention=False, alpha=-1.0)
    for alpha in (0.1, 0.3, 0.4, 0.5, 0.8, 1.0):
        neck = load_pipeline(f"alpha-{alpha:.1f}").model_config().neck
        assert neck == replace(NECK_ABLATIONS[5], alpha=alpha)
    assert load_pipeline("vggt-only").model_config().input_rule == "vggt-crop"
    assert load_pipeline("stereovggt").model_config().input_rule == "tokens"


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (('[neck]', '[neck]\nbogus = 1'), "bogus"),
        (('encoder = "dinov2_vitl14_reg"', 'encoder = "vit_huge"'), "components.encoder"),
        (('vggt = "vggt-1b"', 'vggt = "no-such-key"'), "registry"),
        (('mode = "emwm"', 'mode = "fixed"'), "lambda_vggt"),
        (('name = "stereovggt"', 'name = "stereovggt"\ncolour = "red"'), "colour"),
        (('\nalpha = 0.2', '\nalpha = "big"'), "alpha"),  # the [neck] line (the paper line names it too)
    ],
)
def test_invalid_specs_are_rejected(tmp_path, edit, message):
    text = (pipeline_dir() / "stereovggt.toml").read_text()
    assert edit[0] in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(edit[0], edit[1], 1).replace('name = "stereovggt"', 'name = "bad"', 1))
    with pytest.raises(ConfigError, match=message):
        load_pipeline(str(path))


def test_unknown_name_lists_the_shipped_ones():
    with pytest.raises(ConfigError, match="neck-5"):
        load_pipeline("no-such-pipeline")


def _number(text: str) -> float:
    return float(text)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_paper_line_states_the_specs_values(name):
    """Every value the ``paper`` line names is the spec's: alpha, the fixed lambdas, the neck-ablation row's
    branches, EMWM, and a claim to be the default (of the pipeline, or of alpha)."""
    import re

    from mono2stereo_conv.config import DepthConfig

    spec = load_pipeline(name)
    paper, neck, merge = spec.paper, spec.model_config().neck, spec.merge_config()
    checked = 0
    for value in re.findall(r"alpha = (-?\d+(?:\.\d+)?)", paper):
        assert neck.alpha == _number(value), paper
        checked += 1
    for lv, lm in re.findall(r"row (\d\.\d)/(\d\.\d)", paper) + re.findall(r"lambda = \((\d), (\d)\)", paper):
        assert merge.mode == "fixed" and merge.lambda_vggt == _number(lv), paper
        assert merge.token()["lambda_mde"] == pytest.approx(_number(lm)), paper
        checked += 1
    for number, branches in re.findall(r"neck-abl No\.(\d) \(([^)]*)\)", paper):
        parts = {part.strip() for part in branches.split(",")}
        attention = next((p for p in parts if p in ("GA + FA", "GA", "FA")), "")
        assert neck.mde_neck == ("MDE neck" in parts), paper
        assert (neck.global_attention, neck.frame_attention) == ("GA" in attention, "FA" in attention), paper
        assert neck == NECK_ABLATIONS[int(number)], paper
        checked += 1
    if re.search(r"\bneck No\.(\d)", paper):
        assert neck == NECK_ABLATIONS[int(re.search(r"\bneck No\.(\d)", paper).group(1))], paper
        checked += 1
    if "w/o MDE Neck" in paper:
        assert not neck.mde_neck
    if "EMWM" in paper:
        assert merge.mode == "emwm", paper
    if "(the default)" in paper:  # this is the default pipeline
        assert name == DepthConfig().pipeline, paper
    for value in re.findall(r"default alpha \((-?\d+(?:\.\d+)?)\)", paper):
        assert load_pipeline(DepthConfig().pipeline).model_config().neck.alpha == _number(value), paper
        assert "is the default" not in paper
    assert checked, f"{name}: the paper line names no value to check: {paper!r}"


def test_specs_inherit_and_state_only_their_difference():
    """Every shipped variant names a base and restates none of its base's values."""
    import tomllib

    for name in sorted(EXPECTED - {"stereovggt"}):
        own = tomllib.loads((pipeline_dir() / f"{name}.toml").read_text())
        base = load_pipeline(own["base"])
        for table, values in own.items():
            if isinstance(values, dict):
                inherited = getattr(base, table)
                same = [k for k, v in values.items() if k in inherited and inherited[k] == v]
                assert not same, f"{name} [{table}] restates {same} of {own['base']}"


def test_base_by_path_chains_and_errors(tmp_path):
    (tmp_path / "parent.toml").write_text('name = "parent"\ndescription = "p"\nbase = "neck-3"\n[neck]\nalpha = 0.7\n')
    (tmp_path / "child.toml").write_text('name = "child"\nbase = "parent.toml"\npaper = "mine"\n[merge]\nmode = "fixed"\n'
                                         'lambda_vggt = 0.5\n')
    child = load_pipeline(str(tmp_path / "child.toml"))
    assert child.neck_config() == replace(NECK_ABLATIONS[3], alpha=0.7)  # neck-3 under the parent's alpha
    assert child.merge_config().lambda_vggt == 0.5 and child.weights == load_pipeline("stereovggt").weights
    assert child.paper == "mine" and child.description == ""  # name, description, paper are never inherited
    (tmp_path / "loop.toml").write_text('name = "loop"\nbase = "loop.toml"\n')
    with pytest.raises(ConfigError, match="cycle"):
        load_pipeline(str(tmp_path / "loop.toml"))
    (tmp_path / "orphan.toml").write_text('name = "orphan"\nbase = "no-such-spec"\n')
    with pytest.raises(ConfigError, match="unknown pipeline 'no-such-spec'"):
        load_pipeline(str(tmp_path / "orphan.toml"))


@pytest.mark.parametrize("role", ["mde", "aggregator", "depth_head"])
def test_component_roles_with_one_possible_value_are_gone(tmp_path, role):
    path = tmp_path / "old.toml"
    path.write_text(f'name = "old"\nbase = "stereovggt"\n[components]\n{role} = "x"\n')
    with pytest.raises(ConfigError, match=f"unknown component '{role}'"):
        load_pipeline(str(path))
