"""Seeded, regenerable weights and inputs for the upstream parity goldens (``tests/data/parity``).

The goldens were computed by the upstream code with weights made by :func:`seeded_state_dict` and inputs made by
:func:`seeded_input`; the parity tests rebuild exactly the same tensors here, so no weights are stored. Both
functions depend only on a seed, parameter names, shapes and module types (never on this project's code), so the
same call fills an upstream module and ours alike when their parameter names agree.

The rule (version :data:`GENERATOR_VERSION`; changing anything here invalidates every golden):

* Pool: ``POOL_SIZE`` (a prime) uniform values in ``[-1, 1)`` from the raw PCG64 stream of ``numpy.random.PCG64(seed)``
  (``u = (raw >> 11) * 2**-53``, value ``2u - 1`` rounded to float32). The raw bit stream of PCG64 is fixed by its
  specification, so the pool does not depend on numpy's distribution code or on torch's generators.
* Tensor ``name`` of ``n`` elements: the cyclic window of ``n`` pool values starting at
  ``int(sha256(name)[:8], little endian) % POOL_SIZE``, reshaped row-major, times a per-kind amplitude. The window
  wraps for tensors larger than the pool; a prime period keeps the rows of a matrix distinct.
* Amplitudes (``u`` the pool value), chosen so that activations stay O(1) through deep stacks:
  - ``*.gamma`` (LayerScale): ``0.275 + 0.225·u`` (in [0.05, 0.5]);
  - ``*norm*.weight`` of 1-D (LayerNorm affine weights): ``1 + 0.2·u``;
  - ``*.bias``: ``0.1·u``;
  - token-like parameters (last name part ending in ``token`` / ``tokens``, or ``pos_embed``): ``0.5·u``;
  - any other weight (linear / conv): ``√3/√fan_in · u`` (unit-variance outputs for unit-variance inputs), with
    ``fan_in = shape[1] · prod(kernel)`` and, for ``nn.ConvTranspose*`` (kernel = stride here),
    ``fan_in = in_channels = shape[0]``.
* Inputs (:func:`seeded_input`): the window for ``"input:" + name``, either as is (``[-1, 1)``) or mapped to
  ``[0, 1)`` (images).

Buffers are never generated (e.g. MoGe-2's ImageNet ``image_mean`` / ``image_std``): they keep the module's own
values, which the parity tests check against upstream's.
"""

from __future__ import annotations

import hashlib
import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from torch import nn

__all__ = [
    "FP32_ERROR_FACTOR", "GENERATOR_VERSION", "POOL_SIZE", "RELATIVE_TOLERANCE", "assert_matches", "load_golden",
    "load_seeded_", "relative_error", "seeded_input", "seeded_state_dict", "seeded_tensor",
]

GENERATOR_VERSION = "parity_weights-1"
POOL_SIZE = 4_194_301  # prime, about 2**22


@lru_cache(maxsize=4)
def _pool(seed: int) -> torch.Tensor:
    """``2 * POOL_SIZE`` float32 values: the pool twice, so any window of <= POOL_SIZE is a slice."""
    raw = np.random.PCG64(seed).random_raw(POOL_SIZE)
    values = ((raw >> np.uint64(11)).astype(np.float64) * 2.0**-53 * 2.0 - 1.0).astype(np.float32)
    return torch.from_numpy(np.concatenate([values, values]))


def _offset(name: str) -> int:
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little") % POOL_SIZE


