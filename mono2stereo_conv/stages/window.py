"""Floating-window stage: black bands at the frame's left and right edges that put the screen window in front of
crossed content touching an edge (a frame-edge violation otherwise: the frame cuts an object that stands in front
of it). Both backends: the widths are found here on the CPU from thin edge strips of the output disparity (numpy
or torch), and :func:`apply_window` masks numpy arrays and torch tensors with the same arithmetic.

Per frame and edge the target is the crossed disparity touching the edge plus a margin, capped; within a shot the
width is the upper envelope of the targets with slope ``rate`` (it rises ahead of the content over a look-ahead of
:func:`lookahead_frames`, releases at the same rate, never pops); a cut starts afresh. The left edge is masked in
the left eye, the right edge in the right eye: with ``left[y, x] ~ right[y, x - d]`` a band of width w over the
left eye's left edge gives the window's edge crossed disparity w (README, "The stereographer's controls").

Resume: each record's ``state["window"]["last"]`` holds the [left, right] widths (pixels, float) of its frame.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import replace

import numpy as np

from ..config import GradingConfig, StereoConfig, WindowConfig
from .records import DisparityRecord

STATE_VERSION = 1
DEFAULT_FPS = 24.0  # image folders and the Python API have no frame rate
EDGE_PCT = 0.5  # the edge strip: the outermost 0.5 % of the width (at least 2 columns)
MARGIN_PCT = 0.1  # the window stands this far (% of the width) in front of the nearest content at its edge
TOUCH_QUANTILE = 0.995  # content touches an edge when more than 0.5 % of the rows of the strip hold it
MIN_TARGET_PX = 0.5  # crossed disparity below this at an edge needs no window


def lookahead_frames(window: WindowConfig, stereo: StereoConfig, fps: float | None,
                     grading: GradingConfig | None = None) -> int:
    """Frames the stage looks ahead: the time the width needs to rise to the largest target it can meet
    (the largest front limit, of the film or a graded shot, plus the margin, at most the cap) at ``rate_pct`` % of
    the width per second."""
    overrides = grading.overrides if grading is not None else ()
    if window.floating == "off" and not any(o.floating_window == "auto" for o in overrides):
        return 0
    front = max([stereo.parallax_front_pct] + [o.parallax_front for o in overrides if o.parallax_front is not None])
    reach = min(window.cap_pct, front + MARGIN_PCT)
    return math.ceil((fps or DEFAULT_FPS) * reach / window.rate_pct) + 1


def edge_targets(disparity, cap_px: float) -> tuple[list[float], bool]:
    """([left, right] target widths in pixels, whether the cap cut one) of a (H, W) float32 output disparity
    (numpy array or torch tensor; left-view pixels, d > 0 crossed). Only the two edge strips leave a device."""
    width = int(disparity.shape[-1])
    edge = max(2, round(width * EDGE_PCT / 100))
    strips = [disparity[:, :edge], disparity[:, width - edge:]]
    if hasattr(disparity, "detach"):
        strips = [s.detach().cpu().numpy() for s in strips]
    targets, capped = [], False
    for strip in strips:
        touching = float(np.quantile(np.asarray(strip, dtype=np.float32).max(axis=1), TOUCH_QUANTILE))
        target = touching + MARGIN_PCT / 100 * width if touching >= MIN_TARGET_PX else 0.0
        capped = capped or target > cap_px
        targets.append(min(target, cap_px))
    return targets, capped


class FloatingWindow:
    """DisparityRecords in, the same records out (delayed by the look-ahead) with ``state["window"]``.

    Args:
        window: the floating-window settings; ``floating = "off"`` passes records through with zero widths.
        stereo: the comfort limits (the look-ahead follows the front limit).
        fps: the video's frame rate (None: 24).
        state: a record's ``state["window"]`` to continue from (resume), or None.
        grading: the per-shot overrides (``--shots``), which may turn the window on or off per shot.
    """

    def __init__(self, window: WindowConfig, stereo: StereoConfig, fps: float | None, state: dict | None = None,
                 grading: GradingConfig | None = None):
        from ..grading import Grading

        self.window = window
        self.fps = float(fps or DEFAULT_FPS)
        self.lookahead = lookahead_frames(window, stereo, fps, grading)
        self.grading = Grading(grading or GradingConfig())
        self._last: list[float] | None = None  # widths of the previous frame of the shot; None after a cut
        self.capped_frames = 0
        if state is not None:
            if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
                raise ValueError(f"window state must come from a DisparityRecord (version {STATE_VERSION}), "
                                 f"got {state!r:.200}")
            self._last = None if state["last"] is None else [float(v) for v in state["last"]]

    def state(self) -> dict:
        return {"version": STATE_VERSION, "last": None if self._last is None else list(self._last)}

    def notices(self) -> list[str]:
        if not self.capped_frames:
            return []
        return [f"floating window: {self.capped_frames} frame(s) needed a mask wider than the cap "
                f"({self.window.cap_pct:g} % of the width); content in front still touches the frame edge there "
                "(lower --parallax-front, or grade those shots with --shots)"]

    def __call__(self, records: Iterable[DisparityRecord]) -> Iterator[DisparityRecord]:
        pending: deque[tuple[DisparityRecord, list[float]]] = deque()
        for rec in records:
            if pending and rec.new_shot:  # a cut: the shot before it is released with its own targets only
                while pending:
                    yield self._release(pending)
            pending.append((rec, self._targets(rec)))
            if len(pending) > self.lookahead:
                yield self._release(pending)
        while pending:
            yield self._release(pending)

    def _targets(self, rec: DisparityRecord) -> list[float]:
        floating = self.window.floating
        if self.grading:
            from ..grading import frame_time

            entry = self.grading.entry(rec.state["shots"]["shot"], frame_time(rec.frame, self.fps))
            floating = entry.floating_window or floating if entry is not None else floating
        if floating == "off":
            return [0.0, 0.0]
        width = int(rec.disparity.shape[-1])
        targets, capped = edge_targets(rec.disparity, self.window.cap_pct / 100 * width)
        self.capped_frames += capped
        return targets

    def _release(self, pending: deque[tuple[DisparityRecord, list[float]]]) -> DisparityRecord:
        head = pending[0][0]
        rate = self.window.rate_pct / 100 * int(head.disparity.shape[-1]) / self.fps  # pixels per frame
        # upper envelope of the coming targets with slope `rate`: the width is there before the content
        envelope = [max(t[side] - k * rate for k, (_, t) in enumerate(pending)) for side in (0, 1)]
        pending.popleft()
        if head.new_shot or self._last is None:
            widths = [max(0.0, e) for e in envelope]
        else:
            widths = [min(last + rate, max(last - rate, e, 0.0)) for last, e in zip(self._last, envelope, strict=True)]
        self._last = widths
        return replace(head, state={**head.state, "window": self.state()})


def window_widths(state: dict) -> tuple[float, float]:
    """The (left, right) widths in pixels of a record's state (0, 0 without a floating window)."""
    last = (state.get("window") or {}).get("last")
    return (0.0, 0.0) if last is None else (float(last[0]), float(last[1]))


