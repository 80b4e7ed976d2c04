"""The output plan of one conversion: what source info and settings imply for the files to write."""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

from .config import ConvertConfig
from .encoders import Encoder
from .encoders import get as get_encoder
from .io.containers import container_format, stereo_tag
from .io.segments import EncodeSettings, even_size
from .io.source_meta import SourceMeta, output_colour
from .io.types import IMAGE_TIME_BASE, SourceInfo
from .layouts import Layout
from .layouts import get as get_layout

H264_MAX_MACROBLOCKS = 36864  # level 5.2: the largest picture (e.g. 4096x2304) most H.264 decoders take
HEVC_MAX_LUMA_SAMPLES = 8_912_896  # HEVC level 5.x (4096x2176); larger pictures need level 6 (8K players)


@dataclass(frozen=True)
class OutputPlan:
    layout: Layout
    container: str
    outputs: list[Path]
    encode: EncodeSettings
    warnings: list[str] = field(default_factory=list)  # one line each, for the user
    meta: SourceMeta | None = None  # the source's signal description (None for images)


def output_paths(dst: Path, cfg: ConvertConfig) -> list[Path]:
    """The file(s) a conversion to ``dst`` writes (one, or the ``_L``/``_R`` files of two-stream)."""
    return get_layout(cfg.output.layout).configured(cfg.output).output_paths(dst, container_format(dst))


def plan_output(info: SourceInfo, dst: Path, cfg: ConvertConfig, meta: SourceMeta | None = None) -> OutputPlan:
    """Encoder settings (size, pixel format, time base, rate, stereo tag, colour, pixel aspect) for ``info``
    converted with ``cfg``; ``meta``: the source's signal description (None for images)."""
    out = cfg.output
    meta = meta or SourceMeta()
    layout = get_layout(out.layout).configured(out)
    encoder = get_encoder(out.codec)
    container = container_format(dst)
    pix_fmt = encoder.pix_fmt(info.bit_depth, out.pix_fmt)
    width, height = even_size(*layout.packed_size(info.width, info.height), pix_fmt)
    time_base = info.time_base or IMAGE_TIME_BASE
    if info.fps:
        rate = Fraction(info.fps).limit_denominator(1001)
    else:
        rate = None if info.time_base else Fraction(25)
    tag = stereo_tag(layout, container) if out.stereo_metadata else None
    colour = output_colour(meta.colour, info.height)
    options = encoder.hdr_options(meta.mastering, meta.light_level) if colour.is_hdr else {}
    settings = EncodeSettings(codec=out.codec, crf=out.crf, preset=out.preset, pix_fmt=pix_fmt, width=width,
                              height=height, time_base=time_base, rate=rate, streams=layout.streams,
                              stereo_mode=tag, colour=colour, sar=layout.sample_aspect(meta.sar),
                              options=tuple(options.items()))
    warnings = [w for w in (_level_warning(encoder, layout, width, height),
                            _hdr_warning(encoder, colour, pix_fmt)) if w]
    return OutputPlan(layout, container, layout.output_paths(dst, container), settings, warnings,
                      None if meta == SourceMeta() else meta)


def _level_warning(encoder: Encoder, layout: Layout, width: int, height: int) -> str | None:
    """Pictures beyond what common decoders take play nowhere but on a few 8K-capable devices."""
    hevc = encoder.name in ("libx265", "hevc_nvenc")
    if encoder.name in ("libx264", "h264_nvenc"):
        too_big = ((width + 15) // 16) * ((height + 15) // 16) > H264_MAX_MACROBLOCKS
    elif hevc:
        too_big = width * height > HEVC_MAX_LUMA_SAMPLES
    else:
        return None
    if not too_big:
        return None
    half = {"sbs-full": "sbs-half", "tb-full": "tb-half"}.get(layout.name)
    fixes = ([f"--layout {half}"] if half else []) + ([] if hevc else ["--codec libx265 (for 8K-capable headsets)"])
    return (f"{width}x{height} {'HEVC' if hevc else 'H.264'} needs level 6, which most devices cannot decode"
            + (f"; for wide playback use {' or '.join(fixes)}" if fixes else ""))


def _hdr_warning(encoder: Encoder, colour, pix_fmt: str) -> str | None:
    if colour.is_hdr and "10" not in pix_fmt:
        return (f"HDR source written as 8-bit {encoder.name} (tagged, but it will band): use --codec libx265 "
                "to keep 10 bits")
    return None