def _window(seed: int, name: str, shape: tuple[int, ...]) -> torch.Tensor:
    n = math.prod(shape)
    pool = _pool(seed)
    start = _offset(name)
    if n <= POOL_SIZE:
        return pool[start:start + n].view(shape)
    period = pool[start:start + POOL_SIZE]
    repeats = -(-n // POOL_SIZE)
    return period.repeat(repeats)[:n].view(shape)


def _kind_and_fan_in(name: str, shape: tuple[int, ...], transposed: bool) -> tuple[str, int]:
    leaf = name.rsplit(".", 1)[-1]
    owner = name.rsplit(".", 2)[-2] if name.count(".") >= 1 else ""
    if leaf == "gamma":
        return "gamma", 0
    if leaf == "bias":
        return "bias", 0
    if leaf == "weight" and len(shape) == 1 and "norm" in owner.lower():
        return "norm", 0
    if leaf.endswith("token") or leaf.endswith("tokens") or leaf == "pos_embed":
        return "token", 0
    if len(shape) < 2:
        raise ValueError(f"no amplitude rule for 1-D parameter {name!r} {shape}")
    kernel = math.prod(shape[2:])
    return "weight", shape[0] if transposed else shape[1] * kernel


def seeded_tensor(name: str, shape: tuple[int, ...], seed: int, *, transposed: bool = False) -> torch.Tensor:
    """The float32 tensor the rule above gives parameter ``name`` of ``shape`` (a new tensor, contiguous)."""
    shape = tuple(int(s) for s in shape)
    u = _window(seed, name, shape)
    kind, fan_in = _kind_and_fan_in(name, shape, transposed)
    if kind == "gamma":
        return u * 0.225 + 0.275
    if kind == "norm":
        return u * 0.2 + 1.0
    if kind == "bias":
        return u * 0.1
    if kind == "token":
        return u * 0.5
    return u * (math.sqrt(3.0) / math.sqrt(fan_in))


def seeded_state_dict(module: nn.Module, seed: int) -> dict[str, torch.Tensor]:
    """Seeded values for every parameter of ``module`` (works on meta-device modules: only names/shapes are read)."""
    modules = dict(module.named_modules())
    out = {}
    for name, param in module.named_parameters():
        owner = modules[name.rsplit(".", 1)[0]] if "." in name else module
        transposed = isinstance(owner, nn.modules.conv._ConvTransposeNd) and name.endswith(".weight")
        out[name] = seeded_tensor(name, tuple(param.shape), seed, transposed=transposed)
    return out


def load_seeded_(module: nn.Module, seed: int, buffers: dict[str, torch.Tensor] | None = None) -> nn.Module:
    """Give ``module`` its seeded parameters (strictly, by assignment) and return it in eval mode.

    A module built on the meta device has no buffer values: pass them in ``buffers`` (every buffer must then be
    named, persistent or not). A module built on the CPU keeps its own buffers.
    """
    params = seeded_state_dict(module, seed)
    if any(p.is_meta for p in module.parameters()):
        names = {name for name, _ in module.named_buffers()}
        given = dict(buffers or {})
        if set(given) != names:
            raise ValueError(f"meta-built module needs values for exactly its buffers {sorted(names)}, "
                             f"got {sorted(given)}")
        for name, value in given.items():
            owner_name, _, leaf = name.rpartition(".")
            owner = module.get_submodule(owner_name) if owner_name else module
            owner.register_buffer(leaf, value.clone(), persistent=leaf not in owner._non_persistent_buffers_set)
    persistent = {k: v for k, v in module.state_dict().items() if k not in params}
    module.load_state_dict({**persistent, **params}, strict=True, assign=True)
    return module.eval()


def seeded_input(name: str, shape: tuple[int, ...], seed: int, *, unit: bool = False) -> torch.Tensor:
    """A float32 input tensor: the pool window for ``"input:" + name``, in ``[-1, 1)`` (or ``[0, 1)`` if ``unit``)."""
    u = _window(seed, "input:" + name, tuple(int(s) for s in shape))
    return (u * 0.5 + 0.5) if unit else u.clone()


# ------------------------------------------------------------------------------------------------ goldens

GOLDEN_DIR = Path(__file__).parent / "data" / "parity"
#: Largest allowed ``max|ours - golden| / max|golden|`` of one fp32 output (unless its fp32 budget is larger).
RELATIVE_TOLERANCE = 1e-5
#: The fp32 budget of an output: this many times its fp32 rounding error (ours in fp32 against ours in fp64). The
#: golden's own rounding error is of the same size (upstream's fp32 run of the same math), and another torch's
#: kernels round in another order: 4 covers both with a margin of 2.
FP32_ERROR_FACTOR = 4.0


def load_golden(file_name: str, seed: int) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Tensors and metadata of a golden file; checks it was made with this generator and ``seed``."""
    from safetensors import safe_open

    with safe_open(str(GOLDEN_DIR / file_name), framework="pt") as handle:
        meta = handle.metadata()
        tensors = {key: handle.get_tensor(key) for key in handle.keys()}
    assert meta["generator"] == GENERATOR_VERSION, f"{file_name} was made by {meta['generator']}"
    assert int(meta["seed"]) == seed, f"{file_name} was made with seed {meta['seed']}, the test uses {seed}"
    return tensors, meta


def relative_error(ours: torch.Tensor, golden: torch.Tensor) -> float:
    """``max|ours - golden| / max|golden|`` over the finite entries (shapes and the inf/NaN pattern must agree)."""
    assert tuple(ours.shape) == tuple(golden.shape), f"shape {tuple(ours.shape)} != golden {tuple(golden.shape)}"
    ours = ours.detach().to(torch.float64)
    golden = golden.detach().to(torch.float64)
    finite = torch.isfinite(golden)
    assert torch.equal(finite, torch.isfinite(ours)), "the non-finite entries differ from the golden's"
    assert torch.equal(ours[~finite].nan_to_num(), golden[~finite].nan_to_num()), "inf entries differ in sign"
    if not finite.any():
        return 0.0
    scale = golden[finite].abs().max().clamp_min(1e-30)
    return float((ours[finite] - golden[finite]).abs().max() / scale)


def assert_matches(ours: dict[str, torch.Tensor], goldens: dict[str, torch.Tensor], prefix: str,
                   exact: dict[str, torch.Tensor] | None = None) -> None:
    """Every golden under ``prefix`` has a counterpart in ``ours`` within :data:`RELATIVE_TOLERANCE`.

    With ``exact`` (the same outputs computed in float64), the tolerance of an output is raised to
    :data:`FP32_ERROR_FACTOR` times its fp32 rounding error on this torch, ``relative_error(ours, exact)``, where
    that is larger: the fp32 error budget of the chain (see tests/data/parity/README.md, "Tolerance").
    """
    wanted = sorted(k for k in goldens if k.startswith(prefix + "/"))
    assert wanted, f"no golden under {prefix!r}"
    missing = [k for k in wanted if k[len(prefix) + 1:] not in ours]
    assert not missing, f"outputs not produced by the test: {missing}"
    tolerance = {k: RELATIVE_TOLERANCE if exact is None else max(
        RELATIVE_TOLERANCE, FP32_ERROR_FACTOR * relative_error(ours[k[len(prefix) + 1:]], exact[k[len(prefix) + 1:]]))
        for k in wanted}
    errors = {k: relative_error(ours[k[len(prefix) + 1:]], goldens[k]) for k in wanted}
    bad = {k: f"{e:.2e} > {tolerance[k]:.2e}" for k, e in errors.items() if not e <= tolerance[k]}
    assert not bad, f"relative error above the tolerance: {bad}"
