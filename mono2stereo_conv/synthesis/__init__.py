"""View synthesis: stereo strength, depth-ordered forward warp, hole filling.

Convention: the input frame is the LEFT view. A scene point at left column x appears at x - d in the right
view; d >= 0 and larger = nearer (negative behind a convergence plane). ``left[y, x] ≈ right[y, x - d]``
(Middlebury). Pixel centres at integer coordinates. Images are (H, W, 3) uint8 RGB numpy arrays unless stated;
the warp and the fast fill also take uint16 RGB (0..65535, high bit depth) and return the input's dtype.

Fillers: ``fill`` is ``"fast"`` (:func:`fast_fill`), ``"none"`` (holes stay 0) or a callable
``filler(left, warped, holes, *, new_shot: bool) -> filled (H, W, 3) uint8`` (e.g. the diffusion inpainter);
a callable filler takes 8-bit views only.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

from ..config import StereoConfig
from .fill import fast_fill
from .strength import ScaleStats, StereoMapper, frame_stats
from .warp import forward_warp

Filler = Callable[..., np.ndarray]

__all__ = [
    "Filler",
    "ScaleStats",
    "StereoConfig",
    "StereoMapper",
    "default_inpainter",
    "fast_fill",
    "forward_warp",
    "frame_stats",
    "synthesize_pair",
    "symmetric_views",
    "synthesize_view",
]


def _check_left_and_disparity(left: np.ndarray, disparity: np.ndarray) -> None:
    if (not isinstance(left, np.ndarray) or left.ndim != 3 or left.shape[2] != 3
            or left.dtype not in (np.uint8, np.uint16)):
        raise ValueError(f"left must be a (H, W, 3) uint8 or uint16 RGB numpy array, got {type(left).__name__} "
                         f"{getattr(left, 'shape', None)} {getattr(left, 'dtype', None)}")
    if (not isinstance(disparity, np.ndarray) or disparity.shape != left.shape[:2]
            or disparity.dtype != np.float32):
        raise ValueError(f"disparity must be a (H, W) float32 numpy array matching left {left.shape[:2]}, got "
                         f"{type(disparity).__name__} {getattr(disparity, 'shape', None)} "
                         f"{getattr(disparity, 'dtype', None)}")
    if not np.isfinite(disparity).all():
        raise ValueError("disparity must be finite everywhere (pixels; replace invalid values before synthesis)")


@functools.lru_cache(maxsize=1)
def default_inpainter():
    """The Mono2Stereo inpainter with the default settings, loaded once on first use (``fill="mono2stereo"``).

    Weights are resolved through :mod:`mono2stereo_conv.weights` (``M2S_WEIGHTS_DIR``, the HF cache, or a
    download); a missing file raises :class:`~mono2stereo_conv.errors.WeightsError`. For another device, dtype
    or step count build a :class:`~mono2stereo_conv.inpaint.Mono2StereoInpainter` yourself and pass it as ``fill``.
    """
    from ..devices import low_precision_dtype, resolve_device
    from ..inpaint import Mono2StereoInpainter

    device = resolve_device("auto")
    return Mono2StereoInpainter.from_pretrained(device=str(device), dtype=low_precision_dtype(device))


def synthesize_view(left: np.ndarray, disparity: np.ndarray, fill: str | Filler = "fast", *,
                    new_shot: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Synthesise the right view of ``left`` for the pixel disparity ``disparity``.

    Args:
        left: (H, W, 3) uint8 or uint16 RGB left view.
        disparity: (H, W) float32 pixel disparity of the left view (convention in the module docstring).
        fill: ``"fast"``, ``"mono2stereo"`` (the diffusion inpainter, :func:`default_inpainter`), ``"none"`` or a
            filler callable (see module docstring).
        new_shot: passed to a callable filler (a temporal inpainter resets its state at a cut).

    Returns:
        ``(right, holes)``: (H, W, 3) right view (``left``'s dtype) and the (H, W) bool mask of pixels the warp left empty
        (before filling).
    """
    _check_left_and_disparity(left, disparity)
    warped, holes, depth_order = forward_warp(left, disparity, return_depth_order=True, check_finite=False)
    if isinstance(fill, str):
        if fill == "none":
            return warped, holes
        if fill == "fast":
            return fast_fill(warped, holes, depth_order, left=left, disparity=disparity), holes
        if fill == "mono2stereo":
            fill = default_inpainter()
        else:
            raise ValueError(f"fill must be 'fast', 'mono2stereo', 'none' or a filler callable, got {fill!r}")
    if not callable(fill):
        raise ValueError(  # noqa: TRY004 - the API contract: ValueError naming the argument
            f"fill must be 'fast', 'none' or a filler callable, got {type(fill).__name__}")
    if left.dtype != np.uint8:
        raise ValueError(f"the filler {fill!r} takes uint8 views; fill {left.dtype} (high bit depth) views with "
                         "'fast' or 'none'")
    filled = fill(left, warped, holes, new_shot=new_shot)
    if not isinstance(filled, np.ndarray) or filled.shape != left.shape or filled.dtype != np.uint8:
        raise ValueError(f"the filler {fill!r} must return a {left.shape} uint8 array, got "
                         f"{getattr(filled, 'shape', None)} {getattr(filled, 'dtype', None)}")
    return filled, holes


