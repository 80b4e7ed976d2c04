"""Streaming frame readers: video files (PyAV) and still images / image folders.

Frames are yielded one at a time as they decode; nothing holds the whole video. Each :class:`Frame` keeps
its presentation timestamp and time base, so variable-frame-rate sources keep their timing, and the
rotation of the container's display matrix is applied (the frame comes out upright).

Video files are read the way the ``ffmpeg`` command line reads them:

- packets are demuxed and decoded one at a time; a packet the decoder rejects is counted
  (:attr:`VideoReader.lost_frames`, :attr:`VideoReader.decode_errors`) and decoding goes on with the next;
- timestamps are FFmpeg's best-effort timestamps computed from the container's own pts/dts (no generated
  pts, which are wrong for AVI files with packed B-frames), forced strictly increasing;
- the conversion to RGB uses the source's matrix and range (the tagged ones, else BT.709 for HD and
  BT.601 for SD, limited range), not swscale's BT.601 default;
- interlaced sources are deinterlaced with FFmpeg's ``bwdif`` filter (one frame per frame, rate kept);
- a resume (``frames(start_pts=...)``) seeks and checks that the decode is exact from the resume point on,
  else decodes from the start and skips.

Convention: ``Frame.rgb`` is (H, W, 3) uint8 RGB (8-bit sources) or uint16 RGB scaled to 0..65535
(sources of more than 8 bits, when ``high_bit_depth=True`` is asked for). Index 0 is the first decoded frame.
"""

from __future__ import annotations

import logging
import struct
from collections import deque
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path

import av
import av.filter
import numpy as np

from ..errors import InputError
from .types import IMAGE_TIME_BASE, Frame, Reader, SourceInfo

log = logging.getLogger(__name__)

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
MIN_SIDE = 16  # smaller frames cannot hold a meaningful stereo image (and the model grid needs a few patches)
MAX_FPS = 1000  # a container's rate above this (or a frame shorter than one tick) is a damaged header
RATE_AGREEMENT = 4  # nor is one this many times off the rate of the decoded timestamps
MAX_PIXEL_ASPECT = 8  # pixel aspect ratios outside [1/8, 8] are damaged headers (anamorphic video is ~0.7-2)
DEINTERLACE_MODES = ("auto", "on", "off")
PEEK_FRAMES = 8  # frames decoded when opening, to read rotation, interlacing and HDR side data
# Resume seeks land this far (seconds) before the resume point, growing on each retry; then from the start.
SEEK_MARGINS_S = (0.0, 1.0, 3.0, 10.0, 30.0, 120.0)

# FFmpeg's names (av_color_*_name) of the AVColorPrimaries / AVColorTransferCharacteristic / AVColorSpace /
# AVColorRange / AVChromaLocation values; 2 (and 0 for the range / location) is "unspecified".
_PRIMARIES = {1: "bt709", 4: "bt470m", 5: "bt470bg", 6: "smpte170m", 7: "smpte240m", 8: "film", 9: "bt2020",
              10: "smpte428", 11: "smpte431", 12: "smpte432", 22: "ebu3213"}
_TRANSFER = {1: "bt709", 4: "gamma22", 5: "gamma28", 6: "smpte170m", 7: "smpte240m", 8: "linear", 9: "log100",
             10: "log316", 11: "iec61966-2-4", 12: "bt1361e", 13: "iec61966-2-1", 14: "bt2020-10",
             15: "bt2020-12", 16: "smpte2084", 17: "smpte428", 18: "arib-std-b67"}
_MATRIX = {0: "gbr", 1: "bt709", 4: "fcc", 5: "bt470bg", 6: "smpte170m", 7: "smpte240m", 8: "ycgco",
           9: "bt2020nc", 10: "bt2020c", 14: "ictcp"}
_RANGE = {1: "tv", 2: "pc"}
_CHROMA_LOC = {1: "left", 2: "center", 3: "topleft", 4: "top", 5: "bottomleft", 6: "bottom"}
_FIELD_ORDER = {1: "progressive", 2: "tt", 3: "bb", 4: "tb", 5: "bt"}
# Matrices swscale converts with (sws_getCoefficients); others fall back to the size-based default.
_SWS_MATRICES = {1, 4, 5, 6, 7, 9, 10}
_MATRIX_BT709, _MATRIX_BT601 = 1, 5
_RANGE_LIMITED, _RANGE_FULL = 1, 2


