"""Loading the Mono2Stereo generator's parts: the 12-channel SD2 UNet, the frozen SD2 VAE, the DDIM scheduler and the
empty-prompt text embedding.

Every file is read unchanged and loaded strictly (:func:`mono2stereo_conv.models.loading.load_strict`):

- ``mono2stereo.ckpt`` (``Two-hot/Mono2Stereo``): a ``torch.save`` of a bare diffusers ``UNet2DConditionModel`` state
  dict, of ``{"state_dict": ...}``, or of what the release's training code writes: its ``utils.save_model`` saves
  ``{"model", "optimizer", "epoch", "scaler", "args": argparse.Namespace[, "model_ema"]}`` and its ``test.load_model``
  also reads a ``"best_mse"`` entry, a numpy scalar in files written under numpy 1 (pickled as
  ``numpy.core.multiarray.scalar``). Keys may carry a ``module.`` prefix (DataParallel), stripped as the release
  does. The file is read with ``weights_only=True`` and the explicit allow-list :func:`mono2stereo_safe_globals`
  (those numpy globals, under their numpy-1 and numpy-2 paths, and ``argparse.Namespace``); anything else is refused,
  never unpickled. The UNet is the SD2 768-v configuration with ``conv_in`` widened to 12 input channels: latent of
  the left image, latent of the warped view, noisy right latent, in this order.
- the SD2 VAE (``AutoencoderKL``), config.json + ``diffusion_pytorch_model.safetensors`` (or ``.bin``); older diffusers
  attention key names (``query``/``key``/``value``/``proj_attn``) are renamed to the current ones.
- the SD2 DDIM scheduler config (v-prediction).
- the empty-prompt embedding: the SD2 CLIP text encoder applied to the empty prompt, which the CLIP tokenizer turns
  into ``[<|startoftext|>, <|endoftext|>]`` (no padding, as the release's ``encode_empty_text``), so the embedding is
  (1, 2, 1024). It is computed once and cached as a safetensors file keyed by the text-encoder file's SHA-256.

Nothing here runs at import time; the caller owns device and dtype.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from ..errors import WeightsError
from ..models.loading import SafeGlobal, load_strict, torch_load
from ..util import file_sha256
from ..weights import cache_root

#: Latent scale of the SD2 VAE, hard-coded by the release (``rgb_latent_scale_factor``).
LATENT_SCALE = 0.18215
#: Input channels of the Mono2Stereo UNet's conv_in: left latent, warped latent, noisy right latent (4 each).
UNET_IN_CHANNELS = 12

#: The SD2 768-v UNet configuration shipped in the release (``checkpoint/stable-diffusion-2/unet/config.json``),
#: with ``in_channels`` already widened to 12. Used where no config file is at hand (FLOP counting on the meta device).
SD2_UNET_CONFIG: dict[str, Any] = {
    "act_fn": "silu",
    "attention_head_dim": [5, 10, 20, 20],
    "block_out_channels": [320, 640, 1280, 1280],
    "center_input_sample": False,
    "cross_attention_dim": 1024,
    "down_block_types": ["CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "DownBlock2D"],
    "downsample_padding": 1,
    "dual_cross_attention": False,
    "flip_sin_to_cos": True,
    "freq_shift": 0,
    "in_channels": UNET_IN_CHANNELS,
    "layers_per_block": 2,
    "mid_block_scale_factor": 1,
    "norm_eps": 1e-05,
    "norm_num_groups": 32,
    "out_channels": 4,
    "sample_size": 96,
    "up_block_types": ["UpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D"],
    "use_linear_projection": True,
}

#: The SD2 VAE configuration (``stabilityai/stable-diffusion-2`` ``vae/config.json``).
SD2_VAE_CONFIG: dict[str, Any] = {
    "act_fn": "silu",
    "block_out_channels": [128, 256, 512, 512],
    "down_block_types": ["DownEncoderBlock2D"] * 4,
    "in_channels": 3,
    "latent_channels": 4,
    "layers_per_block": 2,
    "norm_num_groups": 32,
    "out_channels": 3,
    "sample_size": 768,
    "up_block_types": ["UpDecoderBlock2D"] * 4,
}

_CKPT_HINT = (
    "mono2stereo.ckpt must be the Two-hot/Mono2Stereo UNet checkpoint (get it with `m2s weights download "
    "mono2stereo-unet` on a machine with network access, or pass --weights-dir pointing to a folder that holds it)"
)


def _read_json(path: str | os.PathLike) -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except OSError as exc:
        raise WeightsError(f"cannot read config file {path}: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise WeightsError(f"config file {path} is not valid JSON ({exc}); re-download it") from exc


def _clean_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """Drop the ``_class_name``/``_diffusers_version``/``_name_or_path`` bookkeeping entries of a config.json."""
    return {k: v for k, v in config.items() if not k.startswith("_")}


def unet_config_for_mono2stereo(unet_config: Mapping[str, Any] | str | os.PathLike) -> dict[str, Any]:
    """The SD2 UNet config (a dict or a config.json path) with ``in_channels`` set to 12 as the release does."""
    config = _clean_config(unet_config if isinstance(unet_config, Mapping) else _read_json(unet_config))
    config["in_channels"] = UNET_IN_CHANNELS
    return config


def _uninitialised(model_class, config: Mapping[str, Any]):
    """Build a diffusers model without spending time on random initialisation (every tensor is loaded next).

    The model is built on the meta device and given empty CPU storage; this is only done for models without
    buffers, so that :func:`load_strict`, which checks every key, fills every tensor.
    """
    with torch.device("meta"):
        model = model_class.from_config(config)
    if any(True for _ in model.buffers()):
        return model_class.from_config(config)
    return model.to_empty(device="cpu")


#: numpy dtypes whose instances a pickled numpy scalar or dtype may carry (the class is needed to rebuild the dtype).
_NUMPY_DTYPE_NAMES = ("bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64", "float16",
                      "float32", "float64")


def mono2stereo_safe_globals() -> list[SafeGlobal]:
    """The allow-list for the Mono2Stereo release's checkpoint files, and nothing more.

    * ``argparse.Namespace``: the ``args`` entry of ``utils.save_model`` (rebuilt as a plain namespace; the
      unpickler sets its attributes, it runs no code of the file);
    * ``numpy.dtype`` and the dtype classes of :data:`_NUMPY_DTYPE_NAMES`, and the numpy scalar constructor under
      both of its paths: ``numpy.core.multiarray.scalar`` (numpy 1, as the release's torch 2.1 / numpy 1 training
      wrote it) and ``numpy._core.multiarray.scalar`` (numpy 2). Under numpy 2 the numpy-1 name is registered as an
      alias of the same function (torch resolves allow-listed globals by the path the file names).
    """
    import argparse

    import numpy as np

    core = getattr(np, "_core", None) or np.core  # numpy 2 | numpy 1
    scalar = core.multiarray.scalar
    entries: list[SafeGlobal] = [argparse.Namespace, np.dtype]
    entries += list(dict.fromkeys(type(np.dtype(name)) for name in _NUMPY_DTYPE_NAMES))
    entries += [(scalar, "numpy.core.multiarray.scalar"), (scalar, "numpy._core.multiarray.scalar")]
    return entries


def read_mono2stereo_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Read ``mono2stereo.ckpt`` into a plain UNet state dict (``model``/``state_dict`` unwrapped, ``module.`` stripped).

    Raises:
        WeightsError: the file is missing, unreadable, references a global outside
            :func:`mono2stereo_safe_globals`, or holds no tensor state dict.
    """
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"Mono2Stereo UNet checkpoint not found: {path}; {_CKPT_HINT}")
    obj = torch_load(path, what="Mono2Stereo UNet checkpoint", safe_globals=mono2stereo_safe_globals(),
                     hint=_CKPT_HINT)
    if isinstance(obj, Mapping):
        for wrapper in ("model", "state_dict"):
            if wrapper in obj and isinstance(obj[wrapper], Mapping):
                obj = obj[wrapper]
                break
    if not isinstance(obj, Mapping) or not obj or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise WeightsError(
            f"{path} holds no UNet state dict (expected a dict of tensors, {{'model': ...}} or "
            f"{{'state_dict': ...}}); {_CKPT_HINT}"
        )
    return {(k.removeprefix("module.")): v for k, v in obj.items()}


