"""The torch twins of the depth, mapping and synthesis stages: frames stay on one device from upload to packing.

    decode (Frame, numpy)
      -> DeviceDepthStage     one upload per depth batch; DeviceFrame = Frame + its (H, W, 3) uint8 device tensor;
                              the depth source reads the device batch when it accepts tensors
      -> shots, statistics    unchanged (they read the numpy frame's cut probe and the small numpy disparity map)
      -> TorchDisparityMapping  bilinear resize to the frame and the StereoMapper arithmetic, on the device
      -> TorchViewSynthesis   batched forward warp (the torch warp core) and hole fill, ``batch_size`` frames a call
      -> DeviceStereoFrame    left/right/disparity as device tensors (pack and colour conversion: :mod:`.output`)

Records keep the ``state`` of the numpy path unchanged, frame by frame, so resuming is exact on either path.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ..config import StereoConfig
from ..depth.base import DepthSource, DisparityFrame
from ..io.types import Frame
from ..stages.records import DepthRecord, DisparityRecord, StatsRecord, StereoFrame
from ..stages.depth import DepthStage
from ..stages.mapping import DisparityMapping
from ..synthesis import symmetric_views
from ..synthesis.strength import ComfortMap, ScaleStats, StereoMapper
from ..synthesis.warp import DEFAULT_EDGE_THRESHOLD, DEFAULT_SNAP_RADIUS, warp_core, snap_depth_edges
from .fast_fill import fast_fill_batch


@dataclass
class DeviceFrame(Frame):
    """A decoded frame and its copy on the device: ``device_rgb`` (H, W, 3) uint8 tensor."""

    device_rgb: torch.Tensor | None = None


@dataclass(frozen=True)
class DeviceStereoFrame:
    """One output of the torch path: (H, W, 3) uint8 ``left``/``right`` and (H, W) float32 ``disparity`` tensors."""

    frame: Frame
    left: torch.Tensor
    right: torch.Tensor
    disparity: torch.Tensor
    state: dict

    @property
    def index(self) -> int:
        return self.frame.index

    def to_numpy(self) -> StereoFrame:
        """The same output as a numpy :class:`~mono2stereo_conv.stages.StereoFrame` (one download per view)."""
        return StereoFrame(self.frame, self.left.cpu().numpy(), self.right.cpu().numpy(),
                           self.disparity.cpu().numpy(), self.state)


class DeviceDepthStage(DepthStage):
    """Batches of ``source.batch_size`` frames: uploaded once to ``device``, predicted, passed on as DeviceFrames.

    A source with ``DepthSource.accepts_tensors`` on the same device gets the uploaded (B, H, W, 3) uint8 batch itself;
    any other source gets the numpy frames, as in :class:`~mono2stereo_conv.stages.DepthStage`.
    """

    def __init__(self, source: DepthSource, device: torch.device):
        super().__init__(source)
        self.device = torch.device(device)
        self.share_upload = source.accepts_tensors and source.device is not None \
            and torch.device(source.device) == self.device

    def _upload(self, batch: list[Frame]) -> torch.Tensor:
        host = torch.from_numpy(np.stack([f.rgb for f in batch]))
        if self.device.type == "cuda":
            host = host.pin_memory()
        return host.to(self.device, non_blocking=True)

    def _predict(self, batch: list[Frame]) -> Iterator[DepthRecord]:
        for f in batch:
            if f.rgb.dtype != np.uint8:
                raise ValueError(f"frame {f.index}: the torch path takes 8-bit RGB frames, got {f.rgb.dtype}")
            if f.rgb.shape != batch[0].rgb.shape:
                raise ValueError(f"frame {f.index}: size {f.rgb.shape} differs from frame {batch[0].index} "
                                 f"{batch[0].rgb.shape} in one depth batch")
        device_batch = self._upload(batch)
        inputs = device_batch if self.share_upload else [f.rgb for f in batch]
        preds = self.source.predict(inputs, [f.index for f in batch])
        if len(preds) != len(batch):
            raise RuntimeError(f"depth source {self.source.name} returned {len(preds)} maps for {len(batch)} frames")
        for i, (frame, pred) in enumerate(zip(batch, preds, strict=True)):
            if not isinstance(pred, DisparityFrame):
                raise TypeError(f"depth source returned {type(pred).__name__}, expected DisparityFrame")
            yield DepthRecord(DeviceFrame(frame.rgb, frame.index, frame.pts, frame.time_base, device_batch[i]), pred)


def map_disparity(raw: torch.Tensor, stats: ScaleStats, mapper: StereoMapper, plan: ComfortMap) -> torch.Tensor:
    """``StereoMapper.__call__`` on a (H, W) float32 tensor on any device (:meth:`StereoMapper.map_tensor`)."""
    return mapper.map_tensor(raw, stats, plan)


class TorchDisparityMapping(DisparityMapping):
    """:class:`~mono2stereo_conv.stages.DisparityMapping` on the device: records carry (H, W) float32 tensors.

    The comfort model and its rate limits (and so the resume state) are the numpy stage's; only the per-pixel
    map runs on ``device``. The source's map is taken from ``DisparityFrame.device_disparity`` when the source
    left it on the device, otherwise the (small, model-resolution) numpy map is uploaded; the bilinear resize
    (half-pixel centres, as OpenCV's INTER_LINEAR) runs on the device too.
    """

    def __init__(self, stereo: StereoConfig, frame_size: tuple[int, int], device: torch.device,
                 state: dict | None = None):
        super().__init__(stereo, (int(frame_size[0]), int(frame_size[1])), state)
        self.device = torch.device(device)

    def map(self, rec: StatsRecord) -> torch.Tensor:
        raw = rec.raw.device_disparity
        if raw is None or raw.device != self.device:
            raw = torch.from_numpy(rec.raw.disparity).to(self.device)
        raw = raw.to(torch.float32)
        if tuple(raw.shape) != self.frame_size:
            raw = F.interpolate(raw[None, None], self.frame_size, mode="bilinear", align_corners=False)[0, 0]
        width = self.frame_size[1]
        return map_disparity(raw, rec.stats, self._mapper(width), self.comfort(rec, width))


def warp_batch(images: torch.Tensor, disparity: torch.Tensor, *, edge_threshold: float = DEFAULT_EDGE_THRESHOLD,
               snap_radius: int = DEFAULT_SNAP_RADIUS) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``forward_warp(..., return_depth_order=True)`` of a (B, H, W, 3) uint8 batch by (B, H, W) float32, through
    the torch warp core on every device (the CPU's numba kernel computes the same bits)."""
    disparity = snap_depth_edges(disparity, float(edge_threshold), int(snap_radius))
    warped, holes, depth = warp_core(images, disparity, float(edge_threshold))
    return warped.round_().clamp_(0, 255).to(torch.uint8), holes, depth


#: A batch filler: (left (B,H,W,3) uint8, its disparity (B,H,W) float32, warped, holes (B,H,W) bool, depth order
#: (B,H,W) float32, new_shot flags) -> filled (B,H,W,3) uint8.
BatchFiller = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, list[bool]],
                       torch.Tensor]