def _rotation_steps(degrees: float | int | None) -> int:
    if not degrees:
        return 0
    return int(round(float(degrees) / 90.0)) % 4


def _frame_rate(stream, peek: list) -> tuple[float | None, str]:
    """(frames per second, a warning or ""): the container's average (else guessed) rate when it is possible
    and agrees with the decoded frames' timestamps within :data:`RATE_AGREEMENT`, else the rate of those
    timestamps (their median step)."""
    rate = stream.average_rate or stream.guessed_rate
    if not rate:
        return None, ""
    tb = stream.time_base
    steps = np.diff(sorted(f.best_effort_timestamp for f in peek if f.best_effort_timestamp is not None))
    steps = steps[steps > 0]
    decoded = Fraction(1) / (Fraction(int(np.median(steps))) * tb) if steps.size else None
    possible = 0 < rate <= MAX_FPS and rate * tb <= 1  # a frame lasts at least one tick of the time base
    if possible and (decoded is None or 1 / RATE_AGREEMENT <= rate / decoded <= RATE_AGREEMENT):
        return float(rate), ""
    shown = f"{float(decoded):.3f} fps from the decoded timestamps" if decoded else "no rate"
    return (float(decoded) if decoded else None,
            f"the container's frame rate ({rate}) is impossible (a damaged header?): {shown} used")


def _check_size(path: str, width: int, height: int) -> None:
    if width < MIN_SIDE or height < MIN_SIDE:
        raise InputError(
            f"{path}: frames are {width}x{height}, too small (at least {MIN_SIDE}x{MIN_SIDE} pixels needed)")


def open_container(path: str):
    """av.open as ffmpeg does it: no generated pts, undecodable metadata bytes replaced."""
    try:
        return av.open(path, "r", container_options={"fflags": "-genpts"}, metadata_errors="replace")
    except (av.error.InvalidDataError, av.error.EOFError, av.error.PatchWelcomeError,
            av.error.UndefinedError) as exc:
        raise InputError(f"{path}: not a video file PyAV can read ({exc.__class__.__name__}: {exc})") from None
    except av.error.FFmpegError as exc:
        raise InputError(f"{path}: cannot open ({exc})") from None


def _main_video_stream(container, path: str):
    """The first video stream that is not cover art; InputError when none or when it has no decoder."""
    videos = [s for s in container.streams.video if not (s.disposition & av.stream.Disposition.attached_pic)]
    if not videos:
        raise InputError(f"{path}: has no video stream")
    stream = videos[0]
    if stream.codec_context is None:
        raise InputError(f"{path}: video stream #{stream.index} uses a codec this FFmpeg build cannot decode")
    return stream


def _undecodable(container, video_index: int) -> list[tuple[int, str, str]]:
    out = []
    for s in container.streams:
        if s.index == video_index or s.type == "attachment":
            continue
        if s.codec_context is None:
            out.append((s.index, s.type, s.metadata.get("handler_name") or "unknown"))
    return out


def _rational(buf: bytes, i: int) -> float:
    num, den = struct.unpack_from("<ii", buf, 8 * i)
    return num / den if den else 0.0


def _hdr_side_data(frame) -> tuple[dict | None, dict | None]:
    """Parse AVMasteringDisplayMetadata and AVContentLightMetadata from a decoded frame's side data."""
    md = cll = None
    T = av.sidedata.sidedata.Type
    for key in frame.side_data.keys():
        buf = bytes(frame.side_data[key])
        if key == T.MASTERING_DISPLAY_METADATA and len(buf) >= 88:
            has_primaries, has_luminance = struct.unpack_from("<ii", buf, 80)
            if has_primaries or has_luminance:
                md = {"red": (_rational(buf, 0), _rational(buf, 1)), "green": (_rational(buf, 2), _rational(buf, 3)),
                      "blue": (_rational(buf, 4), _rational(buf, 5)),
                      "white_point": (_rational(buf, 6), _rational(buf, 7)),
                      "min_luminance": _rational(buf, 8), "max_luminance": _rational(buf, 9)}
        elif key == T.CONTENT_LIGHT_LEVEL and len(buf) >= 8:
            max_cll, max_fall = struct.unpack_from("<II", buf, 0)
            cll = {"max_cll": max_cll, "max_fall": max_fall}
    return md, cll