def synthesize_pair(left: np.ndarray, disparity_px: np.ndarray, stereo: StereoConfig, fill: str | Filler = "fast",
                    *, new_shot: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Build the stereo pair (left_view, right_view) for a frame.

    ``stereo.symmetric=False``: the left view is the input, untouched; the right view is warped by d.
    ``stereo.symmetric=True``: each eye is warped by half (:func:`symmetric_views`).

    Args:
        left: (H, W, 3) uint8 or uint16 RGB input frame (the views keep its dtype).
        disparity_px: (H, W) float32 total pixel disparity between the eyes (e.g. from :class:`StereoMapper`).
        stereo: the stereo settings (only ``symmetric`` is read here).
        fill: ``"fast"``, ``"none"`` or a filler callable.
        new_shot: passed to a callable filler.
    """
    _check_left_and_disparity(left, disparity_px)
    if not stereo.symmetric:
        right_view, _ = synthesize_view(left, disparity_px, fill, new_shot=new_shot)
        return left, right_view

    def views(images: np.ndarray, disparities: np.ndarray, shots: list[bool]) -> np.ndarray:
        return np.stack([synthesize_view(image, disparity, fill, new_shot=shot)[0]
                         for image, disparity, shot in zip(images, disparities, shots, strict=True)])

    lefts, rights = symmetric_views(left[None], disparity_px[None], [new_shot], views, _mirror_numpy,
                                    _interleave_numpy)
    return lefts[0], rights[0]


def _mirror_numpy(batch: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(batch[:, :, ::-1])


def _interleave_numpy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack([a, b], axis=1).reshape(-1, *a.shape[1:])


def symmetric_views(lefts, disparity, new_shot: list[bool], views: Callable, mirror: Callable, interleave: Callable):
    """The two eyes of symmetric stereo for a batch of B frames, numpy or torch (the one implementation of both paths).

    The right eye is warped by +d/2 and the left eye by -d/2 (points move right in the left eye). The left eye is
    computed on the mirrored frame, where it is a right view, so the same depth order and far-side fill apply. One
    call ``views(images, disparities, new_shot)`` synthesises the 2B right views of (frame, mirrored frame) pairs,
    interleaved per frame, so a temporal filler sees each frame's right eye, then its left eye; ``new_shot`` reaches
    the right eye only (a temporal filler keeps one reference per eye and must not be reset twice).

    Args:
        lefts: (B, H, W, 3) frames; disparity: (B, H, W) float32 total pixel disparity between the eyes.
        new_shot: B flags. ``mirror(batch)``: flip a batch along its width axis (2); ``interleave(a, b)``:
            (a0, b0, a1, b1, ...) along the batch axis.

    Returns:
        (left eyes, right eyes), each (B, H, W, 3).
    """
    half = disparity * 0.5  # float32 stays float32 (a Python float is weak in numpy and torch)
    both = views(interleave(lefts, mirror(lefts)), interleave(half, mirror(half)),
                 [flag for shot in new_shot for flag in (shot, False)])
    return mirror(both[1::2]), both[0::2]
