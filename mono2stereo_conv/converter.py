"""Frames in, stereo frames out: the processing core shared by the Python API and the file engine.

No file I/O happens here. The caller owns the device (``ConvertConfig.device``) and progress reporting.
The path of one frame is :meth:`StereoConverter.process`, read top-down; the stages are in
:mod:`mono2stereo_conv.stages`, their device twins in :mod:`mono2stereo_conv.torchpath` (chosen by
``ConvertConfig.synthesis.backend``: see :attr:`StereoConverter.uses_torch_path`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from .config import ConvertConfig, build_config
from .depth.base import DepthSource
from .io.reader import Frame, SourceInfo
from .io.segments import EncodeSettings
from .layouts import Layout
from .layouts import get as get_layout
from .stages import (
    DepthStage,
    DepthStatistics,
    DisparityMapping,
    DisparityRecord,
    ShotDetector,
    StereoFrame,
    ViewSynthesis,
)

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

    # -- set-up -----------------------------------------------------------------------------------------
    @property
    def device(self) -> str:
        from .devices import resolve_device

        return str(resolve_device(self.config.device))

    @property
    def depth_source(self) -> DepthSource:
        if self._depth is None:
            from .depth import create_depth_source

            self._depth = create_depth_source(self.config.depth, device=self.device)
            if self.uses_torch_path and hasattr(self._depth, "keep_on_device"):
                self._depth.keep_on_device = True  # the torch path reads the maps where the model left them
        return self._depth

    @property
    def uses_torch_path(self) -> bool:
        """Whether the frames go through the torch path: ``synthesis.backend`` torch, or auto on a CUDA device (not
        with the temporal fill, which runs on the numpy path)."""
        backend = self.config.synthesis.backend
        if backend == "auto":
            if self.config.fill.method == "temporal":
                return False
            from .devices import resolve_device

            return resolve_device(self.config.device).type == "cuda"
        return backend == "torch"

    def load(self) -> None:
        """Resolve and load every model now (so that missing weights fail before any output is written)."""
        if self._loaded:
            return
        self.depth_source.load()
        if self._filler is None:
            self._filler = self._make_filler()
        self._loaded = True

    def _make_filler(self):
        fill = self.config.fill
        if fill.method in ("fast", "temporal"):
            return fill.method  # the temporal fill is a synthesis stage of its own (stages.temporal)
        from .devices import low_precision_dtype, resolve_device
        from .inpaint import Mono2StereoInpainter

        device = resolve_device(self.config.device)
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
                from_index: int = 0) -> Iterator[DisparityRecord]:
        """The stateful half of :meth:`process`: depth -> shots -> statistics -> mapping (the comfort model's
        rate limits carry state from frame to frame, so a unit's warm-up frames go through it too).

        Frames with a display index below ``from_index`` go through the depth source only (their records are
        dropped before the shot detector), so that a run starting mid-video can feed the source the same
        batches as a run from the start.
        """
        if self._info is None:
            raise RuntimeError("call start(info) before process()")
        cfg, state, size = self.config, state or {}, (self._info.height, self._info.width)
        depth, mapping, _ = self._backend_stages()
        records = depth(self.depth_source)(frames)
        if from_index:
            records = (r for r in records if r.frame.index >= from_index)
        records = ShotDetector(cfg.temporal.cut_threshold, state.get("shots"))(records)
        records = DepthStatistics(cfg.temporal, state.get("statistics"),
                                  zero_percentile=cfg.stereo.zero_percentile)(records)
        return mapping(cfg.stereo, size, state.get("mapping"))(records)

    def render(self, records: Iterable[DisparityRecord], *, state: dict | None = None,
               emit_from: int = 0) -> Iterator[StereoFrame]:
        """The per-frame half of :meth:`process`: synthesis (stateless but for the filler; the temporal fill also
        takes the analysis ``state`` before the first record and emits from display index ``emit_from``)."""
        if self._info is None:
            raise RuntimeError("call start(info) before process()")
        if self.config.fill.method == "temporal" and not isinstance(self._filler, str | type(None)):
            raise ValueError("a filler object cannot be combined with fill.method 'temporal'")
        if self._filler == "temporal":
            from .stages.temporal import TemporalViewSynthesis

            return TemporalViewSynthesis(self.config.stereo, self.config.fill, state, emit_from)(records)
        _, _, synthesis = self._backend_stages()
        return synthesis(self.config.stereo, self._filler)(records)

    def _backend_stages(self):
        """The depth, mapping and synthesis stage factories of the configured backend (numpy, or the torch
        twins in :mod:`mono2stereo_conv.torchpath`, whose records hold device tensors)."""
        if not self.uses_torch_path:
            return DepthStage, DisparityMapping, ViewSynthesis
        from .devices import resolve_device
        from .torchpath.stages import DeviceDepthStage, TorchDisparityMapping, TorchViewSynthesis

        device, batch = resolve_device(self.config.device), self.config.depth.batch_size
        return (lambda source: DeviceDepthStage(source, device),
                lambda stereo, size, state: TorchDisparityMapping(stereo, size, device, state),
                lambda stereo, filler: TorchViewSynthesis(stereo, filler, batch_size=batch))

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
            yield out.to_numpy() if self.uses_torch_path else out

    def pictures(self, item: Any, layout: Layout, settings: EncodeSettings) -> list:
        """What the segment encoder takes for one output of :meth:`process`: the layout's RGB picture(s), or on the
        torch path encoder-ready frames converted on the device (``torchpath.output.device_pictures``)."""
        anaglyph = self.config.output.anaglyph
        if self.uses_torch_path:
            from .torchpath.output import device_pictures

            return device_pictures(item, layout, settings, anaglyph_method=anaglyph)
        return layout.pack(item.left, item.right, anaglyph_method=anaglyph)

    def encode_settings(self, settings: EncodeSettings) -> tuple[EncodeSettings, str | None]:
        """The planned encoder settings for this converter's path: on the torch path on CUDA, the NVENC twin of a
        software encoder when it opens (else unchanged, with the warning why)."""
        if not self.uses_torch_path:
            return settings, None
        from .devices import resolve_device
        from .torchpath.output import prefer_nvenc

        return prefer_nvenc(settings, resolve_device(self.config.device))

    def pack(self, out: StereoFrame) -> np.ndarray:
        """The packed output picture of ``out`` in the configured layout (two-stream: not packable)."""
        o = self.config.output
        layout = get_layout(o.layout).configured(o)
        if layout.streams != 1:
            raise ValueError(f"layout {o.layout!r} does not pack into one frame")
        return layout.pack(out.left, out.right, anaglyph_method=o.anaglyph)[0]
