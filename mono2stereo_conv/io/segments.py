"""Encoding stereo pictures into resumable Matroska segments.

Each segment is an independent encode (a fresh encoder, so it starts with a keyframe) of ``segment_frames``
frames, written to ``seg_NNNNN.mkv.tmp``, flushed, closed, fsync'ed and renamed; only then is it recorded in
the manifest. A crash loses at most the segment in progress. Frames keep their source timestamps (the encoder
time base is the source stream's), so joining is a plain remux (:mod:`.join`). Matroska stores times in
milliseconds, so the encoder's exact timestamps are also written beside each segment (``seg_NNNNN.ts.json``,
see :func:`timestamps_path`); the joiner uses them for outputs that keep the source's time base (MP4, MOV).

Pictures are RGB, (H, W, 3): uint8 (``rgb24``) or uint16 (``rgb48le``, 0..65535, for 10-bit output). They are
converted to the encoder's YUV format here with the output's matrix (BT.709 for HD, the source's when
tagged), in limited range, and the stream is tagged with the full colour description.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from ..encoders import get as get_encoder
from ..errors import OutputError
from ..util import replace_durably
from .source_meta import Colour

_RGB_FORMAT = {np.dtype(np.uint8): "rgb24", np.dtype(np.uint16): "rgb48le"}
MAX_DTS_LAG_FRAMES = 32  # deeper than any encoder's frame reordering (x264 and x265 allow at most 16 B-frames)


def repaired_dts(pts: int | None, dts: int | None, previous: int | None, max_lag: int | None) -> int | None:
    """The packet's DTS, or a valid one in place of an impossible one (None: leave the packet as it is).

    libx265 before its fix of August 2026 (x265 issue #781) computes the DTS of a stream flushed after fewer than
    three frames from uninitialised memory: a segment of one or two frames (a film's last, or a short resumed one)
    then fails to mux, at random (about one flush in thirty here). A DTS is impossible when it is after the
    PTS, not after the stream's previous DTS, or more than ``max_lag`` ticks before the PTS; it is then the PTS
    for a stream's first packet (no reordering yet) or the previous DTS + 1, when that is not after the PTS."""
    if pts is None or dts is None:
        return dts
    if dts <= pts and (previous is None or dts > previous) and (max_lag is None or dts >= pts - max_lag):
        return dts
    candidate = pts if previous is None else previous + 1
    return candidate if candidate <= pts else dts


@dataclass(frozen=True)
class EncodeSettings:
    """Encoder settings of every segment of one output.

    Attributes:
        width, height: size of each encoded picture (even for 4:2:0 formats; see :func:`even_size`).
        time_base: the source stream's time base; frame pts are passed through unchanged.
        rate: nominal frame rate (a hint for the encoder's rate control).
        streams: 1 (packed layouts) or 2 (two-stream: left, right).
        stereo_mode: Matroska stereo_mode tag of the segments.
        colour: the output's colour description (matrix of the RGB -> YUV conversion, and the stream's tags).
        sar: sample aspect ratio of the encoded pictures (None: square, untagged).
        options: codec options beyond quality and speed (HDR10 metadata), as (name, value) pairs.
    """

    codec: str
    crf: int
    preset: str
    pix_fmt: str
    width: int
    height: int
    time_base: Fraction
    rate: Fraction | None
    streams: int = 1
    stereo_mode: str | None = None
    colour: Colour = Colour()
    sar: Fraction | None = None
    options: tuple[tuple[str, str], ...] = ()


def timestamps_path(segment: Path) -> Path:
    """The exact (stream, pts, dts, duration) of every packet of ``segment``, in the encoder's time base."""
    return Path(segment).with_suffix(".ts.json")


def records_path(segment: Path) -> Path:
    """Per-frame records kept with ``segment`` ({display index: record}; the subtitle probe's), when any."""
    return Path(segment).with_suffix(".subs.json")


def even_size(width: int, height: int, pix_fmt: str) -> tuple[int, int]:
    """4:2:0 needs even sizes: odd sizes are padded by one replicated row/column (never cropped)."""
    if "420" in pix_fmt or "422" in pix_fmt:
        return width + (width % 2), height + (height % 2 if "420" in pix_fmt else 0)
    return width, height


def _pad_even(img: np.ndarray, width: int, height: int) -> np.ndarray:
    h, w = img.shape[:2]
    if (h, w) == (height, width):
        return img
    return np.pad(img, ((0, height - h), (0, width - w), (0, 0)), mode="edge")


#: PyAV names of the matrices :func:`yuv420p_frame` tags (``mono2stereo_conv.torchpath.colour.MATRICES``).
_PYAV_MATRIX = {"bt709": "ITU709", "bt601": "ITU601"}


def yuv420p_frame(planes: np.ndarray, matrix: str) -> av.VideoFrame:
    """An encoder-ready ``yuv420p`` frame from a (3H/2, W) uint8 array (Y plane, then U, then V; limited range),
    tagged with its matrix (``"bt709"`` or ``"bt601"``), as the device path's colour conversion produces it."""
    if matrix not in _PYAV_MATRIX:
        raise ValueError(f"matrix must be one of {', '.join(_PYAV_MATRIX)}, got {matrix!r}")
    from av.video.reformatter import ColorRange, Colorspace

    frame = av.VideoFrame.from_ndarray(planes, format="yuv420p")
    frame.colorspace = int(Colorspace[_PYAV_MATRIX[matrix]])
    frame.color_range = int(ColorRange.MPEG)
    return frame


class SegmentEncoder:
    """Encode one segment (1 or 2 video streams) into a Matroska file, written under a temporary name."""

    def __init__(self, path: str | Path, settings: EncodeSettings):
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".tmp")
        self.settings = settings
        self.frames = 0
        self.records: dict[str, dict] = {}  # display index -> the frame's record (see records_path)
        self._timestamps: list[tuple[int, int | None, int | None, int | None]] = []
        self._duration = round(1 / (settings.rate * settings.time_base)) if settings.rate else None
        self._last_dts: dict[int, int] = {}
        try:
            self._out = av.open(str(self.tmp), "w", format="matroska")
        except (OSError, av.error.FFmpegError) as exc:
            raise OutputError(f"{self.tmp}: cannot write ({exc})") from None
        options = get_encoder(settings.codec).options(settings.crf, settings.preset, dict(settings.options))
        self._streams = [self._add_stream(i, options) for i in range(settings.streams)]

    def _add_stream(self, i: int, options: dict[str, str]):
        s = self.settings
        st = self._out.add_stream(s.codec, rate=s.rate, options=options)
        st.width, st.height, st.pix_fmt = s.width, s.height, s.pix_fmt
        st.codec_context.time_base = s.time_base
        st.time_base = s.time_base
        cc = st.codec_context
        cc.color_primaries, cc.color_trc = s.colour.primaries, s.colour.trc
        cc.colorspace, cc.color_range = s.colour.matrix, s.colour.range
        if s.sar:
            cc.sample_aspect_ratio = s.sar  # the bitstream's VUI
            st.sample_aspect_ratio = s.sar  # the container's (Matroska display size, MP4 pasp)
        if s.stereo_mode:
            st.metadata["stereo_mode"] = s.stereo_mode
        if s.streams == 2:
            st.metadata["title"] = "left eye" if i == 0 else "right eye"
        return st

    def encode(self, images: Sequence[np.ndarray | av.VideoFrame], pts: int | None) -> None:
        """Encode one picture per stream: RGB (H, W, 3) uint8 or uint16, or a VideoFrame already in the encoder's
        pixel format and size (the torch path's :func:`yuv420p_frame`); ``pts`` in the source time base."""
        s = self.settings
        for k, (st, img) in enumerate(zip(self._streams, images, strict=True)):
            if isinstance(img, av.VideoFrame):
                frame = img
            else:
                if img.dtype not in _RGB_FORMAT:
                    raise ValueError(f"pictures must be uint8 or uint16 RGB, got {img.dtype}")
                rgb = av.VideoFrame.from_ndarray(_pad_even(img, s.width, s.height), format=_RGB_FORMAT[img.dtype])
                # swscale's RGB -> YUV default is BT.601: convert with the output's matrix, as its tags say
                frame = rgb.reformat(format=s.pix_fmt, dst_colorspace=s.colour.sws_matrix, dst_color_range="MPEG")
            frame.pts, frame.time_base = pts, s.time_base
            try:
                packets = st.encode(frame)
            except av.error.FFmpegError as exc:
                raise OutputError(f"encoder {s.codec} failed ({exc}); is its hardware/driver present?") from None
            self._mux(k, packets)
        self.frames += 1

    def _mux(self, k: int, packets) -> None:
        max_lag = MAX_DTS_LAG_FRAMES * self._duration if self._duration else None
        for packet in packets:
            if not packet.duration and self._duration:
                packet.duration = self._duration  # the nominal frame length (the last frame's is otherwise lost)
            packet.dts = repaired_dts(packet.pts, packet.dts, self._last_dts.get(k), max_lag)
            if packet.dts is not None:
                self._last_dts[k] = packet.dts
            # before mux rescales them to milliseconds
            self._timestamps.append((k, packet.pts, packet.dts, packet.duration))
            self._out.mux(packet)

    def close(self) -> None:
        """Flush, close, fsync and rename to the final segment name (its timestamps file first)."""
        for k, st in enumerate(self._streams):
            self._mux(k, st.encode())
        self._out.close()
        ts_tmp = timestamps_path(self.path).with_name(timestamps_path(self.path).name + ".tmp")
        ts_tmp.write_text(json.dumps({"time_base": str(self.settings.time_base), "packets": self._timestamps}))
        replace_durably(ts_tmp, timestamps_path(self.path))
        if self.records:
            rec_tmp = records_path(self.path).with_name(records_path(self.path).name + ".tmp")
            rec_tmp.write_text(json.dumps(self.records, sort_keys=True), encoding="utf-8")
            replace_durably(rec_tmp, records_path(self.path))
        replace_durably(self.tmp, self.path)

    def abort(self) -> None:
        try:
            self._out.close()
        except (OSError, av.error.FFmpegError):  # already failing: the segment is discarded either way
            pass
        self.tmp.unlink(missing_ok=True)


@dataclass(frozen=True)
class Segment:
    """A finished segment as the manifest records it."""

    file: str
    first_index: int
    count: int
    first_pts: int | None
    last_pts: int | None
    state: dict  # the converter's resume state after the segment's last frame


class SegmentWriter:
    """Cuts a stream of pictures into segments of ``frames_per_segment``, reporting each finished one.

    Args:
        folder: where the segments go (the work folder).
        settings: the encoder settings.
        frames_per_segment: segment length.
        first_number: number of the next segment file (continuing a resumed run).
        on_segment: called with each finished :class:`Segment` (the manifest records it).
    """

    def __init__(self, folder: Path, settings: EncodeSettings, frames_per_segment: int, first_number: int,
                 on_segment: Callable[[Segment], None]):
        self.folder, self.settings, self.frames_per_segment = folder, settings, frames_per_segment
        self._number, self._on_segment = first_number, on_segment
        self._encoder: SegmentEncoder | None = None
        self._first: tuple[int, int | None] = (0, None)
        self._last_pts: int | None = None

    def write(self, images: Sequence[np.ndarray], index: int, pts: int | None, state: dict,
              record: dict | None = None) -> None:
        """Encode one frame's picture(s); ``record``: a JSON-able record of the frame kept with the segment."""
        if self._encoder is None:
            self._encoder = SegmentEncoder(self.folder / f"seg_{self._number:05d}.mkv", self.settings)
            self._first = (index, pts)
        self._encoder.encode(images, pts)
        if record is not None:
            self._encoder.records[str(index)] = record
        self._last_pts = pts
        if self._encoder.frames >= self.frames_per_segment:
            self._finish(state)

    def close(self, state: dict | None) -> None:
        """Finish the open segment (``state``: after its last frame)."""
        if self._encoder is not None:
            self._finish(state or {})

    def abort(self) -> None:
        if self._encoder is not None:
            self._encoder.abort()
            self._encoder = None

    def _finish(self, state: dict) -> None:
        enc, self._encoder = self._encoder, None
        enc.close()
        self._number += 1
        self._on_segment(Segment(enc.path.name, self._first[0], enc.frames, self._first[1], self._last_pts, state))
