"""Pipeline specs: one declarative TOML file per paper variant of the StereoVGGT depth source.

The shipped specs live in ``pipelines/*.toml`` (inside the package as ``mono2stereo_conv/pipelines``, read with
``importlib.resources``); ``DepthConfig.pipeline`` names one (``m2s convert --depth-source stereovggt`` plus
``[depth] pipeline = "<name>"`` in a preset or ``--pipeline <name>``), or gives the path of a ``.toml`` file.

Format (every table optional except ``[weights]``, which a spec may inherit; unknown keys are errors)::

    name = "stereovggt"                       # must equal the file name
    description = "..."
    paper = "Tab. neck-abl No.5 (MDE neck, FA, alpha = 0.2)"   # checked against the values (test_pipeline_specs)
    base = "stereovggt"                       # optional: inherit every table of this spec (a shipped name, or a
                                              #   .toml path relative to this file) and state only the difference

    [components]                              # what is assembled (validated names)
    encoder = "dinov2_vitl14_reg"             # merged DINO architecture: dinov2_vitl14_reg (VGGT's, 4 registers,
                                              #   antialiased size-based pos-embed resampling) | dinov2_vitl14 (MoGe's)
    camera = "vggt_camera_head"               # vggt_camera_head | fixed_fov

    [weights]                                 # keys of mono2stereo_conv.weights.REGISTRY
    vggt = "vggt-1b"
    moge = "moge-2-vitl-normal"

    [merge]                                   # models.merge.MergeConfig fields
    mode = "emwm"                             # or "fixed" with lambda_vggt = 0.2

    [neck]                                    # models.stereovggt.NeckConfig fields
    mde_neck = true
    frame_attention = true
    global_attention = false
    alpha = 0.2
    aa_input = "moge_features"

    [model]
    fixed_fov_x_deg = 60.0                    # used when camera = "fixed_fov"
    fov_clamp_deg = [10.0, 150.0]
    input_rule = "tokens"                     # tokens (MoGe-2 token budget) | vggt-crop | vggt-pad (VGGT's own 518 px)

    [architecture]                            # optional: other dimensions than the released ViT-L checkpoints;
    dino = { embed_dim = 384, depth = 12 }    #   nested tables override StereoVGGTConfig fields (dino, moge,
                                              #   aggregator, depth_head, camera_head, dino_layers)

The shipped specs leave ``[architecture]`` out: they describe the released checkpoints. A spec for other
checkpoints (a smaller encoder, or the small files of the test suite) states every dimension that differs.
With ``base``, tables merge key by key (nested tables too); ``name``, ``description`` and ``paper`` are the spec's
own. Files are read by :func:`mono2stereo_conv.config.read_toml` and tables applied by
:func:`mono2stereo_conv.config.merge`, as presets are.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .config import merge, read_toml
from .errors import ConfigError

__all__ = ["COMPONENTS", "PipelineSpec", "list_pipelines", "load_pipeline", "pipeline_dir"]

#: Allowed component names.
COMPONENTS: dict[str, tuple[str, ...]] = {
    "encoder": ("dinov2_vitl14_reg", "dinov2_vitl14"),
    "camera": ("vggt_camera_head", "fixed_fov"),
}
_DEFAULT_COMPONENTS = {"encoder": "dinov2_vitl14_reg", "camera": "vggt_camera_head"}
_OWN_KEYS = ("name", "description", "paper")  # never inherited from a base
_TABLES = ("components", "weights", "merge", "neck", "model", "architecture")
_TOP_KEYS = {*_OWN_KEYS, "base", *_TABLES}
_MAX_BASES = 8  # a longer chain of bases is a cycle
_WEIGHT_ROLES = ("vggt", "moge")
_MODEL_KEYS = {"fixed_fov_x_deg", "fov_clamp_deg", "input_rule"}
#: ``[architecture]`` may set these StereoVGGTConfig fields (the rest come from the pipeline's own tables).
_ARCHITECTURE_KEYS = {"dino", "dino_layers", "moge", "aggregator", "depth_head", "camera_head"}


def pipeline_dir():
    """The folder of the shipped specs."""
    from .config import data_dir

    return data_dir("pipelines")


@dataclass(frozen=True)
class PipelineSpec:
    """A validated pipeline spec (see the module docstring for the file format).

    Attributes:
        name: spec name (file stem).
        description: one line for ``m2s`` listings.
        paper: which table row(s) of the paper it reproduces.
        components: the assembled parts (validated against :data:`COMPONENTS`).
        weights: {"vggt": registry key, "moge": registry key}.
        merge: raw ``[merge]`` table (``MergeConfig`` fields).
        neck: raw ``[neck]`` table (``NeckConfig`` fields).
        model: raw ``[model]`` table.
        architecture: raw ``[architecture]`` table (empty: the released checkpoints' dimensions).
        source: where it was read from.
    """

    name: str
    description: str = ""
    paper: str = ""
    components: dict[str, str] = field(default_factory=lambda: dict(_DEFAULT_COMPONENTS))
    weights: dict[str, str] = field(default_factory=dict)
    merge: dict[str, Any] = field(default_factory=dict)
    neck: dict[str, Any] = field(default_factory=dict)
    model: dict[str, Any] = field(default_factory=dict)
    architecture: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    # ---- derived objects -----------------------------------------------------------------------------------------
    def merge_config(self):
        """The :class:`~mono2stereo_conv.models.merge.MergeConfig` of this spec."""
        from .models.merge import MergeConfig

        data = dict(self.merge)
        if "start" in data:
            data["start"] = tuple(data["start"])
        try:
            return MergeConfig(**data)
        except TypeError as exc:
            raise ConfigError(f"pipeline {self.name!r} [merge]: {exc}") from None

    def neck_config(self):
        """The :class:`~mono2stereo_conv.models.stereovggt.NeckConfig` of this spec."""
        from .models.stereovggt import NeckConfig

        try:
            return NeckConfig(**self.neck)
        except TypeError as exc:
            raise ConfigError(f"pipeline {self.name!r} [neck]: {exc}") from None

    def model_config(self, base=None):
        """The :class:`~mono2stereo_conv.models.stereovggt.StereoVGGTConfig` of this spec.

        Args:
            base: the architecture to start from; default: the released checkpoints' (``StereoVGGTConfig()``)
                with the spec's ``[architecture]`` overrides.
        """
        from .models.dinov2 import DinoV2Config
        from .models.stereovggt import StereoVGGTConfig

        if base is None:
            base = merge(StereoVGGTConfig(), self.architecture, origin=f"pipeline {self.name!r} [architecture]")
        if self.components["encoder"] == "dinov2_vitl14":
            moge_like = DinoV2Config.vitl14()
            dino = replace(base.dino, num_register_tokens=0, interpolate_antialias=moge_like.interpolate_antialias,
                           interpolate_offset=moge_like.interpolate_offset)
        else:
            reg = DinoV2Config.vitl14_reg()
            dino = replace(base.dino, num_register_tokens=reg.num_register_tokens,
                           interpolate_antialias=reg.interpolate_antialias, interpolate_offset=reg.interpolate_offset)
        changes: dict[str, Any] = {
            "dino": dino,
            "neck": self.neck_config(),
            "focal_source": "fixed" if self.components["camera"] == "fixed_fov" else "camera_head",
        }
        if "fixed_fov_x_deg" in self.model:
            changes["fixed_fov_x_deg"] = float(self.model["fixed_fov_x_deg"])
        if "fov_clamp_deg" in self.model:
            changes["fov_clamp_deg"] = tuple(self.model["fov_clamp_deg"])
        if "input_rule" in self.model:
            changes["input_rule"] = str(self.model["input_rule"])
        return replace(base, **changes)

    def to_dict(self) -> dict[str, Any]:
        """A plain dict (for reports and ``config.json`` files)."""
        return dataclasses.asdict(self)


def _merge_tables(base: dict[str, Any], child: dict[str, Any]) -> dict[str, Any]:
    """``base`` updated key by key with ``child``; nested tables merge the same way."""
    out = dict(base)
    for key, value in child.items():
        out[key] = _merge_tables(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) \
            else value
    return out


def _inherit(data: dict[str, Any], origin: str, folder: Path | None, depth: int = 0) -> dict[str, Any]:
    """The spec's table with its ``base`` chain resolved: the base's tables, then the spec's own on top."""
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{origin}: `base` must be the name of a shipped pipeline or the path of a .toml file")
    if depth >= _MAX_BASES:
        raise ConfigError(f"{origin}: `base` chain longer than {_MAX_BASES} (a cycle?)")
    where = Path(base) if folder is None or Path(base).is_absolute() else folder / base
    parent, parent_origin, _ = read_toml("pipelines", str(where) if base.endswith(".toml") else base)
    parent = _inherit(parent, parent_origin, where.parent if base.endswith(".toml") else None, depth + 1)
    tables = {key: value for key, value in parent.items() if key not in _OWN_KEYS}
    return _merge_tables(tables, data)


def _validate(data: dict[str, Any], origin: str, expected_name: str | None) -> PipelineSpec:
    from .weights import REGISTRY

    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ConfigError(f"{origin}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(_TOP_KEYS))})")
    name = data.get("name", expected_name)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{origin}: `name` must be a non-empty string")
    if expected_name is not None and name != expected_name:
        raise ConfigError(f"{origin}: `name` is {name!r} but the file is {expected_name!r}.toml")
    for table in _TABLES:
        if not isinstance(data.get(table, {}), dict):
            raise ConfigError(f"{origin}: [{table}] must be a table")
    components = dict(_DEFAULT_COMPONENTS) | dict(data.get("components", {}))
    for role, value in components.items():
        if role not in COMPONENTS:
            raise ConfigError(f"{origin}: unknown component {role!r} (known: {', '.join(COMPONENTS)})")
        if value not in COMPONENTS[role]:
            raise ConfigError(f"{origin}: components.{role} = {value!r}; allowed: {', '.join(COMPONENTS[role])}")
    weights = dict(data.get("weights", {}))
    missing = [r for r in _WEIGHT_ROLES if r not in weights]
    extra = sorted(set(weights) - set(_WEIGHT_ROLES))
    if missing or extra:
        raise ConfigError(f"{origin}: [weights] needs exactly {', '.join(_WEIGHT_ROLES)}; missing {missing}, "
                          f"unknown {extra}")
    for role, key in weights.items():
        if key not in REGISTRY:
            raise ConfigError(f"{origin}: weights.{role} = {key!r} is not a registry key (known: "
                              f"{', '.join(k for k in REGISTRY if k.startswith(role[:4]))})")
    model = dict(data.get("model", {}))
    unknown_model = sorted(set(model) - _MODEL_KEYS)
    if unknown_model:
        raise ConfigError(f"{origin}: unknown [model] key(s) {unknown_model} (known: {sorted(_MODEL_KEYS)})")
    architecture = dict(data.get("architecture", {}))
    unknown_arch = sorted(set(architecture) - _ARCHITECTURE_KEYS)
    if unknown_arch:
        raise ConfigError(f"{origin}: unknown [architecture] key(s) {unknown_arch} (known: "
                          f"{sorted(_ARCHITECTURE_KEYS)}; the neck and camera come from [neck] and [model])")
    spec = PipelineSpec(
        name=name,
        description=str(data.get("description", "")),
        paper=str(data.get("paper", "")),
        components=components,
        weights=weights,
        merge=dict(data.get("merge", {})),
        neck=dict(data.get("neck", {})),
        model=model,
        architecture=architecture,
        source=origin,
    )
    # build the derived configs once so that every field error surfaces at load time
    spec.merge_config()
    try:
        spec.model_config()
    except ConfigError as exc:
        raise ConfigError(f"{origin}: {exc}") from None
    except TypeError as exc:
        raise ConfigError(f"{origin}: {exc}") from None
    return spec


def list_pipelines() -> list[str]:
    """Names of the shipped specs."""
    return sorted(p.name[:-5] for p in pipeline_dir().iterdir() if p.name.endswith(".toml"))


def load_pipeline(name_or_path: str | Path) -> PipelineSpec:
    """Read and validate a spec by name (shipped) or by the path of a ``.toml`` file.

    Raises:
        ConfigError: unknown name (lists the shipped ones), invalid TOML, or an invalid field (named).
    """
    data, origin, expected = read_toml("pipelines", name_or_path)
    folder = Path(name_or_path).parent if expected is None else None
    return _validate(_inherit(data, origin, folder), origin, expected)
