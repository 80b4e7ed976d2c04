"""The ``file`` depth source: a precomputed depth or disparity video, image, or image folder.

The depth media must be aligned with the input: same frame count (one map per frame, in display order);
any resolution (maps are resized to the frame size by the stereo stage). 8- and 16-bit greyscale (or RGB,
whose first channel is used) are read losslessly as they are stored.

Convention of the values: ``near="bright"`` (default) - larger = nearer, i.e. disparity-like (the usual
depth-video convention of iw3, DepthCrafter, Depth Anything exports); ``near="dark"`` - larger = farther
(depth-like), converted to a disparity-like map as ``1 - v``. Values are normalised to [0, 1] by the
format's range (255 or 65535); the output is a *relative* disparity (``metric=False``) that the stereo stage
maps to pixels with divergence/convergence.

A video written by ``m2s depth`` (:mod:`.export`, recognised by its tags) is read back exactly as it was
written: the source's raw disparity, metric flag and focal length per frame (``near`` does not apply).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from ..errors import InputError
from ..io.reader import IMAGE_EXTENSIONS, open_container
from ..io.types import SourceInfo
from .base import DepthSource, DisparityFrame

ASPECT_TOLERANCE = 0.02  # relative; rounding of odd sizes (e.g. 854x480 for 16:9) stays inside it


def _to_unit(arr: np.ndarray) -> np.ndarray:
    if arr.ndim == 3:
        arr = arr[:, :, 0]
    if arr.dtype == np.uint16:
        return arr.astype(np.float32) / 65535.0
    if arr.dtype == np.uint8:
        return arr.astype(np.float32) / 255.0
    raise InputError(f"depth maps must be 8- or 16-bit, got {arr.dtype}")


def _is_images(path: Path) -> bool:
    return path.is_dir() or path.suffix.lower() in IMAGE_EXTENSIONS


def depth_media_shape(path: str | Path) -> tuple[int, int, int | None]:
    """(width, height, frame count) of a depth video, image or image folder.

    The count of a video is its number of video packets (demuxed, not decoded: one map per packet for the
    intra or plain codecs depth videos use), None when the file cannot be demuxed to the end.
    """
    path = Path(path)
    if _is_images(path):
        import cv2

        files = sorted(f for f in path.iterdir() if f.suffix.lower() in IMAGE_EXTENSIONS) if path.is_dir() \
            else [path]
        if not files:
            raise InputError(f"{path}: depth folder holds no images")
        img = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"{files[0]}: not a readable depth image")
        return img.shape[1], img.shape[0], len(files)
    try:
        container = open_container(str(path))
    except InputError as exc:
        raise InputError(f"depth file {exc}") from None
    with container:
        if not container.streams.video or container.streams.video[0].codec_context is None:
            raise InputError(f"{path}: depth file has no decodable video stream")
        stream = container.streams.video[0]
        width, height = stream.codec_context.width, stream.codec_context.height
        try:
            count = sum(1 for p in container.demux(stream) if p.size and not p.is_discard)
        except av.error.FFmpegError:
            count = None
    if width < 1 or height < 1:  # a damaged header: the size of what decodes
        width, height = _decoded_size(path)
    return width, height, count


def _decoded_size(path: Path) -> tuple[int, int]:
    with open_container(str(path)) as container:
        try:
            frame = next(container.decode(video=0), None)
        except av.error.FFmpegError:
            frame = None
    if frame is None:
        raise InputError(f"{path}: no depth map could be decoded (the depth file is damaged or truncated)")
    return frame.width, frame.height


def validate_depth_input(depth_path: str | Path, source: SourceInfo, outputs: Iterable[str | Path] = ()) -> None:
    """Check a ``--depth`` file against the input before any work; InputError / OutputError on a mismatch.

    Checked: the depth exists and is not one of the outputs; its frame count equals the input's when the
    input's is exact (an image input needs one map); its aspect ratio matches the input's stored or
    displayed aspect (maps are resized to the frame, so only the shape must agree).
    """
    from ..errors import OutputError

    depth = Path(depth_path)
    if not depth.exists():
        raise InputError(f"{depth}: depth file or folder not found (--depth)")
    for out in outputs:
        out = Path(out)
        if out.resolve() == depth.resolve() or (out.exists() and os.path.samefile(out, depth)):
            raise OutputError(f"{out}: the output would overwrite the depth file (--depth); choose another -o")
    width, height, count = depth_media_shape(depth)
    if count == 0:
        raise InputError(f"{depth}: depth holds no maps")
    if source.frame_count_exact and source.frame_count is not None and count is not None \
            and count != source.frame_count and not (source.is_image and count >= source.frame_count):
        raise InputError(f"{depth}: depth holds {count} maps but {source.path} has {source.frame_count} frames; "
                         "the depth must hold one map per input frame")
    aspect = Fraction(width, height)
    wanted = [Fraction(source.width, source.height)]
    if source.display_aspect_ratio:
        wanted.append(source.display_aspect_ratio)
    if all(abs(float(aspect / a) - 1) > ASPECT_TOLERANCE for a in wanted):
        raise InputError(f"{depth}: depth maps are {width}x{height} (aspect {float(aspect):.3f}) but "
                         f"{source.path} is {source.width}x{source.height} (aspect {float(wanted[-1]):.3f}); "
                         "the depth must show the same picture")


class FileDepthSource(DepthSource):
    """Read per-frame depth from ``path`` (video, image, or folder of images)."""

    name = "file"
    metric = False

    def __init__(self, path: str | Path, near: str = "bright", batch_size: int = 8):
        self.path = Path(path)
        if not self.path.exists():
            raise InputError(f"{self.path}: depth file or folder not found (--depth)")
        if near not in ("bright", "dark"):
            raise ValueError(f"`near` must be 'bright' or 'dark', got {near!r}")
        self.near = near
        self.batch_size = batch_size
        self._iter: Iterator[np.ndarray] | None = None
        self.resume_method: str | None = None  # how the last seek reached its frame: "seek" or "from start"
        self._next_index = 0
        self._count: int | None = None
        self._export: bool | None = None  # an m2s depth export (known after the first seek)

    # -- media access -----------------------------------------------------------------------------------
    def _image_files(self) -> list[Path]:
        if self.path.is_dir():
            files = sorted(f for f in self.path.iterdir() if f.suffix.lower() in IMAGE_EXTENSIONS)
            if not files:
                raise InputError(f"{self.path}: depth folder holds no images")
            return files
        return [self.path]

    def _maps(self, start: int) -> Iterator[np.ndarray]:
        if self.path.is_dir() or self.path.suffix.lower() in IMAGE_EXTENSIONS:
            import cv2

            for f in self._image_files()[start:]:
                img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise InputError(f"{f}: not a readable depth image")
                yield _to_unit(img)
            return
        try:
            container = open_container(str(self.path))
        except InputError as exc:
            raise InputError(f"depth file {exc}") from None
        with container:
            if not container.streams.video:
                raise InputError(f"{self.path}: depth file has no video stream")
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            deep = any(t in (stream.codec_context.pix_fmt or "") for t in ("10", "12", "16"))
            fmt = "gray16le" if deep else "gray"
            for i, frame in enumerate(container.decode(stream)):
                if i < start:
                    continue
                yield _to_unit(frame.to_ndarray(format=fmt))

    # -- DepthSource ------------------------------------------------------------------------------------
    def start(self, info: SourceInfo) -> None:
        self.seek(0)

    def seek(self, index: int, time: Fraction | None = None) -> None:
        """Position at frame ``index``: an ``m2s depth`` video seeks to ``time`` (its frames carry the source's
        times), any other depth media is read from the start and skipped to ``index``."""
        from .export import is_depth_export, open_depth_export

        if self._export is None:
            self._export = (self.path.is_file() and self.path.suffix.lower() not in IMAGE_EXTENSIONS
                            and is_depth_export(self.path))
        if self._export:
            self._iter, self.resume_method = open_depth_export(self.path, index, time)
        else:
            self._iter, self.resume_method = self._maps(index), "from start"
        self._next_index = index

    def predict(self, frames: Sequence[np.ndarray], indices: Sequence[int]) -> list[DisparityFrame]:
        if self._iter is None:
            self.seek(indices[0] if indices else 0)
        out = []
        for index in indices:
            if index != self._next_index:
                self.seek(index)
            try:
                v = next(self._iter)
            except StopIteration:
                raise InputError(
                    f"{self.path}: depth ends at frame {index}, but the input has more frames; the depth must "
                    "hold one map per input frame"
                ) from None
            self._next_index += 1
            if isinstance(v, DisparityFrame):
                out.append(v)
                continue
            disp = v if self.near == "bright" else 1.0 - v
            out.append(DisparityFrame(disparity=np.ascontiguousarray(disp, dtype=np.float32), metric=False))
        return out

    def close(self) -> None:
        self._iter = None


class ArrayDepthSource(DepthSource):
    """Disparity maps given by the caller (Python API): an iterable of (H, W) arrays, one per frame."""

    name = "array"

    def __init__(self, maps, metric: bool = False):
        self._maps = iter(maps)
        self.metric = metric

    def predict(self, frames: Sequence[np.ndarray], indices: Sequence[int]) -> list[DisparityFrame]:
        out = []
        for index in indices:
            try:
                d = next(self._maps)
            except StopIteration:
                raise InputError(f"disparities ran out at frame {index}") from None
            d = np.asarray(d.detach().cpu().numpy() if hasattr(d, "detach") else d, dtype=np.float32)
            if d.ndim == 3 and d.shape[-1] == 1:
                d = d[..., 0]
            if not np.isfinite(d).all():
                raise ValueError(f"disparity of frame {index} has non-finite values")
            out.append(DisparityFrame(disparity=np.ascontiguousarray(d), metric=self.metric))
        return out