class VideoReader:
    """Decode a video file frame by frame with PyAV.

    Args:
        path: input file.
        threads: decoder threading; ``"AUTO"`` uses frame and slice threads (about 2x faster than the default).
        deinterlace: ``"auto"`` deinterlaces sources whose first frames are coded interlaced, ``"on"`` every
            source, ``"off"`` never.

    Attributes:
        info: the :class:`SourceInfo`.
        decode_errors: one message per packet the decoder rejected (or the demuxer error that ended reading).
        lost_frames: packets the decoder rejected in the last :meth:`frames` run, i.e. frames lost (an
            estimate: FFmpeg loses the same ones).
        resume_method: how the last resume found its start: "seek" (an exact seek), "from start" (decoded
            from the first frame and skipped) or None (no resume).

    Raises:
        InputError: missing file, not a media file, no video stream, no decoder for it, or frames too small.
    """

    is_video = True

    def __init__(self, path: str | Path, threads: str = "AUTO", deinterlace: str = "auto"):
        self.path = str(path)
        if deinterlace not in DEINTERLACE_MODES:
            raise ValueError(f"deinterlace must be one of {DEINTERLACE_MODES}, got {deinterlace!r}")
        if not Path(self.path).exists():
            raise InputError(f"{self.path}: no such file")
        if Path(self.path).is_dir():
            raise InputError(f"{self.path}: is a folder, not a video (give --recursive or a folder of images)")
        self.threads = threads
        self.deinterlace = deinterlace
        self.decode_errors: list[str] = []
        self.lost_frames = 0
        self.resume_method: str | None = None
        self._container = open_container(self.path)
        try:
            self.stream = _main_video_stream(self._container, self.path)
            self.stream.thread_type = threads
            self.info = self._probe()
        except BaseException:
            self._container.close()
            raise

    # -- probing --------------------------------------------------------------------------------------
    def _probe(self) -> SourceInfo:
        s = self.stream
        cc = s.codec_context
        peek = self._peek()
        if not peek:  # the size, rate and format are those of decoded frames, never a header's alone
            raise InputError(f"{self.path}: no frame of its video stream ({cc.name}) could be decoded (the file is "
                             "damaged or truncated)")
        first = peek[0]
        self._frame_size = (first.width, first.height)  # every frame is given this size (before rotation)
        rotation = _rotation_steps(getattr(first, "rotation", 0)) * 90
        width, height = (first.height, first.width) if rotation in (90, 270) else (first.width, first.height)
        _check_size(self.path, width, height)
        if not s.time_base or s.time_base <= 0:
            raise InputError(f"{self.path}: the video stream's time base ({s.time_base}) is impossible")
        fps, note = _frame_rate(s, peek)
        duration = self._duration()
        frame_count, exact = self._frame_count(duration, fps)
        pix = first.format.name or ""
        start = first.best_effort_timestamp
        start = s.start_time if start is None else start
        info = SourceInfo(
            path=self.path, width=width, height=height, frame_count=frame_count, fps=fps, time_base=s.time_base,
            rotation=rotation, bit_depth=self._bit_depth(pix), duration=duration,
            audio_streams=len(self._container.streams.audio), subtitle_streams=len(self._container.streams.subtitles),
            frame_count_exact=exact, start_time=float(start * s.time_base) if start is not None else None,
            video_stream_index=s.index, codec=cc.name, pix_fmt=pix or None,
            undecodable_streams=_undecodable(self._container, s.index))
        self._describe_picture(info, peek)
        if note:
            info.warnings.append(note)
        if info.undecodable_streams:
            names = ", ".join(f"#{i} {t}" for i, t, _ in info.undecodable_streams)
            info.warnings.append(f"streams without a decoder (copied as they are): {names}")
        return info

    def _peek(self) -> list:
        """Decode the first frames (frames() reopens the file); an undecodable start gives an empty list."""
        out = []
        for frame in self._decoded(count_errors=False):
            out.append(frame)
            if len(out) >= PEEK_FRAMES:
                break
        return out

    def _duration(self) -> float | None:
        """The video stream's duration in seconds: its own, Matroska's DURATION tag, else the container's."""
        s = self.stream
        if s.duration is not None and s.duration > 0 and s.time_base is not None:
            return float(s.duration * s.time_base)
        tag = s.metadata.get("DURATION")
        if tag:
            try:
                h, m, sec = tag.split(":")
                return int(h) * 3600 + int(m) * 60 + float(sec)
            except ValueError:
                pass
        if self._container.duration and self._container.duration > 0:
            return self._container.duration / 1_000_000
        return None

    def _frame_count(self, duration: float | None, fps: float | None) -> tuple[int | None, bool]:
        """The container's frame count where it keeps one that holds, else an estimate (exact=False).

        MP4/MOV index every sample and mark those an edit list hides as discarded: the count of the others is
        exact. AVI counts index entries (packed B-frame placeholders and encoder delay included) and
        Matroska's count is an optional tag, so theirs are estimates, like duration x frame rate.
        """
        s = self.stream
        if any(n in self._container.format.name.split(",") for n in ("mov", "mp4")) and s.frames:
            entries = s.index_entries
            if len(entries) == s.frames:
                return sum(1 for e in entries if not e.is_discard), True
        if duration and fps:
            return int(round(duration * fps)), False
        return (s.frames or None), False

    @staticmethod
    def _bit_depth(pix: str) -> int:
        if not pix:
            return 8
        try:
            desc = av.VideoFormat(pix)
        except (ValueError, av.error.FFmpegError):
            return 8
        return max((c.bits for c in desc.components), default=8)

    def _describe_picture(self, info: SourceInfo, peek: list) -> None:
        s, cc = self.stream, self.stream.codec_context
        first = peek[0] if peek else None
        src = first if first is not None else cc
        info.color_primaries = _PRIMARIES.get(src.color_primaries)
        info.color_transfer = _TRANSFER.get(src.color_trc)
        info.color_matrix = _MATRIX.get(src.colorspace)
        info.color_range = _RANGE.get(src.color_range)
        info.chroma_location = _CHROMA_LOC.get(self._chroma_location())
        sar = s.sample_aspect_ratio or cc.sample_aspect_ratio  # PyAV's frames do not carry it
        info.sample_aspect_ratio = Fraction(sar) if sar else Fraction(1)
        if not 1 / MAX_PIXEL_ASPECT <= info.sample_aspect_ratio <= MAX_PIXEL_ASPECT:
            info.warnings.append(f"pixel aspect ratio {sar} is impossible (a damaged header?): square pixels used")
            info.sample_aspect_ratio = Fraction(1)
        if info.width and info.height:
            w, h = (info.height, info.width) if info.rotation in (90, 270) else (info.width, info.height)
            dar = Fraction(w, h) * info.sample_aspect_ratio
            info.display_aspect_ratio = 1 / dar if info.rotation in (90, 270) else dar
        if first is not None:
            info.mastering_display, info.content_light = _hdr_side_data(first)
        info.field_order = _FIELD_ORDER.get(cc.field_order)
        info.interlaced = any(f.interlaced_frame for f in peek)
        info.deinterlaced = self.deinterlace == "on" or (self.deinterlace == "auto" and info.interlaced)
        if info.deinterlaced:
            why = "interlaced" if info.interlaced else "deinterlacing asked for"
            info.warnings.append(f"{why} source: deinterlaced with bwdif (one frame per frame)")

    def _chroma_location(self) -> int:
        # PyAV does not expose AVCodecContext.chroma_sample_location; FFmpeg's default for 4:2:0 MPEG-2 and
        # later codecs is "left", which is the only value that matters for tagging; report it when subsampled.
        pix = self.stream.codec_context.pix_fmt or ""
        return 1 if "420" in pix else 0

    # -- decoding -------------------------------------------------------------------------------------
    def _reopen(self) -> None:
        self._container.close()
        self._container = open_container(self.path)
        self.stream = self._container.streams[self.info.video_stream_index]
        self.stream.thread_type = self.threads

    def _decoded(self, count_errors: bool = True) -> Iterator:
        """Decoded av.VideoFrames from the current position, in display order, past packets that fail."""
        packets = self._container.demux(self.stream)
        while True:
            try:
                packet = next(packets)
            except StopIteration:
                break
            except av.error.FFmpegError as exc:  # a broken container: what ffmpeg treats as the end
                if count_errors:
                    self.decode_errors.append(f"demux error: {exc}")
                break
            if packet.size == 0:  # the demuxer's end-of-stream marker; the decoder is flushed below
                continue
            try:
                frames = self.stream.decode(packet)
            except av.error.FFmpegError as exc:
                if count_errors:
                    self._lost(packet, exc)
                continue
            yield from frames
        try:
            yield from self.stream.decode(None)
        except av.error.FFmpegError as exc:
            if count_errors:
                self.decode_errors.append(f"decode error at the end of the stream: {exc}")

    def _lost(self, packet, exc: Exception) -> None:
        self.lost_frames += 1
        where = f"pts {packet.pts}" if packet.pts is not None else f"dts {packet.dts}"
        self.decode_errors.append(f"packet at {where} could not be decoded ({exc}); its frame is lost")
        log.warning("%s: packet at %s could not be decoded: %s", self.path, where, exc)

    def _timestamped(self, frames: Iterator) -> Iterator:
        """Give each frame a strictly increasing ``pts`` (best effort timestamp; else previous + duration)."""
        tb = self.stream.time_base
        rate = self.stream.average_rate or self.stream.guessed_rate
        step = max(1, int(round(1 / (rate * tb)))) if rate and tb else 1
        prev = None
        for frame in frames:
            ts = frame.best_effort_timestamp
            if ts is None or (prev is not None and ts <= prev):
                ts = 0 if prev is None else prev + (frame.duration or step)
            frame.pts = ts
            frame.time_base = tb
            prev = ts
            yield frame

    def _deinterlaced(self, frames: Iterator) -> Iterator:
        """Frames through FFmpeg's bwdif (send_frame: one output per input; pts restored from the input)."""
        graph = av.filter.Graph()
        src = graph.add_buffer(template=self.stream)
        deint = graph.add("bwdif", "mode=send_frame:parity=auto:deint=" +
                          ("interlaced" if self.deinterlace == "auto" else "all"))
        sink = graph.add("buffersink")
        src.link_to(deint)
        deint.link_to(sink)
        graph.configure()
        pending: deque = deque()

        def drain():
            while True:
                try:
                    out = graph.pull()
                except (av.error.BlockingIOError, av.error.EOFError):
                    return
                meta = pending.popleft()
                out.pts, out.time_base = meta[0], self.stream.time_base
                yield out, meta[1]

        for frame in frames:
            pending.append((frame.pts, frame.key_frame))
            graph.push(frame)
            yield from drain()
        graph.push(None)
        yield from drain()

    def _pipeline(self) -> Iterator[tuple]:
        """(av.VideoFrame with final pts, is_keyframe) pairs from the current position."""
        frames = self._timestamped(self._decoded())
        if self.info.deinterlaced:
            yield from self._deinterlaced(frames)
        else:
            for f in frames:
                yield f, f.key_frame

    def _to_rgb(self, frame, deep: bool) -> np.ndarray:
        matrix = frame.colorspace if frame.colorspace in _SWS_MATRICES else (
            _MATRIX_BT709 if max(frame.width, frame.height) >= 1280 or frame.height >= 720 else _MATRIX_BT601)
        pix = frame.format.name
        rng = frame.color_range if frame.color_range in (_RANGE_LIMITED, _RANGE_FULL) else (
            _RANGE_FULL if pix.startswith("yuvj") else _RANGE_LIMITED)
        size = {}
        if (frame.width, frame.height) != self._frame_size:  # a damaged header mid-stream: FFmpeg scales too
            size = {"width": self._frame_size[0], "height": self._frame_size[1]}
            note = (f"the picture size changes from {'x'.join(map(str, self._frame_size))} to {frame.width}x"
                    f"{frame.height} (a damaged header?): such frames are scaled back, as FFmpeg does")
            if note not in self.decode_errors:
                self.decode_errors.append(note)
        out = frame.reformat(format="rgb48le" if deep else "rgb24", src_colorspace=matrix, src_color_range=rng,
                             **size)
        rgb = out.to_ndarray()
        steps = self.info.rotation // 90
        if steps:
            rgb = np.ascontiguousarray(np.rot90(rgb, k=steps))
        return rgb

    def frames(self, start_pts: int | None = None, start_index: int = 0,
               high_bit_depth: bool = False) -> Iterator[Frame]:
        """Yield upright RGB frames in display order.

        Args:
            start_pts: resume point: the first frame yielded is the first with pts >= start_pts (in the
                stream's time base, as :attr:`Frame.pts`), exactly as an uninterrupted decode presents it.
            start_index: the display index of the first frame yielded (without ``start_pts``, the frames
                before it are decoded and skipped).
            high_bit_depth: for sources of more than 8 bits, yield uint16 RGB (0..65535).

        A packet the decoder rejects loses its frame and decoding goes on (see :attr:`lost_frames`).
        """
        self.lost_frames = 0
        deep = high_bit_depth and self.info.bit_depth > 8
        index = start_index
        for frame in self._positioned(start_pts, start_index):
            yield Frame(rgb=self._to_rgb(frame, deep), index=index, pts=frame.pts, time_base=self.stream.time_base)
            index += 1

    # -- resuming -------------------------------------------------------------------------------------
    def _positioned(self, start_pts: int | None, start_index: int) -> Iterator:
        """av.VideoFrames from the resume point on (all of them when not resuming)."""
        self.resume_method = None
        if start_pts is None:
            self._reopen()
            for i, (frame, _) in enumerate(self._pipeline()):
                if i >= start_index:
                    yield frame
            return
        for margin in SEEK_MARGINS_S:
            frames = self._seek_exact(start_pts, margin)
            if frames is not None:
                self.resume_method = self.resume_method or "seek"
                yield from frames
                return
        log.info("%s: no exact seek to pts %d; decoding from the start", self.path, start_pts)
        self.resume_method = "from start"
        self._reopen()
        for frame, _ in self._pipeline():
            if frame.pts >= start_pts:
                yield frame

    def _seek_exact(self, start_pts: int, margin_s: float) -> Iterator | None:
        """Seek ``margin_s`` before ``start_pts`` and decode up to it.

        The decode is exact from ``start_pts`` on when a key frame with a smaller pts was decoded first: every
        later frame in display order then depends only on frames decoded after the seek. Returns the iterator
        positioned at the first frame with pts >= start_pts, or None when the seek cannot be proven exact.
        """
        self._reopen()
        tb = self.stream.time_base
        target = start_pts - int(margin_s / tb) if tb else start_pts
        first = self.stream.start_time
        if first is not None and target <= first:
            return None if margin_s else self._from_start_checked(start_pts)
        errors_before, lost_before = len(self.decode_errors), self.lost_frames
        try:
            self._container.seek(target, stream=self.stream, backward=True, any_frame=False)
        except av.error.FFmpegError:
            return None
        frames = self._pipeline()
        keyed = False
        for frame, key in frames:
            if frame.pts >= start_pts:
                if not keyed:
                    break
                return _chain(frame, frames)
            keyed = keyed or key
        del self.decode_errors[errors_before:]  # the attempt is repeated: its errors would count twice
        self.lost_frames = lost_before
        return None

    def _from_start_checked(self, start_pts: int) -> Iterator:
        self.resume_method = "from start"
        self._reopen()
        frames = self._pipeline()
        for frame, _ in frames:
            if frame.pts >= start_pts:
                return _chain(frame, frames)
        return iter(())

    def close(self) -> None:
        self._container.close()

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _chain(first, rest: Iterator) -> Iterator:
    yield first
    for frame, _ in rest:
        yield frame


