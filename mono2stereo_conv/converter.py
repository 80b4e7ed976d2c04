"""Frames in, stereo frames out: the processing core shared by the Python API and the file engine.

No file I/O happens here. The caller owns the device (``ConvertConfig.device``) and progress reporting.
The path of one frame is :meth:`StereoConverter.process`, read top-down; the stages are in
:mod:`mono2stereo_conv.stages`, their device twins in :mod:`mono2stereo_conv.torchpath` (chosen by
chosen once as :attr:`StereoConverter.backend`, :mod:`mono2stereo_conv.backend`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from .backend import Backend, choose_backend
from .config import ConvertConfig, build_config
from .depth.base import DepthSource
from .io.types import Frame, SourceInfo
from .io.segments import EncodeSettings
from .layouts import Layout
from .layouts import get as get_layout
from .grading import Grading
from .stages import DepthRecord, DepthStatistics, DisparityRecord, ShotDetector, StereoFrame
from .stages.window import FloatingWindow, WindowMask

__all__ = ["ResumePlan", "StereoConverter", "StereoFrame", "as_rgb_uint8"]


@dataclass(frozen=True)
class ResumePlan:
    """Where a resumed run decodes from (display ``index``, ``pts``), the state to start the stages with, and the
    first display index it outputs (``emit_from``)."""

    index: int
    pts: int | None
    state: dict | None
    emit_from: int


def as_rgb_uint8(image: Any, index: int = 0) -> np.ndarray:
    """Accept (H, W, 3) uint8 numpy/torch, or float in [0, 1]; return a contiguous uint8 numpy array."""
    if hasattr(image, "detach"):
        image = image.detach().cpu().numpy()
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"frame {index}: expected an (H, W, 3) RGB image, got shape {arr.shape}")
    if arr.dtype == np.uint8:
        return np.ascontiguousarray(arr)
    if np.issubdtype(arr.dtype, np.floating):
        if not np.isfinite(arr).all():
            raise ValueError(f"frame {index}: has non-finite values")
        return np.clip(np.rint(arr * 255.0), 0, 255).astype(np.uint8)
    raise ValueError(f"frame {index}: expected uint8 or float in [0, 1], got {arr.dtype}")


class StereoConverter:
    """Turn a stream of left frames into stereo pairs.

    Args:
        config: the settings (defaults when None); or pass ``preset=`` and keyword overrides to
            :func:`~mono2stereo_conv.config.build_config` yourself.
        depth_source: use this source instead of the one ``config.depth`` names (for instance an
            :class:`~mono2stereo_conv.depth.file_source.ArrayDepthSource`, or a preloaded model).
        filler: a hole filler object (``filler(left, warped, holes, *, new_shot) -> filled``) instead of
            the one ``config.fill`` names.

    Example:
        >>> conv = StereoConverter(build_config(overrides={"depth": {"source": "file", "path": "d.mp4"}}))
        >>> for out in conv.convert(frames):    # frames: iterable of (H, W, 3) uint8
        ...     sbs = conv.pack(out)
    """

    def __init__(self, config: ConvertConfig | None = None, *, depth_source: DepthSource | None = None,
                 filler: Any = None):
        self.config = config or build_config()
        self._depth = depth_source
        self._filler = filler
        self._info: SourceInfo | None = None
        self._loaded = False
        self._backend: Backend | None = None
        self._window: FloatingWindow | None = None  # the floating-window stage of the running video

    # -- set-up -----------------------------------------------------------------------------------------
    @property
    def backend(self) -> Backend:
        """The numpy or torch backend of this converter, chosen once from the config (:func:`choose_backend`)."""
        if self._backend is None:
            self._backend = choose_backend(self.config)
        return self._backend

    @property
    def device(self) -> str:
        return str(self.backend.device)

    @property
    def depth_source(self) -> DepthSource:
        if self._depth is None:
            from .depth import create_depth_source

            self._depth = self.backend.prepare_source(create_depth_source(self.config.depth, device=self.device))
        return self._depth

    @property
    def uses_torch_path(self) -> bool:
        """Whether the frames go through the torch path (``backend.on_device``)."""
        return self.backend.on_device

    def load(self) -> None:
        """Resolve and load every model now (so that missing weights fail before any output is written)."""
        if self._loaded:
            return
        self.depth_source.load()
        if self._filler is None:
            self._filler = self._make_filler()
        self._loaded = True

    def sharing_filler(self, config: ConvertConfig) -> StereoConverter:
        """A converter of ``config`` (the same settings with another depth file) that reuses this converter's
        loaded hole filler (a diffusion model loads once for a batch with a depth file per input)."""
        self.load()
        return StereoConverter(config, filler=self._filler)

    def _make_filler(self):
        fill = self.config.fill
        if fill.method in ("fast", "temporal"):
            return fill.method  # the temporal fill is a synthesis stage of its own (stages.temporal)
        from .devices import low_precision_dtype
        from .inpaint import Mono2StereoInpainter

        device = self.backend.device
        return Mono2StereoInpainter.from_pretrained(weights_dir=self.config.depth.weights_dir, fill=fill,
                                                    device=str(device), dtype=low_precision_dtype(device),
                                                    revisions=dict(self.config.depth.revisions))

    def start(self, info: SourceInfo, *, resume_index: int = 0, resume_time: Fraction | None = None) -> None:
        """Begin a video (at display index ``resume_index`` when resuming; ``resume_time``: that frame's
        presentation time in seconds, when known, so that a depth file can seek to it)."""
        self.load()
        self.depth_source.start(info)
        if resume_index:
            self.depth_source.seek(resume_index, resume_time)
        self._info = info

    # -- processing ----------------------------------------------------------------------------------------
    def process(self, frames: Iterable[Frame], state: dict | None = None, *,
                emit_from: int = 0) -> Iterator[StereoFrame]:
        """Stream decoded frames through every stage, in display order.

        Call :meth:`start` first. ``state`` is the ``StereoFrame.state`` of the last frame before ``frames``
        (resume), or the ``state`` of a :meth:`resume_plan`; None starts the video afresh. Frames before display
        index ``emit_from`` are context only (a resume plan's look-back): nothing is output for them. Output lags
        input by the statistics' look-ahead window (and the temporal fill's); everything is flushed at the end.
        """
        return self.render(self.analyse(frames, state), state=state, emit_from=emit_from)

    def resume_plan(self, state: dict | None, index: int, pts: int | None) -> ResumePlan:
        """Where a run that continues after the output ``state`` (the last finished frame's; its successor has
        display index ``index`` and pts ``pts``) starts decoding: at ``index`` itself, or for the temporal fill at
        the first frame of its look-back, with the analysis state before it."""
        lookback = (state or {}).get("temporal_fill")
        if lookback is None or self.config.fill.method != "temporal":
            return ResumePlan(index, pts, state, index)
        return ResumePlan(int(lookback["index"]), lookback["pts"], lookback["state"], index)

    def analyse(self, frames: Iterable[Frame], state: dict | None = None, *,
                from_index: int = 0, first_shot: int = 0) -> Iterator[DisparityRecord]:
        """The stateful half of :meth:`process`: depth -> shots -> statistics -> mapping -> floating window (the
        comfort model's and the window's rate limits carry state from frame to frame, so a unit's warm-up frames
        go through them too).

        Frames with a display index below ``from_index`` go through the depth source only (their records are
        dropped before the shot detector), so that a run starting mid-video can feed the source the same
        batches as a run from the start. ``first_shot``: the film's number of the shot the frames start in
        (a cluster unit), so that ``--shots`` entries by shot number find their shots.
        """
        if self._info is None:
            raise RuntimeError("call start(info) before process()")
        state, size = state or {}, (self._info.height, self._info.width)
        records = self.backend.depth_stage(self.depth_source)(frames)
        if from_index:
            records = (r for r in records if r.frame.index >= from_index)
        return self._comfort(records, state, size, first_shot)

    def _comfort(self, records: Iterable[DepthRecord], state: dict, size: tuple[int, int],
                 first_shot: int = 0, *, window: bool = True) -> Iterator[DisparityRecord]:
        """Shots -> statistics -> mapping -> floating window (unless ``window`` is False) of depth records, from
        ``state`` (a resume state, or {} afresh); ``first_shot`` as in :meth:`analyse`."""
        cfg = self.config
        records = ShotDetector(cfg.temporal.cut_threshold, state.get("shots"), first_shot)(records)
        records = DepthStatistics(cfg.temporal, state.get("statistics"),
                                  zero_percentile=cfg.stereo.zero_percentile)(records)
        mapper = self.backend.mapping_stage(cfg.stereo, size, state.get("mapping"))
        mapper.grading, mapper.fps = Grading(cfg.grading), self._info.fps
        records = mapper(records)
        if not window:
            return records
        self._window = FloatingWindow(cfg.window, cfg.stereo, self._info.fps, state.get("window"), cfg.grading)
        return self._window(records)

    def process_stills(self, frames: Iterable[Frame]) -> Iterator[StereoFrame]:
        """Each frame is a picture of its own (photos): :meth:`process` with nothing carried between frames.

        Call :meth:`start` first. The depth source sees consecutive frames of one size in batches (one model call
        each, so sort the frames by size); shots, statistics, mapping and synthesis start afresh for every frame,
        which may have any size. Outputs come in input order, one per frame. A photo has no floating window (its
        bands follow content over time; a still's frame edges are the photographer's).
        """
        if self._info is None:
            raise RuntimeError("call start(info) before process_stills()")
        for record in self.backend.depth_stage(self.depth_source)(frames):
            yield from self.render(self._comfort(iter([record]), {}, record.frame.rgb.shape[:2], window=False))

    def render(self, records: Iterable[DisparityRecord], *, state: dict | None = None,
               emit_from: int = 0) -> Iterator[StereoFrame]:
        """The per-frame half of :meth:`process`: synthesis (stateless but for the filler; the temporal fill also
        takes the analysis ``state`` before the first record and emits from display index ``emit_from``) and the
        floating window's bands (widths from the records' state)."""
        if self._info is None:
            raise RuntimeError("call start(info) before process()")
        if self.config.fill.method == "temporal" and not isinstance(self._filler, str | type(None)):
            raise ValueError("a filler object cannot be combined with fill.method 'temporal'")
        if self._filler == "temporal":
            from .stages.temporal import TemporalViewSynthesis

            views = TemporalViewSynthesis(self.config.stereo, self.config.fill, state, emit_from)(records)
        else:
            views = self.backend.synthesis_stage(self.config.stereo, self._filler)(records)
        return WindowMask()(views)

    def notices(self) -> list[str]:
        """What the user should know about the last video's stages (the floating window's cap)."""
        return self._window.notices() if self._window is not None else []

    def eight_bit_reason(self) -> str | None:
        """Why this converter takes 8-bit frames only (None: the numpy path with the fast fill keeps uint16)."""
        if self.backend.eight_bit_only:
            return self.backend.eight_bit_only
        if self.config.fill.method != "fast":
            return f"the {self.config.fill.method} filler"
        return None

    def convert(self, frames: Iterable[Any]) -> Iterator[StereoFrame]:
        """Python API: iterate (H, W, 3) RGB frames (numpy or torch; uint8 or float in [0, 1])."""
        it = (Frame(rgb=as_rgb_uint8(img, i), index=i) for i, img in enumerate(frames))
        head = next(it, None)
        if head is None:
            return
        h, w = head.rgb.shape[:2]
        self.start(SourceInfo(path="<frames>", width=w, height=h, frame_count=None, fps=None, time_base=None))

        def same_size() -> Iterator[Frame]:
            yield head
            for f in it:
                if f.rgb.shape[:2] != (h, w):
                    raise ValueError(f"frame {f.index}: size {f.rgb.shape[1]}x{f.rgb.shape[0]} differs from {w}x{h}")
                yield f

        for out in self.process(same_size()):
            yield self.backend.to_host(out)

    def pictures(self, item: Any, layout: Layout, settings: EncodeSettings) -> list:
        """What the segment encoder takes for one output of :meth:`process` (:meth:`Backend.pictures`)."""
        return self.backend.pictures(item, layout, settings, anaglyph_method=self.config.output.anaglyph)

    def encode_settings(self, settings: EncodeSettings) -> tuple[EncodeSettings, str | None]:
        """The planned encoder settings for this converter's path: on the torch path on CUDA, the NVENC twin of a
        software encoder when it opens (else unchanged, with the warning why)."""
        return self.backend.encode_settings(settings)

    def pack(self, out: StereoFrame) -> np.ndarray:
        """The packed output picture of ``out`` in the configured layout (two-stream: not packable)."""
        o = self.config.output
        layout = get_layout(o.layout).configured(o)
        if layout.streams != 1:
            raise ValueError(f"layout {o.layout!r} does not pack into one frame")
        return layout.pack(out.left, out.right, anaglyph_method=o.anaglyph)[0]