def load_mono2stereo_unet(
    path: str | os.PathLike,
    unet_config: Mapping[str, Any] | str | os.PathLike,
):
    """Build the 12-channel SD2 UNet and load ``mono2stereo.ckpt`` into it strictly.

    Args:
        path: the release's ``mono2stereo.ckpt`` (any of the layouts of :func:`read_mono2stereo_state_dict`).
        unet_config: the SD2 UNet ``config.json`` (path) or its dict; ``in_channels`` is set to 12.

    Returns:
        ``diffusers.UNet2DConditionModel`` in eval mode, float32, on CPU, gradients off.

    The release file (~10 GB: UNet plus Adam state) is memory-mapped, so only the UNet tensors are read.

    Raises:
        CheckpointMismatchError: missing/unexpected/misshaped keys (e.g. a 4-channel ``conv_in.weight``), named.
        WeightsError: unreadable file.
    """
    from diffusers import UNet2DConditionModel

    state_dict = read_mono2stereo_state_dict(path)
    unet = _uninitialised(UNet2DConditionModel, unet_config_for_mono2stereo(unet_config))
    hint = _CKPT_HINT
    conv_in = state_dict.get("conv_in.weight")
    if conv_in is not None and conv_in.ndim == 4 and conv_in.shape[1] != UNET_IN_CHANNELS:
        hint = (
            f"conv_in.weight has {conv_in.shape[1]} input channels, the Mono2Stereo UNet has {UNET_IN_CHANNELS} "
            f"(left, warped, noisy right latents): this is not mono2stereo.ckpt; {_CKPT_HINT}"
        )
    load_strict(unet, state_dict, what=f"Mono2Stereo UNet {path}", hint=hint)
    return unet.eval().requires_grad_(False)


