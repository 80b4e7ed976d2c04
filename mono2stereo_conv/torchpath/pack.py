"""Layout packing of a device stereo pair: checks the views once and hands them to the layout's own tensor packing.

Convention: ``left`` and ``right`` are (H, W, 3) uint8 RGB tensors on one device; the result is a list with one
(H', W', 3) uint8 tensor per encoded stream, as ``Layout.pack`` returns numpy arrays. Each layout packs tensors
itself (``Layout.pack_tensors``, equal to its numpy packing within one level); one whose ``packs_tensors`` is False
is packed by numpy after a download (:func:`mono2stereo_conv.torchpath.output.device_pictures`).
"""

from __future__ import annotations

import torch

from ..layouts import Layout
from ..layouts import half_size_tensor as area_resize_half
from ..layouts.anaglyph import anaglyph_tensor as anaglyph

__all__ = ["anaglyph", "area_resize_half", "can_pack", "pack"]  # the first two: the layouts' tensor functions


def can_pack(layout: Layout) -> bool:
    """Whether ``layout`` packs tensors on the device (``Layout.packs_tensors``)."""
    return layout.packs_tensors


def pack(layout: Layout, left: torch.Tensor, right: torch.Tensor, *, anaglyph_method: str = "dubois"
         ) -> list[torch.Tensor]:
    """The picture(s) to encode, one per stream, as ``layout.pack`` would return them (tensors, same device)."""
    for name, img in (("left", left), ("right", right)):
        if not isinstance(img, torch.Tensor) or img.ndim != 3 or img.shape[2] != 3 or img.dtype != torch.uint8:
            raise ValueError(f"`{name}` must be a (H, W, 3) uint8 tensor, got {type(img).__name__} "
                             f"{tuple(getattr(img, 'shape', ()))} {getattr(img, 'dtype', None)}")
    if left.shape != right.shape:
        raise ValueError(f"`left` {tuple(left.shape)} and `right` {tuple(right.shape)} must have the same shape")
    return layout.pack_tensors(left, right, anaglyph_method=anaglyph_method)
