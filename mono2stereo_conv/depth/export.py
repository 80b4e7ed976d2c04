"""Depth as a stage of its own: a depth source's raw output as a lossless 16-bit video, and reading it back.

Format (Matroska, written by ``m2s depth``, read by ``--depth``):

* video stream 0, FFV1 ``gray16le``, at the source's own resolution: ``value = round(disparity / scale)``,
  the raw :class:`~mono2stereo_conv.depth.base.DisparityFrame` disparity of the frame (larger = nearer) divided
  by a per-frame ``scale = max(disparity) / 65535`` (so every frame uses the full 16 bits);
* video stream 1, FFV1 ``gray16le``, 8x1 pixels per frame, titled ``m2s frame parameters``: the frame's
  ``scale`` and ``focal_px`` (NaN: none) as two little-endian float64, i.e. eight uint16 words;
* tags on stream 0: ``M2S_DEPTH_VERSION``, ``M2S_DEPTH_NEAR=bright``, ``M2S_DEPTH_METRIC`` (1: the values are the
  paper's prior ``f·B/z`` in output-frame pixels; 0: a relative disparity), ``M2S_DEPTH_SOURCE``, and
  ``M2S_DEPTH_SCALE=per-frame (stream 1)``.

Read back, ``disparity = value * scale`` with the recorded metric flag and focal length: the statistics and the
mapping downstream see the in-process values up to the 16-bit quantisation (at most ``scale / 2`` per pixel).
A tool that keeps only stream 0 leaves an ordinary 16-bit near-bright depth video (relative, ``--depth``).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from ..errors import InputError, OutputError
from .base import DisparityFrame

VERSION = "1"
PARAMS_TITLE = "m2s frame parameters"
FULL = 65535


def is_depth_export(path: str | Path) -> bool:
    """Whether ``path`` is a video written by :class:`DepthWriter` (its tags name the version)."""
    try:
        with av.open(str(path), "r") as c:
            return bool(c.streams.video) and c.streams.video[0].metadata.get("M2S_DEPTH_VERSION") == VERSION
    except (av.error.FFmpegError, OSError):
        return False


def quantise(disparity: np.ndarray) -> tuple[np.ndarray, float]:
    """(uint16 map, scale) with ``disparity ≈ map * scale``; scale = max / 65535 (1.0 for an all-zero map)."""
    top = float(np.max(disparity)) if disparity.size else 0.0
    scale = top / FULL if top > 0 else 1.0
    return np.clip(np.rint(disparity / scale), 0, FULL).astype(np.uint16), scale


class DepthWriter:
    """Write DisparityFrames, one per input frame, to ``path`` (see the module docstring). Use as a context manager.

    Args:
        path: the output ``.mkv``.
        metric: whether the source's values are metric pixel disparities.
        source: the depth source's name (recorded).
        time_base: pts units of the frames (the input's time base; 1/25 for images).
    """

    def __init__(self, path: str | Path, *, metric: bool, source: str, time_base: Fraction | None,
                 rate: Fraction | None = None):
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.name}.partial")
        self.time_base = time_base or Fraction(1, 25)
        self.rate = rate
        self.metric, self.source = metric, source
        self._out = None
        self._streams: list = []
        self.frames = 0

    def _open(self, height: int, width: int) -> None:
        try:
            self._out = av.open(str(self.tmp), "w", format="matroska")
        except (OSError, av.error.FFmpegError) as exc:
            raise OutputError(f"{self.tmp}: cannot write ({exc})") from None
        for w, h in ((width, height), (8, 1)):
            st = self._out.add_stream("ffv1", rate=self.rate)
            st.width, st.height, st.pix_fmt = w, h, "gray16le"
            st.codec_context.time_base = st.time_base = self.time_base
            self._streams.append(st)
        self._streams[0].metadata.update({"M2S_DEPTH_VERSION": VERSION, "M2S_DEPTH_NEAR": "bright",
                                          "M2S_DEPTH_METRIC": "1" if self.metric else "0",
                                          "M2S_DEPTH_SOURCE": self.source,
                                          "M2S_DEPTH_SCALE": "per-frame (stream 1)"})
        self._streams[1].metadata["title"] = PARAMS_TITLE

    def write(self, pred: DisparityFrame, pts: int) -> None:
        if self._out is None:
            self._open(*pred.disparity.shape)
        values, scale = quantise(pred.disparity)
        params = np.array([scale, np.nan if pred.focal_px is None else pred.focal_px], dtype="<f8")
        for st, img in zip(self._streams, (values, params.view("<u2").reshape(1, 8)), strict=True):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="gray16le")
            frame.pts, frame.time_base = pts, self.time_base
            for packet in st.encode(frame):
                self._out.mux(packet)
        self.frames += 1

    def close(self) -> None:
        if self._out is None:
            raise OutputError(f"{self.path}: no depth frame was written")
        for st in self._streams:
            for packet in st.encode():
                self._out.mux(packet)
        self._out.close()
        self.tmp.replace(self.path)

    def abort(self) -> None:
        if self._out is not None:
            try:
                self._out.close()
            except (OSError, av.error.FFmpegError):
                pass
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> DepthWriter:
        return self

    def __exit__(self, exc_type, *_) -> None:
        self.abort() if exc_type else self.close()


def load_depth_source(cfg):
    """The depth source ``cfg.depth`` names, on ``cfg.device``, loaded (missing weights fail here)."""
    from ..devices import resolve_device
    from . import create_depth_source

    source = create_depth_source(cfg.depth, device=str(resolve_device(cfg.device)))
    source.load()
    return source


def write_depth_video(src: Path, dst: Path, cfg, *, progress: bool = True, source=None) -> int:
    """Run the depth source of ``cfg`` (or the loaded ``source``) over ``src`` into the depth video ``dst``;
    returns the frame count. ``dst`` appears only once complete (:class:`DepthWriter`)."""
    from tqdm.auto import tqdm

    from ..io.reader import open_input

    src, dst = Path(src), Path(dst)
    if dst.resolve() == src.resolve():
        raise OutputError(f"{dst}: output is the input file; choose another output name")
    reader = open_input(src)
    try:
        source = source if source is not None else load_depth_source(cfg)
        source.start(reader.info)
        info = reader.info
        rate = Fraction(info.fps).limit_denominator(1001) if info.fps else None
        # the bar wraps the frames: it counts them and passes each one on unchanged
        with tqdm(reader.frames(), total=info.frame_count, unit="frame", desc=src.name, disable=not progress,
                  leave=False) as frames, \
                DepthWriter(dst, metric=source.metric, source=source.name, time_base=info.time_base, rate=rate) as w:
            count = export_depth(frames, source, w)
    finally:
        reader.close()
    return count


def export_depth(frames, source, writer: DepthWriter) -> int:
    """Run ``source`` over ``frames`` (display order, in batches) into ``writer``; returns the frame count."""
    from ..stages.depth import DepthStage

    for rec in DepthStage(source)(frames):
        writer.write(rec.raw, rec.frame.pts if rec.frame.pts is not None else rec.frame.index)
    return writer.frames


SEEK_MARGIN_S = Fraction(1, 2)  # the seek lands on the key frame at least this long before the frame wanted
TIME_TOLERANCE_S = Fraction(1, 1000)  # Matroska stores times in milliseconds: a frame's time is within 0.5 ms


def open_depth_export(path: str | Path, start: int = 0,
                      start_time: Fraction | None = None) -> tuple[Iterator[DisparityFrame], str]:
    """The DisparityFrames of a :class:`DepthWriter` file from frame ``start`` on, in display order, and how they
    were reached: ``"seek"`` or ``"from start"``.

    ``start_time`` (seconds, when known) is the presentation time of the source's frame ``start``: the writer
    stored each frame at its source frame's time, so the reader seeks there instead of decoding the ``start``
    frames before it (a two-hour film's depth, cut into cluster units, would otherwise be decoded from the
    beginning once per unit). When the file holds no frame at that time, the frames are counted from the start.
    """
    try:
        container = av.open(str(path), "r")
    except av.error.FFmpegError as exc:
        raise InputError(f"{path}: not a readable depth video ({exc})") from None
    try:
        video = container.streams.video
        if len(video) < 2 or video[1].metadata.get("title") != PARAMS_TITLE:
            raise InputError(f"{path}: the m2s depth video lacks its '{PARAMS_TITLE}' stream (remux with all "
                             "streams, or drop the M2S_DEPTH tags to read it as a relative depth video)")
        metric = video[0].metadata.get("M2S_DEPTH_METRIC") == "1"
        tried = bool(start) and start_time is not None
        pairs = _seek_pairs(container, start_time) if tried else None
        method = "from start" if pairs is None else "seek"
        if pairs is None:
            if tried:
                container.seek(0)
            pairs = itertools.islice(_pairs(container), start, None)
    except BaseException:
        container.close()
        raise
    return _disparities(container, pairs, metric), method


def read_depth_export(path: str | Path, start: int = 0, start_time: Fraction | None = None
                      ) -> Iterator[DisparityFrame]:
    """:func:`open_depth_export`'s frames."""
    return open_depth_export(path, start, start_time)[0]


def _disparities(container, pairs: Iterator, metric: bool) -> Iterator[DisparityFrame]:
    with container:
        for _, values, words in pairs:
            yield _disparity(values, words, metric)


def _pairs(container, keep_from: Fraction | None = None) -> Iterator[tuple[Fraction, np.ndarray, np.ndarray]]:
    """(time, map, parameters) per frame in display order, both streams matched by their time; frames before
    ``keep_from`` are decoded (FFV1's frames between key frames carry the coder's state on) but not converted."""
    video = container.streams.video
    maps: dict[int, np.ndarray] = {}
    params: dict[int, np.ndarray] = {}
    for packet in container.demux(video[0], video[1]):
        if packet.pts is None or not packet.size:
            continue
        keep = keep_from is None or packet.pts * packet.time_base >= keep_from - TIME_TOLERANCE_S
        queue = maps if packet.stream.index == video[0].index else params
        for frame in packet.decode():
            if keep:
                queue[packet.pts] = frame.to_ndarray(format="gray16le")
        for pts in sorted(set(maps) & set(params)):
            yield pts * packet.time_base, maps.pop(pts), params.pop(pts)


def _seek_pairs(container, start_time: Fraction) -> Iterator | None:
    """The frames from the one at ``start_time`` on, after a seek; None when the file has none there."""
    stream = container.streams.video[0]
    target = start_time - SEEK_MARGIN_S
    try:
        container.seek(max(int(target / stream.time_base), 0), stream=stream, backward=True, any_frame=False)
    except av.error.FFmpegError:
        return None
    pairs = _pairs(container, keep_from=start_time)
    for time, values, words in pairs:
        if time < start_time - TIME_TOLERANCE_S:
            continue
        if time > start_time + TIME_TOLERANCE_S:
            return None
        return itertools.chain([(time, values, words)], pairs)
    return None


def _disparity(values: np.ndarray, words: np.ndarray, metric: bool) -> DisparityFrame:
    scale, focal = np.ascontiguousarray(words.reshape(8)).astype("<u2").view("<f8")
    disparity = (values.astype(np.float64) * scale).astype(np.float32)
    return DisparityFrame(disparity=disparity, metric=metric, focal_px=None if np.isnan(focal) else float(focal))
