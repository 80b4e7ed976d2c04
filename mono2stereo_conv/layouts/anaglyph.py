"""Red (left eye) / cyan (right eye) anaglyphs.

Methods: ``dubois`` (least-squares matrices applied in linear light), ``color``, ``half-color``, ``gray``.
Views are uint8 or uint16 (0..65535); the anaglyph has their dtype, rounded to it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from . import Layout, check_pair, register

METHODS = ("dubois", "color", "half-color", "gray")

# Dubois least-squares red-cyan matrices (E. Dubois, 2001), applied to LINEAR RGB: out = L·left + R·right.
DUBOIS_LEFT = np.array(
    [[0.437, 0.449, 0.164], [-0.062, -0.062, -0.024], [-0.048, -0.050, -0.017]], dtype=np.float32
)
DUBOIS_RIGHT = np.array(
    [[-0.011, -0.032, -0.007], [0.377, 0.761, 0.009], [-0.026, -0.093, 1.234]], dtype=np.float32
)
_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)  # BT.601 weights, as the usual anaglyph recipes


@functools.lru_cache(maxsize=2)
def _srgb_to_linear_lut(levels: int = 256) -> np.ndarray:
    """(levels,) float32: the linear light of every code value 0 .. levels - 1 (256: 8-bit, 65536: 16-bit)."""
    c = np.arange(levels, dtype=np.float64) / (levels - 1)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _max_value(dtype: np.dtype) -> int:
    return int(np.iinfo(dtype).max)


def _linear_to_srgb(x: np.ndarray, dtype: np.dtype = np.uint8) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    top = _max_value(dtype)
    return np.clip(np.rint(s * float(top)), 0, top).astype(dtype)


def _luma(img: np.ndarray) -> np.ndarray:
    top = _max_value(img.dtype)
    return np.clip(np.rint(img.astype(np.float32) @ _LUMA), 0, top).astype(img.dtype)


def anaglyph(left: np.ndarray, right: np.ndarray, method: str = "dubois") -> np.ndarray:
    """Red-cyan anaglyph of a pair. Methods: dubois (linear light), color, half-color, gray."""
    check_pair(left, right)
    if method == "dubois":
        lut = _srgb_to_linear_lut(_max_value(left.dtype) + 1)
        out = lut[left] @ DUBOIS_LEFT.T + lut[right] @ DUBOIS_RIGHT.T
        return _linear_to_srgb(out, left.dtype)
    out = np.empty_like(left)
    if method == "color":
        out[..., 0] = left[..., 0]
        out[..., 1:] = right[..., 1:]
    elif method == "half-color":
        out[..., 0] = _luma(left)
        out[..., 1:] = right[..., 1:]
    elif method == "gray":
        out[..., 0] = _luma(left)
        gray_r = _luma(right)
        out[..., 1] = gray_r
        out[..., 2] = gray_r
    else:
        raise ValueError(f"`method` must be dubois, color, half-color or gray, got {method!r}")
    return out


@functools.lru_cache(maxsize=8)
def _tensor_constants(device) -> dict:
    import torch

    return {"lut": torch.from_numpy(_srgb_to_linear_lut()).to(device),
            "left": torch.from_numpy(DUBOIS_LEFT).to(device), "right": torch.from_numpy(DUBOIS_RIGHT).to(device),
            "luma": torch.from_numpy(_LUMA).to(device)}


def anaglyph_tensor(left, right, method: str = "dubois"):
    """:func:`anaglyph` of (H, W, 3) uint8 torch tensors on their device (dubois in linear light)."""
    import torch

    k = _tensor_constants(left.device)
    if method == "dubois":
        x = (k["lut"][left.long()] @ k["left"].T + k["lut"][right.long()] @ k["right"].T).clamp(0.0, 1.0)
        s = torch.where(x <= 0.0031308, 12.92 * x, 1.055 * torch.pow(x, 1 / 2.4) - 0.055)
        return (s * 255.0).round_().clamp_(0, 255).to(torch.uint8)

    def gray(img):
        return (img.to(torch.float32) @ k["luma"]).round_().clamp_(0, 255).to(torch.uint8)

    if method == "color":
        red = left[..., 0]
    elif method in ("half-color", "gray"):
        red = gray(left)
    else:
        raise ValueError(f"`method` must be dubois, color, half-color or gray, got {method!r}")
    if method == "gray":
        g = gray(right)
        return torch.stack([red, g, g], dim=-1)
    return torch.stack([red, right[..., 1], right[..., 2]], dim=-1)


@dataclass(frozen=True)
class Anaglyph(Layout):
    def pack(self, left: np.ndarray, right: np.ndarray, *, anaglyph_method: str = "dubois") -> list[np.ndarray]:
        return [anaglyph(left, right, anaglyph_method)]

    packs_tensors = True

    def pack_tensors(self, left, right, *, anaglyph_method: str = "dubois") -> list:
        return [anaglyph_tensor(left, right, anaglyph_method)]


register(Anaglyph("anaglyph", "red-cyan anaglyph for 3D glasses", mkv_stereo_mode="anaglyph_cyan_red",
                  name_suffix="_redcyan"))
