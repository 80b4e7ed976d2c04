"""The depth-source seam of the conversion engine.

A depth source turns RGB frames into a per-frame disparity map **in output pixels** (the frame's own
resolution), with the disparity convention of :mod:`mono2stereo_conv.synthesis`:

    Convention: the input frame is the LEFT view. A scene point at left column x appears at x - d in the
    right view; d >= 0 and larger = nearer. ``left[y, x] ≈ right[y, x - d]`` (Middlebury).

Two kinds of sources exist:

* **metric** sources (``DisparityFrame.metric = True``) give the paper's prior ``d = f·B/z`` with f the
  focal length in output pixels (from a camera model) and B the user baseline in the model's scene units;
  the values are already pixel disparities.
* **relative** sources (``metric = False``) give a disparity-like map of arbitrary positive scale (a depth
  video from another tool, say); the stereo-strength stage maps it to pixels by divergence/convergence.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from ..io.types import SourceInfo


@dataclass
class DisparityFrame:
    """Disparity of one frame.

    Attributes:
        disparity: (H, W) float32, finite, >= 0, in pixels of the output frame for metric sources, or of
            arbitrary positive scale (larger = nearer) for relative ones. H, W may be smaller than the frame
            (a model's working resolution); the engine resizes it (bilinear) to the frame size.
        metric: True when ``disparity = f·B/z`` in output pixels (see module docstring).
        focal_px: the focal length used, in output pixels, when known.
        depth: optional (H, W) float32 depth z in scene units, when the source has one.
        device_disparity: the same map as an (H, W) float32 torch tensor on the source's device, when the source
            keeps its maps there (:attr:`DepthSource.keep_on_device`); the torch path reads it instead of
            uploading ``disparity`` again. None otherwise.
    """

    disparity: np.ndarray
    metric: bool
    focal_px: float | None = None
    depth: np.ndarray | None = None
    device_disparity: Any = None

    def __post_init__(self) -> None:
        d = self.disparity
        if not isinstance(d, np.ndarray) or d.ndim != 2 or d.dtype != np.float32:
            raise ValueError(
                f"DisparityFrame.disparity must be a (H, W) float32 numpy array, got "
                f"{type(d).__name__} {getattr(d, 'shape', None)} {getattr(d, 'dtype', None)}"
            )


class DepthSource(abc.ABC):
    """Produces a :class:`DisparityFrame` for each RGB frame.

    The engine calls :meth:`start` once per video, then :meth:`predict` with consecutive batches of at most
    :attr:`batch_size` frames (in display order), then :meth:`close`. Frames are (H, W, 3) uint8 RGB arrays.
    A source must not load or download anything at construction time in a way that hides errors: weights
    are resolved in :meth:`load` (called by the engine before the first video) so that a missing checkpoint
    fails before any output is written.
    """

    name: str = "base"
    batch_size: int = 1
    metric: bool = False
    #: the torch device the source computes on, or None (file and array sources)
    device: Any = None
    #: whether :meth:`predict` also takes the torch path's upload: a (B, H, W, 3) uint8 tensor on :attr:`device`
    accepts_tensors: bool = False
    #: whether the source can also return its maps on :attr:`device` (``DisparityFrame.device_disparity``)
    can_keep_on_device: bool = False
    #: whether it does so (set by the torch backend where :attr:`can_keep_on_device`)
    keep_on_device: bool = False

    def load(self) -> None:  # noqa: B027 - optional hook
        """Resolve and load weights (if any). Raise WeightsError with an actionable message on failure."""

    def start(self, info: SourceInfo) -> None:  # noqa: B027 - optional hook
        """Called before the first frame of each video."""

    @abc.abstractmethod
    def predict(self, frames: Sequence[np.ndarray], indices: Sequence[int]) -> list[DisparityFrame]:
        """Return one DisparityFrame per frame (same order). ``indices`` are the frames' display indices."""

    def seek(self, index: int, time: Fraction | None = None) -> None:  # noqa: B027 - optional hook
        """Called when the engine resumes at frame ``index`` (file sources skip ahead); ``time``: that frame's
        presentation time in seconds, when known (a file source with frame times seeks by it)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release per-video resources."""