def fast_batch_filler(left, disparity, warped, holes, depth, new_shot):  # noqa: ARG001 - the BatchFiller signature
    # the views the warp was made from and their disparity: background colours read as synthesize_view does
    return fast_fill_batch(warped, holes, depth, left=left, disparity=disparity)


def no_fill(left, disparity, warped, holes, depth, new_shot):  # noqa: ARG001 - the BatchFiller signature
    return warped


def frame_filler(filler: Callable[..., np.ndarray]) -> BatchFiller:
    """Adapt a numpy filler ``filler(left, warped, holes, *, new_shot) -> filled`` (e.g. the Mono2Stereo
    inpainter, which moves its own conditioning to its device) to a BatchFiller, frame by frame in order."""

    def fill(left, disparity, warped, holes, depth, new_shot):  # noqa: ARG001 - the BatchFiller signature
        out = []
        for i, shot in enumerate(new_shot):
            result = filler(left[i].cpu().numpy(), warped[i].cpu().numpy(), holes[i].cpu().numpy(), new_shot=shot)
            if not isinstance(result, np.ndarray) or result.shape != tuple(left.shape[1:]) or result.dtype != np.uint8:
                raise ValueError(f"the filler {filler!r} must return a {tuple(left.shape[1:])} uint8 array, got "
                                 f"{getattr(result, 'shape', None)} {getattr(result, 'dtype', None)}")
            out.append(torch.from_numpy(result))
        return torch.stack(out).to(left.device)

    return fill


def batch_filler(filler: str | Callable[..., Any]) -> BatchFiller:
    """``"fast"``, ``"none"`` or a numpy filler callable -> a BatchFiller."""
    if filler == "fast":
        return fast_batch_filler
    if filler == "none":
        return no_fill
    if callable(filler):
        return frame_filler(filler)
    raise ValueError(f"fill must be 'fast', 'none' or a filler callable, got {filler!r}")


class TorchViewSynthesis:
    """:class:`~mono2stereo_conv.stages.ViewSynthesis` on the device, ``batch_size`` records per warp and fill.

    Symmetric stereo warps both eyes in one batch (:func:`~mono2stereo_conv.synthesis.symmetric_views`).
    ``new_shot`` reaches the filler for the first eye only, as on the numpy path.
    """

    def __init__(self, stereo: StereoConfig, filler: str | Callable[..., Any], batch_size: int = 4):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.stereo = stereo
        self.fill = batch_filler(filler)
        self.batch_size = batch_size

    def __call__(self, records: Iterable[DisparityRecord]) -> Iterator[DeviceStereoFrame]:
        pending: list[DisparityRecord] = []
        for rec in records:
            pending.append(rec)
            if len(pending) >= self.batch_size:
                yield from self._synthesise(pending)
                pending = []
        if pending:
            yield from self._synthesise(pending)

    def _synthesise(self, records: list[DisparityRecord]) -> Iterator[DeviceStereoFrame]:
        lefts = torch.stack([_device_rgb(rec.frame, rec.disparity.device) for rec in records])
        disparity = torch.stack([rec.disparity for rec in records])
        shots = [rec.new_shot for rec in records]
        with torch.no_grad():
            if not self.stereo.symmetric:
                rights = self._view(lefts, disparity, shots)
                views = list(zip(lefts, rights, strict=True))
            else:
                views = list(zip(*symmetric_views(lefts, disparity, shots, self._view, _mirror, _interleave),
                                 strict=True))
        for rec, (left, right) in zip(records, views, strict=True):
            yield DeviceStereoFrame(rec.frame, left, right, rec.disparity, rec.state)

    def _view(self, lefts: torch.Tensor, disparity: torch.Tensor, shots: list[bool]) -> torch.Tensor:
        warped, holes, depth = warp_batch(lefts, disparity)
        return self.fill(lefts, disparity, warped, holes, depth, shots)


def _mirror(batch: torch.Tensor) -> torch.Tensor:
    return batch.flip(2)


def _interleave(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.stack([a, b], dim=1).flatten(0, 1)


def _device_rgb(frame: Frame, device: torch.device) -> torch.Tensor:
    rgb = frame.device_rgb if isinstance(frame, DeviceFrame) and frame.device_rgb is not None else None
    if rgb is None:
        rgb = torch.from_numpy(frame.rgb)
    return rgb.to(device)