_DEPRECATED_ATTENTION = {"query": "to_q", "key": "to_k", "value": "to_v", "proj_attn": "to_out.0"}
_DEPRECATED_ATTENTION_RE = re.compile(r"^(.*\.attentions\.\d+)\.(query|key|value|proj_attn)\.(weight|bias)$")


def remap_vae_keys(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename the diffusers <0.14 VAE attention keys (``query/key/value/proj_attn``) to ``to_q/to_k/to_v/to_out.0``.

    Other keys pass through unchanged. Pure function on the key names; shapes are the same in both namings.
    """
    out: dict[str, torch.Tensor] = {}
    for key, value in state_dict.items():
        match = _DEPRECATED_ATTENTION_RE.match(key)
        if match:
            key = f"{match[1]}.{_DEPRECATED_ATTENTION[match[2]]}.{match[3]}"
        out[key] = value
    return out


def _read_tensor_file(path: Path) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise WeightsError(f"weights file not found: {path}")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            return load_file(str(path))
    except Exception as exc:
        raise WeightsError(f"cannot read weights file {path} ({type(exc).__name__}: {exc}); re-download it") from exc
    return torch_load(path, what="weights file", hint="re-download it")


def _weights_in_folder(folder: Path, stem: str) -> Path:
    for name in (f"{stem}.safetensors", f"{stem}.bin"):
        if (folder / name).is_file():
            return folder / name
    raise WeightsError(f"no {stem}.safetensors or {stem}.bin in {folder}")


def load_vae(config: Mapping[str, Any] | str | os.PathLike, weights: str | os.PathLike):
    """Build the SD2 ``AutoencoderKL`` from its config and load its weights strictly.

    Args:
        config: the VAE ``config.json`` (path) or its dict.
        weights: ``diffusion_pytorch_model.safetensors`` (or ``.bin``).

    Returns:
        ``diffusers.AutoencoderKL`` in eval mode, float32, CPU, gradients off.
    """
    from diffusers import AutoencoderKL

    vae = _uninitialised(AutoencoderKL, _clean_config(config if isinstance(config, Mapping) else _read_json(config)))
    load_strict(vae, remap_vae_keys(_read_tensor_file(Path(weights))), what=f"SD2 VAE {weights}")
    return vae.eval().requires_grad_(False)


def load_vae_folder(folder: str | os.PathLike):
    """:func:`load_vae` on a diffusers folder (``config.json`` + ``diffusion_pytorch_model.*``)."""
    folder = Path(folder)
    return load_vae(folder / "config.json", _weights_in_folder(folder, "diffusion_pytorch_model"))


def load_scheduler(config: Mapping[str, Any] | str | os.PathLike):
    """The DDIM scheduler from the SD2 scheduler config (a ``scheduler_config.json`` path, its folder, or a dict).

    Raises:
        WeightsError: the config does not use v-prediction (the Mono2Stereo UNet predicts v).
    """
    from diffusers import DDIMScheduler

    if not isinstance(config, Mapping):
        config = Path(config)
        config = _read_json(config / "scheduler_config.json" if config.is_dir() else config)
    config = _clean_config(config)
    if config.get("prediction_type") != "v_prediction":
        raise WeightsError(
            f"the scheduler config has prediction_type={config.get('prediction_type')!r}; the Mono2Stereo UNet is "
            "v-prediction: use the stabilityai/stable-diffusion-2 (768-v) scheduler config"
        )
    return DDIMScheduler.from_config(config)


# ---------------------------------------------------------------------------------------------- empty text embedding


def empty_prompt_token_ids(vocab: str | os.PathLike) -> list[int]:
    """Token ids of the empty prompt: ``[<|startoftext|>, <|endoftext|>]`` read from the CLIP ``vocab.json``.

    This is what ``CLIPTokenizer("", padding="do_not_pad")`` returns ([49406, 49407] for SD2's vocabulary), without
    needing the BPE merges.
    """
    table = _read_json(vocab)
    try:
        return [int(table["<|startoftext|>"]), int(table["<|endoftext|>"])]
    except KeyError as exc:
        raise WeightsError(f"{vocab} is not a CLIP vocab.json (no {exc.args[0]} token); re-download it") from exc


def remap_clip_text_keys(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Strip the ``text_model.`` prefix of checkpoint keys (transformers >= 5 has no ``text_model`` submodule)."""
    return {(k.removeprefix("text_model.")): v for k, v in state_dict.items()}


@torch.no_grad()
def compute_empty_text_embedding(
    text_encoder_config: str | os.PathLike,
    text_encoder_weights: str | os.PathLike,
    tokenizer_vocab: str | os.PathLike,
) -> torch.Tensor:
    """Run the SD2 CLIP text encoder on the empty prompt (CPU, float32).

    Returns:
        (1, 2, hidden) float32 tensor, the encoder's ``last_hidden_state`` (as the release's ``encode_empty_text``).
    """
    try:
        from transformers import CLIPTextConfig, CLIPTextModel
    except ImportError as exc:  # optional dependency
        raise WeightsError(
            "computing the empty-prompt embedding needs transformers: pip install 'mono2stereo-conv[text-encoder]', "
            "or pass a precomputed embedding file"
        ) from exc
    encoder = CLIPTextModel(CLIPTextConfig.from_json_file(str(text_encoder_config)))
    state_dict = remap_clip_text_keys(_read_tensor_file(Path(text_encoder_weights)))
    # older checkpoints persist the position_ids buffer, which current transformers recomputes
    load_strict(encoder, state_dict, what=f"SD2 text encoder {text_encoder_weights}",
                skip_prefixes=("embeddings.position_ids",))
    ids = torch.tensor([empty_prompt_token_ids(tokenizer_vocab)], dtype=torch.long)
    embedding = encoder.eval()(input_ids=ids).last_hidden_state.float().contiguous()
    del encoder
    return embedding


def _remembered_sha256(path: str | os.PathLike, cache: Path) -> str:
    """:func:`file_sha256`, remembered in ``cache/file-hashes.json`` by (resolved path, size, mtime) so that a
    1.4 GB text-encoder file outside the Hugging Face cache is hashed once, not on every run."""
    real = Path(path).resolve()
    stat = real.stat()
    stamp = f"{stat.st_size}:{stat.st_mtime_ns}"
    book = cache / "file-hashes.json"
    try:
        known = json.loads(book.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        known = {}
    entry = known.get(str(real))
    if isinstance(entry, dict) and entry.get("stamp") == stamp and isinstance(entry.get("sha256"), str):
        return entry["sha256"]
    digest = file_sha256(path)
    known[str(real)] = {"stamp": stamp, "sha256": digest}
    try:
        cache.mkdir(parents=True, exist_ok=True)
        tmp = book.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(known, indent=1), encoding="utf-8")
        os.replace(tmp, book)
    except OSError:
        pass  # a read-only cache only costs the hash next time
    return digest


def load_empty_text_embedding(path: str | os.PathLike) -> torch.Tensor:
    """Read an embedding file written by :func:`cached_empty_text_embedding` (key ``empty_text_embedding``)."""
    from safetensors.torch import load_file

    try:
        tensor = load_file(str(path))["empty_text_embedding"]
    except Exception as exc:
        raise WeightsError(f"cannot read the empty-prompt embedding {path} ({exc}); delete it to recompute") from exc
    if tensor.ndim != 3 or tensor.shape[0] != 1:
        raise WeightsError(f"{path}: empty-prompt embedding must be (1, tokens, dim), got {tuple(tensor.shape)}")
    return tensor


def cached_empty_text_embedding(
    text_encoder_config: str | os.PathLike,
    text_encoder_weights: str | os.PathLike,
    tokenizer_vocab: str | os.PathLike,
    *,
    cache_dir: str | os.PathLike | None = None,
) -> torch.Tensor:
    """The empty-prompt embedding, computed once per text-encoder file and cached.

    The cache file is ``<cache_dir>/sd2-empty-text-embed-<sha256[:16] of the text-encoder weights>.safetensors``;
    later runs read it and never load the text encoder.
    """
    from safetensors.torch import save_file

    cache = Path(cache_dir) if cache_dir is not None else cache_root()
    target = cache / f"sd2-empty-text-embed-{_remembered_sha256(text_encoder_weights, cache)[:16]}.safetensors"
    if target.is_file():
        return load_empty_text_embedding(target)
    embedding = compute_empty_text_embedding(text_encoder_config, text_encoder_weights, tokenizer_vocab)
    cache.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(f".tmp{os.getpid()}")
    save_file({"empty_text_embedding": embedding}, str(tmp))
    os.replace(tmp, target)
    return embedding


# ------------------------------------------------------------------------------------------------------ components


@dataclass
class Mono2StereoComponents:
    """The four parts of the generator. Modules are plain diffusers objects; nothing is moved or cast here.

    Attributes:
        unet: ``UNet2DConditionModel`` with ``in_channels == 12``.
        vae: ``AutoencoderKL`` (frozen SD2 VAE).
        scheduler: ``DDIMScheduler`` with ``prediction_type == "v_prediction"``.
        text_embedding: (1, tokens, cross_attention_dim) empty-prompt embedding.
    """

    unet: Any
    vae: Any
    scheduler: Any
    text_embedding: torch.Tensor

    def __post_init__(self) -> None:
        if self.unet.config.in_channels != UNET_IN_CHANNELS:
            raise ValueError(f"unet must have in_channels={UNET_IN_CHANNELS}, got {self.unet.config.in_channels}")
        if self.scheduler.config.prediction_type != "v_prediction":
            raise ValueError(f"scheduler must be v_prediction, got {self.scheduler.config.prediction_type!r}")
        emb = self.text_embedding
        if emb.ndim != 3 or emb.shape[0] != 1 or emb.shape[-1] != self.unet.config.cross_attention_dim:
            raise ValueError(
                f"text_embedding must be (1, tokens, {self.unet.config.cross_attention_dim}), got {tuple(emb.shape)}"
            )
        if self.vae.config.latent_channels != 4:
            raise ValueError(f"vae must have 4 latent channels, got {self.vae.config.latent_channels}")


def load_components(
    *,
    unet_checkpoint: str | os.PathLike,
    unet_config: Mapping[str, Any] | str | os.PathLike,
    vae_config: Mapping[str, Any] | str | os.PathLike,
    vae_weights: str | os.PathLike,
    scheduler_config: Mapping[str, Any] | str | os.PathLike,
    text_embedding: torch.Tensor | str | os.PathLike,
) -> Mono2StereoComponents:
    """Load every part from explicit paths. ``text_embedding`` is a tensor or a file from
    :func:`cached_empty_text_embedding`."""
    if not isinstance(text_embedding, torch.Tensor):
        text_embedding = load_empty_text_embedding(text_embedding)
    return Mono2StereoComponents(
        unet=load_mono2stereo_unet(unet_checkpoint, unet_config),
        vae=load_vae(vae_config, vae_weights),
        scheduler=load_scheduler(scheduler_config),
        text_embedding=text_embedding,
    )


def load_components_from_weights_dir(
    weights_dir: str | os.PathLike | None = None,
    *,
    allow_download: bool | None = None,
    progress: bool = True,
    text_embedding: torch.Tensor | str | os.PathLike | None = None,
    cache_dir: str | os.PathLike | None = None,
    revisions: Mapping[str, str] | None = None,
) -> Mono2StereoComponents:
    """Resolve every file through :func:`mono2stereo_conv.weights.resolve` (``revisions``: {key: revision}
    instead of the pins) and load them.

    The text encoder is loaded only when no cached empty-prompt embedding exists for its file and none is given.
    """
    from ..weights import MissingWeights, missing_block, resolve

    chosen = dict(revisions or {})
    text = ["sd2-text-encoder-config", "sd2-text-encoder", "sd2-tokenizer-vocab"] if text_embedding is None else []
    paths: dict[str, Path] = {}
    missing: list[MissingWeights] = []
    for key in [*text, "mono2stereo-unet", "sd2-unet-config", "sd2-vae-config", "sd2-vae", "sd2-scheduler-config"]:
        try:
            paths[key] = resolve(key, weights_dir=weights_dir, allow_download=allow_download, progress=progress,
                                 revision=chosen.get(key))
        except MissingWeights as exc:  # every missing file in one block
            missing.append(exc)
    if missing:
        raise WeightsError(missing_block(missing, needed_by="the mono2stereo hole filler (--inpaint mono2stereo)",
                                         alternative="Or, without these files: --inpaint fast (the default)"))
    if text_embedding is None:
        text_embedding = cached_empty_text_embedding(*(paths[k] for k in text), cache_dir=cache_dir)
    return load_components(
        unet_checkpoint=paths["mono2stereo-unet"],
        unet_config=paths["sd2-unet-config"],
        vae_config=paths["sd2-vae-config"],
        vae_weights=paths["sd2-vae"],
        scheduler_config=paths["sd2-scheduler-config"],
        text_embedding=text_embedding,
    )