# EXIF orientation (tag 0x0112) -> the numpy transform that makes the stored pixels upright (Pillow's
# ImageOps.exif_transpose does the same on 8-bit images; tests/test_photo.py checks every value against it)
_UPRIGHT = {
    2: lambda a: a[:, ::-1], 3: lambda a: a[::-1, ::-1], 4: lambda a: a[::-1],
    5: lambda a: a.transpose(1, 0, 2), 6: lambda a: np.rot90(a, -1), 7: lambda a: a.transpose(1, 0, 2)[::-1, ::-1],
    8: lambda a: np.rot90(a, 1),
}


def exif_orientation(path: str | Path) -> int:
    """The EXIF orientation (1..8) of an image file, 1 when it has none (or Pillow cannot read its metadata)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            value = im.getexif().get(0x0112, 1)
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError):
        return 1
    return value if isinstance(value, int) and 1 <= value <= 8 else 1


def _stored_pixels(path: Path) -> np.ndarray:
    """The pixels as stored (not rotated), at their bit depth, as OpenCV gives them (grey, BGR or BGRA). A TIFF is
    read by tifffile (OpenCV applies a TIFF's orientation itself, and fails on the ones that swap the axes), or by
    Pillow at 8 bits when it is neither RGB nor grey (palette, CMYK)."""
    if path.suffix.lower() not in (".tif", ".tiff"):
        import cv2

        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"{path}: not a readable image")
        return img
    import tifffile
    from PIL import Image

    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages.first
            plain = page.photometric in (tifffile.PHOTOMETRIC.RGB, tifffile.PHOTOMETRIC.MINISBLACK) \
                and page.dtype in (np.uint8, np.uint16)
            img = page.asarray() if plain else None
            axes = page.axes
        if img is None:
            with Image.open(path) as im:
                img = np.asarray(im.convert("RGB"))
        elif img.ndim == 3 and axes.startswith("S"):  # planar: samples first
            img = np.moveaxis(img, 0, -1)
    except (tifffile.TiffFileError, OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable image ({exc})") from None
    return np.ascontiguousarray(img[:, :, [2, 1, 0, 3][:img.shape[2]]] if img.ndim == 3 else img)


def load_image(path: str | Path, high_bit_depth: bool = False) -> np.ndarray:
    """One image file as upright (H, W, 3) RGB: uint8, or uint16 0..65535 for a 16-bit file with
    ``high_bit_depth`` (else its high byte). The EXIF orientation is applied; grey is repeated to RGB, alpha is
    composited on white (as VGGT's loader does)."""
    img = _stored_pixels(Path(path))
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        top = 65535 if img.dtype == np.uint16 else 255
        alpha = img[:, :, 3:4].astype(np.float32) / top
        img = (img[:, :, :3] * alpha + top * (1 - alpha)).astype(img.dtype)
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(f"{path}: {img.dtype} pixels are not supported (8- or 16-bit images)")
    if img.dtype == np.uint16 and not high_bit_depth:
        img = (img >> 8).astype(np.uint8)
    upright = _UPRIGHT.get(exif_orientation(path))
    img = img[:, :, ::-1]  # BGR -> RGB
    return np.ascontiguousarray(upright(img) if upright else img)


class ImageReader:
    """Read one still image or a folder of images (sorted by name) as a frame sequence (a :class:`Reader`): image
    ``i`` is stamped ``pts = i`` in :data:`IMAGE_TIME_BASE`."""

    is_video = False

    def __init__(self, path: str | Path):
        p = Path(path)
        if not p.exists():
            raise InputError(f"{p}: no such file or folder")
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXTENSIONS)
            if not files:
                raise InputError(f"{p}: folder holds no images ({', '.join(IMAGE_EXTENSIONS)})")
        else:
            if p.suffix.lower() not in IMAGE_EXTENSIONS:
                raise InputError(f"{p}: not an image file ({', '.join(IMAGE_EXTENSIONS)})")
            files = [p]
        self.files = files
        self.path = str(p)
        self.decode_errors: list[str] = []
        self.lost_frames = 0  # an image that does not load raises; one of another size ends the sequence
        first = load_image(files[0])
        h, w = first.shape[:2]
        _check_size(str(files[0]), w, h)
        self.info = SourceInfo(path=self.path, width=w, height=h, frame_count=len(files), fps=None, time_base=None,
                               is_image=True, frame_count_exact=True, sample_aspect_ratio=Fraction(1),
                               display_aspect_ratio=Fraction(w, h))

    def frames(self, start_pts: int | None = None, start_index: int = 0,
               high_bit_depth: bool = False) -> Iterator[Frame]:
        for i, f in enumerate(self.files[start_index:], start=start_index):
            rgb = load_image(f)
            if rgb.shape[:2] != (self.info.height, self.info.width):
                self.decode_errors.append(f"{f}: size {rgb.shape[1]}x{rgb.shape[0]} differs from the first image")
                return
            yield Frame(rgb=rgb, index=i, pts=i, time_base=IMAGE_TIME_BASE)

    def close(self) -> None:
        pass

    def __enter__(self) -> ImageReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_input(path: str | Path, deinterlace: str = "auto") -> Reader:
    """Open a video file, an image, or a folder of images (a :class:`VideoReader` or an :class:`ImageReader`)."""
    p = Path(path)
    if p.is_dir() or p.suffix.lower() in IMAGE_EXTENSIONS:
        return ImageReader(p)
    return VideoReader(p, deinterlace=deinterlace)