def _mask(view, columns: slice, partial: int, keep: float, torch_tensor: bool):
    """``view`` with ``columns`` black and column ``partial`` scaled by ``keep`` (rounded half up)."""
    view = view.clone() if torch_tensor else view.copy()
    view[:, columns] = 0
    if 0 <= partial < view.shape[1] and keep < 1:
        col = view[:, partial]
        scaled = col.float() * keep + 0.5 if torch_tensor else col.astype(np.float32) * np.float32(keep) + 0.5
        view[:, partial] = scaled.to(view.dtype) if torch_tensor else scaled.astype(view.dtype)
    return view


def apply_window(left, right, widths: tuple[float, float]):
    """(left, right) views with the floating window: a band of ``widths[0]`` pixels over the left eye's left
    edge, ``widths[1]`` over the right eye's right edge; a fractional width darkens the next column in part.
    Views: (H, W, 3) numpy arrays or torch tensors, uint8 or uint16; unmasked views are returned as they are."""
    torch_tensor = hasattr(left, "detach")
    width = int(left.shape[1])
    w_left, w_right = (min(float(w), width) for w in widths)
    if w_left > 0:
        full = math.floor(w_left)
        left = _mask(left, slice(0, full), full, 1.0 - (w_left - full), torch_tensor)
    if w_right > 0:
        full = math.floor(w_right)
        right = _mask(right, slice(width - full, width), width - full - 1, 1.0 - (w_right - full), torch_tensor)
    return left, right


class WindowMask:
    """The render half: StereoFrames (numpy or device) in, the same with the floating window applied."""

    def __call__(self, frames: Iterable) -> Iterator:
        for item in frames:
            widths = window_widths(item.state)
            if widths == (0.0, 0.0):
                yield item
                continue
            left, right = apply_window(item.left, item.right, widths)
            yield replace(item, left=left, right=right)
