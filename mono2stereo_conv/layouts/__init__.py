"""Output layouts: how a stereo pair becomes the picture(s) handed to the encoder.

A layout is one registered :class:`Layout` object in one module of this package; the config's choices, the
packing, the encoder's stream count and size, the container's stereo tags and the output file names all come
from it. Adding a layout is adding one module here that calls :func:`register`.

Convention: ``left`` and ``right`` are (H, W, 3) RGB views of the same size and dtype: uint8, or uint16
(0..65535) for high bit depth output. A layout returns one image per encoded video stream (packed layouts: one;
two-stream: two), of the views' dtype.
"""

from __future__ import annotations

import functools
import importlib
import pkgutil
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..errors import ConfigError

_REGISTRY: dict[str, Layout] = {}


@dataclass(frozen=True)
class Layout:
    """One output layout.

    Attributes:
        name: the config / CLI name.
        description: one line for ``--help`` and the README.
        streams: encoded video streams per output (two-stream: 2).
        mkv_stereo_mode: Matroska ``StereoMode`` as FFmpeg names it, or None (2D or not expressible).
        mp4_stereo: whether MP4's ``st3d`` box can describe it (left-right / top-bottom only).
        name_suffix: the file-name tag 3D and VR players detect (iw3's, e.g. ``_LRF_Full_SBS``), for the
            ``iw3`` name style (:mod:`mono2stereo_conv.naming`).
        projection: the spherical projection the container is told about (``"equirectangular"``), or None (flat).
    """

    name: str
    description: str
    streams: int = 1
    mkv_stereo_mode: str | None = None
    mp4_stereo: bool = False
    name_suffix: str = ""
    projection: str | None = None

    def configured(self, output) -> Layout:
        """This layout with the settings of an :class:`~mono2stereo_conv.config.OutputConfig` that shape it."""
        return self

    def packed_size(self, width: int, height: int) -> tuple[int, int]:
        """(width, height) of each encoded picture for eyes of ``width`` x ``height``."""
        return width, height

    def pack(self, left: np.ndarray, right: np.ndarray, *, anaglyph_method: str = "dubois") -> list[np.ndarray]:
        """The picture(s) to encode, one per stream."""
        raise NotImplementedError

    #: whether :meth:`pack_tensors` packs on the device (else the torch path packs with :meth:`pack` on the host)
    packs_tensors: ClassVar[bool] = False

    def pack_tensors(self, left, right, *, anaglyph_method: str = "dubois") -> list:
        """:meth:`pack` of (H, W, 3) uint8 torch tensors on their device, equal to it within one level; a list of
        tensors, one per stream. Only where :attr:`packs_tensors` (torch is imported by the layout, when called)."""
        raise ValueError(f"layout {self.name!r} has no torch packing (Layout.packs_tensors)")

    def sample_aspect(self, source_sar: Fraction | None) -> Fraction | None:
        """Sample (pixel) aspect ratio of the encoded picture(s), so that each eye, unpacked as the layout
        implies, displays at the source's aspect ratio.

        Full layouts are unpacked by splitting the frame: each W x H half must show at the source's W·sar/H,
        so its pixels keep the source's aspect (the whole 2W x H frame then has twice the source's DAR).
        Half layouts are unpacked by splitting and stretching each half back to the full frame (what 3D TVs
        and players do with "half SBS/TB"), which undoes the squeeze; again the pixels keep the source's aspect
        (and the packed frame shows at the source's DAR in a 2D player). Anaglyph and two-stream pictures are
        eyes themselves. So every layout here keeps ``source_sar``; a layout that packs eyes otherwise
        (e.g. a squeezed full-width layout) overrides this. None (unknown / square) stays None.
        """
        return None if source_sar is None else Fraction(source_sar)

    def output_paths(self, dst: Path, container: str) -> list[Path]:
        """The file(s) one conversion writes (two-stream outside Matroska: ``_L``/``_R`` files)."""
        return [dst]


def register(layout: Layout) -> Layout:
    if layout.name in _REGISTRY:
        raise ValueError(f"layout {layout.name!r} is registered twice")
    _REGISTRY[layout.name] = layout
    return layout


def _load_all() -> dict[str, Layout]:
    """Import every module of the package once (each registers its layouts)."""
    for module in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{module.name}")
    return _REGISTRY


def names() -> tuple[str, ...]:
    """Registered layout names, in a stable order."""
    return tuple(sorted(_load_all()))


def get(name: str) -> Layout:
    layouts = _load_all()
    if name not in layouts:
        raise ConfigError(f"unknown layout {name!r}; known: {', '.join(names())}")
    return layouts[name]


def check_pair(left: np.ndarray, right: np.ndarray) -> None:
    """The pair contract of every layout (checked once, at the packing boundary)."""
    for name, img in (("left", left), ("right", right)):
        if (not isinstance(img, np.ndarray) or img.ndim != 3 or img.shape[2] != 3
                or img.dtype not in (np.uint8, np.uint16)):
            raise ValueError(
                f"`{name}` must be a (H, W, 3) uint8 or uint16 array, got {type(img).__name__} "
                f"{getattr(img, 'shape', None)} {getattr(img, 'dtype', None)}"
            )
    if left.shape != right.shape or left.dtype != right.dtype:
        raise ValueError(f"`left` {left.shape} {left.dtype} and `right` {right.shape} {right.dtype} must have the "
                         "same shape and dtype")


def pack(left: np.ndarray, right: np.ndarray, layout: str, anaglyph_method: str = "dubois") -> np.ndarray:
    """Pack a pair into one frame (layouts with a single stream)."""
    chosen = get(layout)
    if chosen.streams != 1:
        raise ValueError(f"layout {layout!r} does not pack into one frame")
    check_pair(left, right)
    return chosen.pack(left, right, anaglyph_method=anaglyph_method)[0]


def packed_size(width: int, height: int, layout: str) -> tuple[int, int]:
    """(width, height) of the packed frame for an eye of ``width`` x ``height`` (two-stream: one eye)."""
    return get(layout).packed_size(width, height)


@functools.lru_cache(maxsize=32)
def _area_weights(size_in: int, size_out: int, device):
    """(size_out, size_in) float32 torch matrix of OpenCV's INTER_AREA: each output pixel averages the input pixels
    its footprint [i·s, (i+1)·s) covers, weighted by the covered fraction (s = size_in / size_out)."""
    import torch

    scale = size_in / size_out
    start = torch.arange(size_out, dtype=torch.float64) * scale
    end = start + scale
    cols = torch.arange(size_in, dtype=torch.float64)
    overlap = (torch.minimum(end[:, None], cols[None, :] + 1) - torch.maximum(start[:, None], cols[None, :])).clamp_(0)
    return (overlap / overlap.sum(dim=1, keepdim=True)).to(torch.float32).to(device)


def half_size_tensor(image, axis: int):
    """:func:`half_size` of an (H, W, 3) uint8 torch tensor on its device (area-averaged, as INTER_AREA)."""
    import torch

    size_in = image.shape[axis]
    weights = _area_weights(size_in, max(1, size_in // 2), image.device)
    x = image.to(torch.float32)
    out = torch.einsum("oi,iwc->owc", weights, x) if axis == 0 else torch.einsum("oi,hic->hoc", weights, x)
    return out.round_().clamp_(0, 255).to(torch.uint8)


def half_size(img: np.ndarray, axis: int) -> np.ndarray:
    """Squeeze an eye to half width (axis 1) or half height (axis 0), area-averaged."""
    import cv2

    h, w = img.shape[:2]
    size = (max(1, w // 2), h) if axis == 1 else (w, max(1, h // 2))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)
