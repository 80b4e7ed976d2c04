"""Stereo strength and the comfort model: a depth source's raw disparity -> pixel disparity of the output frame.

Convention: the result is the pixel disparity ``d`` of the LEFT view, ``left[y, x] ≈ right[y, x - d]``.
``d > 0`` is crossed parallax (in front of the screen), ``d = 0`` lies on the screen (the zero-parallax plane),
``d < 0`` is uncrossed parallax (behind the screen).

The mapping is affine in a mode's "shape" disparity ``s`` (pixels, larger = nearer), then limited:

    d = clip(gain · (s − s0), −behind_px, +front_px)

* Normalisation: every frame's raw map is divided by its robust scale ``stats.scale`` (the median of the
  frame's raw disparity, from :class:`~mono2stereo_conv.stages.statistics.DepthStatistics`): ``n = raw / scale``
  has median 1 (depth in units of the median scene depth), which cancels a monocular model's scale jitter.
* Shape ``s(n)``: ``prior`` (metric sources) the paper's ``d = f·B/z``, i.e. ``s = baseline · focal_px · n``
  (``focal_px`` temporally smoothed; the frame width when the source gives none, a 53° field of view);
  ``divergence`` (relative sources) iw3's ``s = divergence/100 · W · v`` with ``v = (n − low)/(high − low)``
  clipped to [0, 1]. ``auto``: prior for metric sources, divergence otherwise.
* Zero-parallax plane ``s0`` (a horizontal image translation): ``convergence = "auto"`` puts it at the
  shot-smoothed percentile ``stats.zero`` of ``n`` (``StereoConfig.zero_percentile``); a number ``c`` in [0, 1]
  puts it at ``s(low) + c · (s(high) − s(low))``: 0 = the far end of the robust range (everything in front),
  1 = the near end (everything behind).
* Depth budget: ``gain = min(1, front_px / (s(high) − s0), behind_px / (s0 − s(low)))`` fits the robust range
  [low, high] (the temporal percentiles) into [−behind, +front] without cutting it; only the outliers beyond
  the percentiles are clipped. All inputs of ``gain`` and ``s0`` are smoothed statistics, so within a shot the
  plane and the budget move smoothly; a cut resets them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from ..config import StereoConfig


@dataclass(frozen=True)
class ScaleStats:
    """Normalisation statistics of one frame (produced by the temporal stabiliser).

    Attributes:
        scale: robust scale of the frame's raw disparity (its median); raw / scale has median 1.
        low, high: robust range (percentiles, temporally smoothed) of the normalised disparity raw / scale.
        focal_px: focal length in output pixels (smoothed), or None when the source gives none.
        zero: the normalised disparity of the automatic zero-parallax plane (a percentile, smoothed), or None.
    """

    scale: float
    low: float
    high: float
    focal_px: float | None = None
    zero: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def frame_stats(raw: np.ndarray, percentile_low: float, percentile_high: float,
                focal_px: float | None = None, zero_percentile: float | None = None) -> ScaleStats:
    """Per-frame statistics of a raw disparity map (no temporal smoothing): what a still image uses.

    ``zero_percentile``: percentile of the normalised map for the automatic zero-parallax plane (None: none).
    """
    values = raw[np.isfinite(raw) & (raw > 0)]
    if values.size == 0:
        return ScaleStats(scale=1.0, low=0.0, high=1.0, focal_px=focal_px,
                          zero=None if zero_percentile is None else 0.5)
    scale = float(np.median(values))
    wanted = [percentile_low, percentile_high] + ([] if zero_percentile is None else [zero_percentile])
    found = np.percentile(values / scale, wanted)
    zero = None if zero_percentile is None else float(found[2])
    return ScaleStats(scale=scale, low=float(found[0]), high=float(found[1]), focal_px=focal_px, zero=zero)


@dataclass(frozen=True)
class ComfortMap:
    """The affine map of one frame: ``d = clip(gain · (s − s0), −behind_px, front_px)``, all in pixels.

    ``shift_px = gain · s0`` is the horizontal image translation that puts ``s0`` on the screen.
    """

    mode: str
    s_low: float
    s_high: float
    s0: float
    gain: float
    front_px: float
    behind_px: float

    @property
    def shift_px(self) -> float:
        return self.gain * self.s0


class StereoMapper:
    """Maps raw depth-source disparity to pixel disparity of a frame of the given width.

    Args:
        stereo: the stereo-strength and comfort settings.
        width: width of the output frame in pixels (the base of every percentage).
    """

    def __init__(self, stereo: StereoConfig, width: int) -> None:
        if not isinstance(width, int) or width <= 0:
            raise ValueError(f"width must be a positive int (output frame width in pixels), got {width!r}")
        self.stereo = stereo
        self.width = width

    @property
    def front_px(self) -> float:
        """Largest crossed (in front of the screen) disparity, pixels."""
        return self.stereo.parallax_front_pct / 100.0 * self.width

    @property
    def behind_px(self) -> float:
        """Largest uncrossed (behind the screen) disparity magnitude, pixels."""
        return self.stereo.parallax_behind_pct / 100.0 * self.width

    def mode_for(self, metric: bool) -> str:
        """The effective mode (``prior`` or ``divergence``) for a source kind; refuses options of the other mode."""
        return self.stereo.mode_for(metric)

    def shape_scale(self, mode: str, stats: ScaleStats) -> float:
        """Pixels per unit of n (prior) or of v (divergence)."""
        if mode == "prior":
            return self.stereo.effective_baseline * (stats.focal_px if stats.focal_px else float(self.width))
        return self.stereo.effective_divergence / 100.0 * self.width

    def comfort(self, stats: ScaleStats, metric: bool) -> ComfortMap:
        """The frame's zero-parallax plane and depth-budget gain (see the module docstring)."""
        mode = self.mode_for(metric)
        unit = self.shape_scale(mode, stats)
        span = max(stats.high - stats.low, 1e-6)
        if mode == "prior":
            s_low, s_high = unit * stats.low, unit * stats.high
        else:
            s_low, s_high = 0.0, unit
        if self.stereo.convergence == "auto":
            if stats.zero is None:
                raise ValueError("automatic convergence needs stats.zero (the statistics stage's zero-parallax "
                                 "percentile); build the stats with frame_stats(..., zero_percentile=...)")
            s0 = unit * stats.zero if mode == "prior" else unit * min(max((stats.zero - stats.low) / span, 0.0), 1.0)
        else:
            s0 = s_low + float(self.stereo.convergence) * (s_high - s_low)
        gain = 1.0
        if s_high > s0:
            gain = min(gain, self.front_px / (s_high - s0))
        if s0 > s_low:
            gain = min(gain, self.behind_px / (s0 - s_low))
        return ComfortMap(mode, s_low, s_high, s0, gain, self.front_px, self.behind_px)

    def __call__(self, raw: np.ndarray, stats: ScaleStats, metric: bool,
                 plan: ComfortMap | None = None) -> np.ndarray:
        """Return (H, W) float32 pixel disparity.

        Args:
            raw: (H, W) float raw disparity of the source at the output resolution (>= 0, larger = nearer;
                non-finite values are treated as the farthest).
            stats: the frame's normalisation statistics.
            metric: whether the source is metric (``d = f·B/z`` with B = 1 scene unit).
            plan: the frame's comfort map when the caller limited its changes over time (the mapping stage);
                None computes it from ``stats``.
        """
        if not isinstance(raw, np.ndarray) or raw.ndim != 2:
            raise ValueError(f"raw must be a (H, W) numpy array, got {type(raw).__name__} {getattr(raw, 'shape', None)}")
        if raw.shape[1] != self.width:
            raise ValueError(f"raw has width {raw.shape[1]} but the mapper was built for width {self.width}; "
                             "resize the disparity to the frame size first")
        if not (np.isfinite(stats.scale) and stats.scale > 0):
            raise ValueError(f"stats.scale must be finite and > 0, got {stats.scale}")
        plan = plan or self.comfort(stats, metric)
        # one new array, then in-place passes
        out = np.nan_to_num(raw.astype(np.float32), copy=False, nan=0.0, posinf=0.0, neginf=0.0)
        return self._map_in_place(out, stats, plan, np.float32, lambda a, lo, hi: np.clip(a, lo, hi, out=a))

    def map_tensor(self, raw: torch.Tensor, stats: ScaleStats, plan: ComfortMap) -> torch.Tensor:
        """:meth:`__call__` on a (H, W) float raw disparity tensor on any device -> (H, W) float32 pixel disparity
        tensor on the same device; ``raw`` is not modified."""
        out = torch.nan_to_num(raw.to(torch.float32), nan=0.0, posinf=0.0, neginf=0.0)  # a new tensor

        def scalar(value: float) -> torch.Tensor:
            return torch.tensor(np.float32(value), dtype=torch.float32, device=raw.device)

        return self._map_in_place(out, stats, plan, scalar, lambda a, lo, hi: torch.clamp(a, lo, hi, out=a))

    def _map_in_place(self, out, stats: ScaleStats, plan: ComfortMap, scalar, clip):
        """The mapping's arithmetic, written once for both backends: ``out`` a float32 numpy array or torch tensor
        of the finite raw map, changed in place and returned; ``scalar(v)`` a float32 scalar of its kind,
        ``clip(a, lo, hi)`` clips ``a`` in place."""
        if not (np.isfinite(stats.scale) and stats.scale > 0):
            raise ValueError(f"stats.scale must be finite and > 0, got {stats.scale}")
        out = clip(out, scalar(0.0), None)
        out /= scalar(stats.scale)
        if plan.mode == "divergence":
            out -= scalar(stats.low)
            out /= scalar(max(stats.high - stats.low, 1e-6))
            out = clip(out, scalar(0.0), scalar(1.0))
        out *= scalar(self.shape_scale(plan.mode, stats) * plan.gain)
        out -= scalar(plan.shift_px)
        return clip(out, scalar(-plan.behind_px), scalar(plan.front_px))
