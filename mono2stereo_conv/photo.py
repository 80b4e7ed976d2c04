"""Photos in, stereo photos out: the per-photo conversion of a batch (and of the Python API's ``convert_photo``).

A photo goes through the same :class:`~mono2stereo_conv.converter.StereoConverter` stages as a video frame
(:meth:`~mono2stereo_conv.converter.StereoConverter.process_stills`: nothing carried from one photo to the next),
is packed by the configured layout and written as image file(s) by :mod:`mono2stereo_conv.io.images`, with the
photo's EXIF (orientation reset: the eyes are upright) and ICC profile. A batch is sorted by size so that photos
of one size share depth-model calls (``depth.batch_size`` at a time); reports keep the input order.

Outputs: the format is the output name's extension (``png``, ``jpg``, ``webp``, ``tiff``, ``mpo``); ``mpo``
holds the two eyes (layouts ``sbs-full``, the default, and ``two-stream`` only); ``two-stream`` writes ``_L`` /
``_R`` files; ``vr180`` writes the side-by-side half-spheres (players detect it from the ``_180x180_LR`` name
tag: image files carry no spherical metadata). A 16-bit photo stays 16-bit in PNG and TIFF (numpy path with the
fast fill, as for video); other outputs are 8-bit.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

from .config import ConvertConfig
from .engine import FileReport, describe_failure
from .errors import InputError, M2SError, OutputError
from .io.images import (
    DEEP_FORMATS,
    FORMAT_OF_SUFFIX,
    SUFFIX_OF_FORMAT,
    PhotoMeta,
    is_16_bit,
    read_meta,
    write_images,
)
from .io.reader import IMAGE_EXTENSIONS, MIN_SIDE, load_image
from .io.types import IMAGE_TIME_BASE, Frame, SourceInfo
from .layouts import get as get_layout

PHOTO_EXTENSIONS = (*IMAGE_EXTENSIONS, ".mpo")  # inputs taken as photos (an .mpo is refused: already stereo)
MPO_LAYOUTS = ("sbs-full", "two-stream")


def is_photo_output(path: str | Path) -> bool:
    return Path(path).suffix.lower() in FORMAT_OF_SUFFIX


def is_photo(path: str | Path) -> bool:
    return Path(path).suffix.lower() in PHOTO_EXTENSIONS


def output_suffix(src: Path, cfg: ConvertConfig) -> str:
    """The extension of a batch's output for the photo ``src``: ``output.image_format``, else the input's format
    (PNG for a 16-bit photo in a format without 16 bits, and for formats not written, e.g. BMP)."""
    fmt = cfg.output.image_format
    if fmt is None:
        fmt = FORMAT_OF_SUFFIX.get(src.suffix.lower(), "png")
        if fmt == "mpo" or (fmt not in DEEP_FORMATS and is_16_bit(src)):
            fmt = "png"
    return SUFFIX_OF_FORMAT[fmt]


@dataclass
class PhotoJob:
    """One photo to convert: the input, the output name, the format and the file(s) written."""

    src: Path
    dst: Path
    fmt: str
    outputs: list[Path] = field(default_factory=list)


def photo_outputs(dst: Path, cfg: ConvertConfig) -> list[Path]:
    """The file(s) a photo conversion to ``dst`` writes: two-stream ``_L`` / ``_R`` pictures, else one (an MPO
    holds both eyes)."""
    if Path(dst).suffix.lower() == ".mpo":
        return [Path(dst)]
    return get_layout(cfg.output.layout).configured(cfg.output).output_paths(Path(dst), "")


def photo_job(src: str | Path, dst: str | Path, cfg: ConvertConfig) -> PhotoJob:
    """Check a photo conversion before any work (OutputError / InputError naming the problem)."""
    src, dst = Path(src), Path(dst)
    if not src.exists():
        raise InputError(f"{src}: no such file or folder")
    fmt = FORMAT_OF_SUFFIX.get(dst.suffix.lower())
    if fmt is None:
        raise OutputError(f"{dst}: unsupported photo extension {dst.suffix!r} (use .png, .jpg, .webp, .tif or .mpo)")
    layout = cfg.output.layout
    if fmt == "mpo" and layout not in MPO_LAYOUTS:
        raise OutputError(f"{dst}: an MPO file holds the two eyes as two pictures; --layout {layout} does not "
                          "apply (use the default sbs-full, or another image format)")
    outputs = photo_outputs(dst, cfg)
    for out in outputs:
        if out.resolve() == src.resolve():
            raise OutputError(f"{out}: output is the input file; choose another output name")
        if out.is_dir():
            raise OutputError(f"{out}: output path is a folder")
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{dst.parent}: cannot create output folder ({exc.strerror})") from None
    return PhotoJob(src, dst, fmt, outputs)


def check_batch(cfg: ConvertConfig, count: int) -> None:
    """A depth file holds the depth of one picture: several photos cannot share it (InputError)."""
    if cfg.depth.source == "file" and count > 1:
        raise InputError(f"--depth {cfg.depth.path} holds the depth of one picture: convert photos with --depth one "
                         "at a time")


class PhotoBatch:
    """Convert :class:`PhotoJob` s with one loaded converter (see the module docstring)."""

    def __init__(self, cfg: ConvertConfig, converter, *, on_report: Callable[[FileReport], None] | None = None,
                 progress: bool = True):
        self.cfg, self.converter, self.progress = cfg, converter, progress
        self.on_report = on_report or (lambda report: None)
        self._meta: dict[int, tuple[PhotoMeta, list[str], float]] = {}
        self.reports: list[FileReport | None] = []

    def run(self, jobs: list[PhotoJob]) -> list[FileReport]:
        """Reports in the order of ``jobs``; a failing photo is reported and the others go on."""
        from tqdm.auto import tqdm

        check_batch(self.cfg, len(jobs))
        self.reports = [None] * len(jobs)
        self._meta = {}
        order = sorted(range(len(jobs)), key=lambda i: _size_key(jobs[i].src))
        bar = tqdm(total=len(jobs), unit="photo", desc="photos", dynamic_ncols=True, disable=not self.progress)
        try:
            if jobs:
                self._start(jobs[order[0]].src)
            for out in self.converter.process_stills(self._frames(jobs, order, bar)):
                self._write(jobs, out)
                bar.update(1)
        except (M2SError, OSError, RuntimeError, ValueError) as exc:  # the model failed: the rest cannot go on
            for i, job in enumerate(jobs):
                if self.reports[i] is None:
                    self._report(i, FileReport(str(job.src), [], "failed", message=describe_failure(exc)))
        finally:
            bar.close()
        return [r for r in self.reports if r is not None]

    def _start(self, first: Path) -> None:
        self.converter.load()
        self.converter.start(SourceInfo(path=str(first), width=MIN_SIDE, height=MIN_SIDE, frame_count=None, fps=None,
                                        time_base=IMAGE_TIME_BASE, is_image=True))

    def _report(self, i: int, report: FileReport) -> None:
        self.reports[i] = report
        self.on_report(report)

    def _frames(self, jobs: list[PhotoJob], order: list[int], bar) -> Iterator[Frame]:
        """The photos as upright frames (index = position in ``jobs``), in size order; unreadable ones are
        reported and left out."""
        for i in order:
            job = jobs[i]
            try:
                meta = read_meta(job.src)
                deep, notes = self._deep(job, meta)
                rgb = load_image(job.src, high_bit_depth=deep)
                self._check(job, rgb)
            except (M2SError, OSError, ValueError) as exc:
                self._report(i, FileReport(str(job.src), [], "failed", message=describe_failure(exc)))
                bar.update(1)
                continue
            self._meta[i] = (meta, notes, time.perf_counter())
            yield Frame(rgb=rgb, index=i, pts=i, time_base=IMAGE_TIME_BASE)

    def _check(self, job: PhotoJob, rgb) -> None:
        """The photo's size, and a depth file against it (as for video: its aspect, not the output's name)."""
        height, width = rgb.shape[:2]
        if min(height, width) < MIN_SIDE:
            raise InputError(f"{job.src}: the photo is {width}x{height}, too small (at least {MIN_SIDE}x{MIN_SIDE} "
                             "pixels needed)")
        if self.cfg.depth.source == "file":
            from .depth.file_source import validate_depth_input

            info = SourceInfo(path=str(job.src), width=width, height=height, frame_count=1, fps=None, time_base=None,
                              is_image=True, frame_count_exact=True, display_aspect_ratio=Fraction(width, height))
            validate_depth_input(self.cfg.depth.path, info, job.outputs)

    def _deep(self, job: PhotoJob, meta: PhotoMeta) -> tuple[bool, list[str]]:
        """Whether the photo is read at 16 bits (its output format keeps them and the converter's path does too)."""
        if job.fmt not in DEEP_FORMATS or meta.bits != 16:
            return False, []
        why = self.converter.eight_bit_reason()
        if why is None:
            return True, []
        return False, [f"{why} works on 8-bit pictures: the 16-bit photo is written at 8 bits (use --backend numpy "
                       "and the fast fill to keep 16 bits)"]

    def _write(self, jobs: list[PhotoJob], out) -> None:
        i = out.index
        job, (meta, notes, started) = jobs[i], self._meta.pop(i)
        out = self.converter.backend.to_host(out)
        o = self.cfg.output
        try:
            if job.fmt == "mpo":
                pictures = [out.left, out.right]
            else:
                pictures = get_layout(o.layout).configured(o).pack(out.left, out.right, anaglyph_method=o.anaglyph)
            write_images(job.outputs, pictures, job.fmt, meta, o.image_quality)
        except (M2SError, OSError, ValueError) as exc:
            self._report(i, FileReport(str(job.src), [], "failed", message=describe_failure(exc)))
            return
        if job.fmt == "tiff" and pictures[0].dtype.itemsize == 2 and meta.exif:
            notes = [*notes, "a 16-bit TIFF is written with the ICC profile but without the EXIF (use PNG to keep both)"]
        height, width = out.left.shape[:2]
        self._report(i, FileReport(str(job.src), [str(p) for p in job.outputs], "ok",
                                   seconds=time.perf_counter() - started, warnings=notes,
                                   message=f"photo {width}x{height}"))


def _size_key(path: Path) -> tuple[int, int]:
    """(height, width) as stored, for grouping photos of one size (0, 0 when unreadable: reported later)."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            return im.size[1], im.size[0]
    except (OSError, ValueError):
        return 0, 0


def convert_photo(src: str | Path, dst: str | Path, config: ConvertConfig | None = None, *,
                  converter=None, progress: bool = False) -> FileReport:
    """Python API: convert one photo to the stereo photo ``dst`` (its extension picks the format); never raises for
    a problem of this photo, returns a :class:`~mono2stereo_conv.engine.FileReport`."""
    from .config import build_config
    from .converter import StereoConverter

    cfg = config or build_config()
    try:
        job = photo_job(src, dst, cfg)
    except M2SError as exc:
        return FileReport(str(src), [], "failed", message=str(exc))
    return PhotoBatch(cfg, converter or StereoConverter(cfg), progress=progress).run([job])[0]
