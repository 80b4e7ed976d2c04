"""The synthesis backend of a conversion, chosen once (:func:`choose_backend`): numpy on the CPU, or torch on a device.

A backend owns what differs between the two paths: the depth, mapping and synthesis stages, the output handed to the
Python API (numpy :class:`~mono2stereo_conv.stages.StereoFrame`) and to the encoder (pictures), the encoder choice
(NVENC on CUDA), how a depth source is set up for it, and whether frames may stay uint16 (high bit depth).
``ConvertConfig.synthesis.backend``: ``"numpy"``, ``"torch"`` (any device, the CPU included) or ``"auto"`` (torch
when the device is CUDA, but numpy for the temporal fill). ``device`` is where the models run on either backend
(``ConvertConfig.device`` resolved).
"""

from __future__ import annotations

from typing import Any

from .config import ConvertConfig
from .depth.base import DepthSource
from .io.segments import EncodeSettings
from .layouts import Layout
from .stages import DepthStage, DisparityMapping, ViewSynthesis

__all__ = ["Backend", "NumpyBackend", "TorchBackend", "choose_backend"]


class Backend:
    """The numpy backend's behaviour; :class:`TorchBackend` overrides it for the device path.

    Attributes:
        name: ``"numpy"`` or ``"torch"``.
        device: the resolved ``torch.device`` the models run on.
        on_device: whether frames, maps and views are device tensors between upload and packing.
        eight_bit_only: None when the frames may stay uint16 (the fast fill), else why they are 8-bit.
    """

    name = "numpy"
    on_device = False
    eight_bit_only: str | None = None

    def __init__(self, device: Any, batch_size: int = 1):
        self.device = device
        self.batch_size = batch_size

    def prepare_source(self, source: DepthSource) -> DepthSource:
        """The depth source set up for this backend (the torch backend asks it to keep its maps on the device)."""
        return source

    def depth_stage(self, source: DepthSource):
        return DepthStage(source)

    def mapping_stage(self, stereo, frame_size: tuple[int, int], state: dict | None):
        return DisparityMapping(stereo, frame_size, state)

    def synthesis_stage(self, stereo, filler):
        return ViewSynthesis(stereo, filler)

    def to_host(self, out):
        """An output of the synthesis stage as a numpy ``StereoFrame`` (the Python API's type)."""
        return out

    def pictures(self, out, layout: Layout, settings: EncodeSettings, *, anaglyph_method: str) -> list:
        """What the segment encoder takes for one output: the layout's picture(s)."""
        return layout.pack(out.left, out.right, anaglyph_method=anaglyph_method)

    def encode_settings(self, settings: EncodeSettings) -> tuple[EncodeSettings, str | None]:
        """The planned encoder settings for this backend and a warning, or None."""
        return settings, None


class NumpyBackend(Backend):
    """The numpy path (:mod:`mono2stereo_conv.stages`): numpy frames and maps, the numba warp kernel and the numpy
    fast fill on the CPU, whatever device the models run on."""


class TorchBackend(Backend):
    """The torch path (:mod:`mono2stereo_conv.torchpath`): one upload per depth batch, the disparity map and the
    views on the device, packing and the RGB -> YUV conversion there, one download per packed frame."""

    name = "torch"
    on_device = True
    eight_bit_only = "the torch synthesis path (synthesis.backend torch, or auto on CUDA)"

    def prepare_source(self, source: DepthSource) -> DepthSource:
        if source.can_keep_on_device:
            source.keep_on_device = True  # the torch path reads the maps where the model left them
        return source

    def depth_stage(self, source: DepthSource):
        from .torchpath.stages import DeviceDepthStage

        return DeviceDepthStage(source, self.device)

    def mapping_stage(self, stereo, frame_size: tuple[int, int], state: dict | None):
        from .torchpath.stages import TorchDisparityMapping

        return TorchDisparityMapping(stereo, frame_size, self.device, state)

    def synthesis_stage(self, stereo, filler):
        from .torchpath.stages import TorchViewSynthesis

        return TorchViewSynthesis(stereo, filler, batch_size=self.batch_size)

    def to_host(self, out):
        return out.to_numpy()

    def pictures(self, out, layout: Layout, settings: EncodeSettings, *, anaglyph_method: str) -> list:
        from .torchpath.output import device_pictures

        return device_pictures(out, layout, settings, anaglyph_method=anaglyph_method)

    def encode_settings(self, settings: EncodeSettings) -> tuple[EncodeSettings, str | None]:
        from .torchpath.output import prefer_nvenc

        return prefer_nvenc(settings, self.device)


def choose_backend(config: ConvertConfig) -> Backend:
    """The backend ``config`` asks for, with ``config.device`` resolved once (``"auto"``: CUDA when present). The
    temporal fill has no torch twin: ``auto`` picks numpy for it (``torch`` with it is refused by the config's own
    validation, :class:`~mono2stereo_conv.config.ConvertConfig`)."""
    from .devices import resolve_device

    device = resolve_device(config.device)
    backend, temporal = config.synthesis.backend, config.fill.method == "temporal"
    on_device = backend == "torch" or (backend == "auto" and device.type == "cuda" and not temporal)
    return (TorchBackend if on_device else NumpyBackend)(device, config.depth.batch_size)
