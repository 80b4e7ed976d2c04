"""The core value types of the readers, and the protocol both readers implement (standard library and numpy only).

:class:`Frame` is one decoded picture: ``rgb`` (H, W, 3) uint8 RGB, or uint16 0..65535 on the deep path, upright,
with its presentation timestamp in its time base. :class:`SourceInfo` is what is known of an input before decoding
it. :class:`Reader` is what the engine, the cluster and the tools read from an opened input
(:func:`mono2stereo_conv.io.reader.open_input`).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Protocol, runtime_checkable

import numpy as np

IMAGE_TIME_BASE = Fraction(1, 25)  # image sequences are encoded at 25 fps: image i is stamped pts=i in this base


@dataclass
class Frame:
    """One decoded frame.

    Attributes:
        rgb: (H, W, 3) uint8 RGB, upright (uint16 0..65535 for deep sources read with ``high_bit_depth``).
        index: display index, 0-based.
        pts: presentation timestamp in ``time_base`` units (images: their index, in :data:`IMAGE_TIME_BASE`).
        time_base: the stream's time base (None with no pts).
    """

    rgb: np.ndarray
    index: int
    pts: int | None = None
    time_base: Fraction | None = None

    @property
    def time(self) -> float | None:
        return None if self.exact_time is None else float(self.exact_time)

    @property
    def exact_time(self) -> Fraction | None:
        """The presentation time in seconds, exactly (None without a pts)."""
        return None if self.pts is None or self.time_base is None else self.pts * self.time_base


@dataclass
class SourceInfo:
    """What the engine knows about an input before decoding it.

    ``frame_count`` is exact only when ``frame_count_exact`` (the container's own frame count, or a count
    of an image folder); otherwise it is an estimate from duration x frame rate, good for a progress bar but
    never a proof of lost frames. Colour fields use FFmpeg's names ("bt709", "smpte2084", "tv", ...), None
    when the source does not say. ``start_time`` is the first frame's presentation time in seconds.
    """

    path: str
    width: int  # upright, after rotation
    height: int
    frame_count: int | None
    fps: float | None
    time_base: Fraction | None
    rotation: int = 0  # degrees counter-clockwise applied to decoded frames
    bit_depth: int = 8
    is_image: bool = False
    duration: float | None = None  # seconds
    audio_streams: int = 0
    subtitle_streams: int = 0
    warnings: list[str] = field(default_factory=list)
    frame_count_exact: bool = False
    start_time: float | None = None
    video_stream_index: int | None = None
    codec: str | None = None
    pix_fmt: str | None = None
    sample_aspect_ratio: Fraction | None = None  # pixel width / height; 1 for square pixels
    display_aspect_ratio: Fraction | None = None  # of the whole picture, as shown
    color_primaries: str | None = None
    color_transfer: str | None = None
    color_matrix: str | None = None
    color_range: str | None = None
    chroma_location: str | None = None
    # HDR10: {"red": (x, y), "green": ..., "blue": ..., "white_point": ..., "min_luminance": cd/m2,
    # "max_luminance": cd/m2} and {"max_cll": cd/m2, "max_fall": cd/m2}; None when absent.
    mastering_display: dict | None = None
    content_light: dict | None = None
    field_order: str | None = None  # "progressive", "tt", "bb", "tb", "bt" or None (unknown)
    interlaced: bool = False  # the first frames are coded interlaced
    deinterlaced: bool = False  # frames() deinterlaces
    # Streams the reader cannot decode, as (index, type, codec name): the joiner copies their packets.
    undecodable_streams: list[tuple[int, str, str]] = field(default_factory=list)

    @property
    def mastering_display_x265(self) -> str | None:
        """The mastering display in x265's ``master-display`` syntax (0.00002 and 0.0001 cd/m2 units)."""
        md = self.mastering_display
        if not md:
            return None

        def xy(key):
            return f"({round(md[key][0] * 50000)},{round(md[key][1] * 50000)})"

        return (f"G{xy('green')}B{xy('blue')}R{xy('red')}WP{xy('white_point')}"
                f"L({round(md['max_luminance'] * 10000)},{round(md['min_luminance'] * 10000)})")


@runtime_checkable
class Reader(Protocol):
    """An opened input: a video file or an image / image folder.

    Attributes:
        info: what is known of the input before decoding it.
        is_video: a video file (it has a container that the planner probes, the joiner copies streams from and a
            resume seeks in); False for images, whose frames are stamped ``pts = index`` in :data:`IMAGE_TIME_BASE`.
        decode_errors: one message per frame (or packet) that could not be decoded, in order.
        lost_frames: frames lost in the last :meth:`frames` run (0 when none).
    """

    info: SourceInfo
    is_video: bool
    decode_errors: list[str]
    lost_frames: int

    def frames(self, start_pts: int | None = None, start_index: int = 0,
               high_bit_depth: bool = False) -> Iterator[Frame]:
        """Frames in display order from ``start_index`` (a video seeks to ``start_pts`` when given)."""
        ...

    def close(self) -> None:
        ...
