"""Convert one video file (or image / image folder) into a stereo video file, resumably.

    validate paths -> open the input -> plan the output -> manifest (fresh or resumed)
      -> decode -> StereoConverter.process -> layout packing -> segment writer -> join (+ audio, subtitles)

Work in progress lives in a hidden folder beside the output, ``.<output name>.m2s-work/``: the manifest and
the finished segments. The final file appears (atomic rename) only when complete; the work folder is then
removed. ``resume=True`` continues an interrupted conversion of the same input with the same settings.
A failure caused by the input or the settings removes the work folder this run made; an interruption or a
full disk keeps it (the message says that ``--resume`` continues).
"""

from __future__ import annotations

import dataclasses
import errno
import itertools
import logging
import os
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import av

from .config import ConvertConfig
from .converter import StereoConverter
from .depth.file_source import validate_depth_input
from .encoders import ENCODERS
from .encoders import get as get_encoder
from .errors import InputError, M2SError, OutputError
from .io.containers import container_format
from .io.join import join_segments
from .io.reader import open_input
from .io.types import Frame, Reader
from .io.segments import SegmentWriter
from .io.source_meta import probe
from .io.spherical import tag_first_segment
from .manifest import Manifest, work_dir_for
from .planner import OutputPlan, output_paths, plan_output
from .subtitles.tracks import join_plan, make_probe
from .util import background

log = logging.getLogger(__name__)
PREFETCH_FRAMES = 3  # stereo frames prepared ahead of the encoder (bounded memory)


@dataclass
class FileReport:
    """Outcome of one conversion (one line of the CLI summary)."""

    input: str
    outputs: list[str]
    status: str  # "ok" | "partial" | "failed" | "skipped"
    frames: int = 0
    seconds: float = 0.0
    message: str = ""
    warnings: list[str] = field(default_factory=list)
    resumed_from: int = 0

    @property
    def ok(self) -> bool:
        return self.status in ("ok", "skipped")

    def summary(self) -> str:
        converted = self.frames - self.resumed_from  # the fps of this run, not of the resumed frames
        fps = converted / self.seconds if self.seconds > 0 else 0.0
        head = {"ok": "OK", "partial": "PARTIAL", "failed": "FAILED", "skipped": "SKIPPED"}[self.status]
        parts = [f"{head:7s} {self.input}"]
        if self.outputs and self.status != "failed":
            parts.append(f"-> {', '.join(self.outputs)}")
        if self.frames:
            parts.append(f"({self.frames} frames, {self.seconds:.1f} s, {fps:.2f} fps"
                         + (f", resumed at frame {self.resumed_from}" if self.resumed_from else "") + ")")
        if self.message:
            parts.append(f": {self.message}")
        return " ".join(parts)


def validate_paths(src: Path, dst: Path, cfg: ConvertConfig) -> list[Path]:
    """Refuse bad combinations before any work: returns the final output path(s)."""
    if not src.exists():
        raise InputError(f"{src}: no such file or folder")
    fmt = container_format(dst)
    if not fmt:
        raise OutputError(f"{dst}: unsupported output extension {dst.suffix!r} (use .mkv, .mp4, .mov or .webm)")
    encoder = get_encoder(cfg.output.codec)
    if fmt not in encoder.containers:
        raise OutputError(f"{dst}: {dst.suffix} ({fmt}) cannot hold {encoder.name} video; choose --codec "
                          f"{' or '.join(e for e in ENCODERS if fmt in ENCODERS[e].containers)} or a .mkv output")
    outs = output_paths(dst, cfg)
    for o in outs:
        if o.resolve() == src.resolve():
            raise OutputError(f"{o}: output is the input file; choose another output name")
        if o.exists() and o.is_dir():
            raise OutputError(f"{o}: output path is a folder")
    parent = dst.parent if str(dst.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{parent}: cannot create output folder ({exc.strerror})") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{parent}: output folder is not writable")
    encoder.check_available()
    return outs


def convert_file(src: str | Path, dst: str | Path, config: ConvertConfig, *, resume: bool = False,
                 converter: StereoConverter | None = None, progress: bool = True,
                 keep_work: bool = False, report_script: bool = False) -> FileReport:
    """Convert ``src`` to ``dst``; never raises for per-file problems, returns a :class:`FileReport`.

    Args:
        src: video file, image, or folder of images.
        dst: output file; its extension picks the container (.mkv, .mp4, .mov, .webm).
        config: validated settings.
        resume: continue an interrupted conversion (same input, same settings) from its last segment.
        converter: a loaded converter to reuse across files (a batch loads the models once).
        progress: show a tqdm bar with fps and ETA.
        keep_work: keep the work folder after success (debugging).
        report_script: also write the film's depth script (:mod:`.script`) into ``<dst stem>.script/``, from the
            frames as converted (a resumed run analyses the input again for it: the frames before the resume
            point are not in this run).
    """
    src, dst = Path(src), Path(dst)
    t0 = time.perf_counter()
    report = FileReport(input=str(src), outputs=[], status="failed")
    conversion = None
    try:
        report.outputs = [str(o) for o in validate_paths(src, dst, config)]
        conversion = _Conversion(src, dst, config, converter or StereoConverter(config), progress)
        conversion.rows = [] if report_script else None
        conversion.run(resume, keep_work, report)
        if report_script:
            _write_report(src, dst, config, conversion, report)
    except (M2SError, av.error.FFmpegError, OSError, RuntimeError, ValueError) as exc:
        # a failure of this file must not stop a batch: report it in words a user can act on
        log.debug("conversion of %s failed", src, exc_info=True)
        report.status = "failed"
        resumable = _is_out_of_space(exc)
        report.message = describe_failure(exc) + (_resume_hint(dst) if resumable else "")
        if conversion is not None and conversion.made_work and not resumable:
            shutil.rmtree(work_dir_for(dst), ignore_errors=True)
    except KeyboardInterrupt:
        report.message = "interrupted" + _resume_hint(dst)
        raise
    finally:
        report.seconds = time.perf_counter() - t0
    return report


def _write_report(src: Path, dst: Path, cfg: ConvertConfig, conversion: _Conversion, report: FileReport) -> None:
    from .script import analyze_file, report_folder, script_title, write_script

    folder = report_folder(dst)
    try:
        if report.resumed_from or not conversion.rows:
            analyze_file(src, folder, cfg, progress=conversion.progress, converter=conversion.converter)
        else:
            write_script(conversion.rows, cfg, folder, script_title(src, cfg))
    except (M2SError, OSError, ValueError) as exc:  # the film is converted; only its report is missing
        report.warnings.append(f"depth script not written: {describe_failure(exc)}")
        return
    report.warnings.append(f"depth script written to {folder}")


def _resume_hint(dst: Path) -> str:
    work = work_dir_for(dst)
    if not work.is_dir():
        return ""
    return f"; the finished part is kept in {work}: run the same command with --resume to continue"


def _is_out_of_space(exc: BaseException) -> bool:
    return getattr(exc, "errno", None) in (errno.ENOSPC, errno.EDQUOT)


_ERRNO_ADVICE = {
    errno.ENOSPC: "no space left on the output disk; free some space",
    errno.EDQUOT: "disk quota exceeded on the output disk; free some space",
    errno.EACCES: "permission denied; check the file and folder permissions",
    errno.EPERM: "operation not permitted; check the file and folder permissions",
    errno.ENOMEM: "out of memory; close other programs or convert a smaller output (--layout sbs-half)",
    errno.EIO: "input/output error: the disk or network share failed; check it and try again",
    errno.EINVAL: "FFmpeg rejected the data (invalid argument): the input stream is damaged or in a form this "
                  "output cannot hold; try a .mkv output or another --codec",
}


def describe_failure(exc: BaseException) -> str:
    """One line for the user: what failed and what to do (FFmpeg's numeric errors translated)."""
    if isinstance(exc, M2SError):
        return str(exc)
    where = getattr(exc, "filename", None)
    prefix = f"{where}: " if where else ""
    if isinstance(exc, av.error.InvalidDataError):
        return f"{prefix}invalid data: the file is damaged or not in a format FFmpeg reads"
    code = getattr(exc, "errno", None)
    if code in _ERRNO_ADVICE:
        return prefix + _ERRNO_ADVICE[code]
    text = getattr(exc, "strerror", None) or str(exc)
    return f"{prefix}{text} ({type(exc).__name__})"


def output_plan_for(reader: Reader, dst: Path, cfg: ConvertConfig, converter: StereoConverter) -> OutputPlan:
    """The output plan of one opened input: the same for a single process and for a cluster's workers."""
    meta = probe(reader.info.path) if reader.is_video else None
    plan = plan_output(reader.info, dst, cfg, meta)
    settings, warning = converter.encode_settings(plan.encode)
    return dataclasses.replace(plan, encode=settings, warnings=[*plan.warnings, *([warning] if warning else [])])


def completeness(reader: Reader, total: int) -> tuple[str, list[str], str]:
    """(status, warnings, message) of a decode that produced ``total`` frames.

    PARTIAL means frames were lost: a decode error, or fewer frames than the container states exactly (the
    reader's judgement: an AVI index or a duration x rate estimate is off by frames on real files and is never
    used).
    """
    return completeness_of(reader.info, reader.decode_errors, reader.lost_frames, total)


def completeness_of(info, decode_errors: list[str], lost_frames: int, total: int) -> tuple[str, list[str], str]:
    """:func:`completeness` from a decode's record: the source's info, its decode errors and lost frames."""
    exact = info.frame_count if info.frame_count_exact else None
    errors = [w for w in decode_errors if w.startswith("decode error")]
    lost = max(0, exact - total) if exact else lost_frames
    warnings = list(decode_errors)
    if lost and exact:
        warnings.append(f"decode error: the container states {exact} frames but only {total} decode ({lost} lost)")
    if not (errors or lost):
        return "ok", warnings, ""
    count = f"{lost} frame(s) lost" if lost else "frames lost at a decode error"
    return "partial", warnings, (f"input is corrupt or truncated: {count}, converted the {total} frames that "
                                 f"decode ({(errors or warnings[-1:])[0]})")


def high_bit_depth(reader: Reader, plan: OutputPlan, converter: StereoConverter) -> tuple[bool, str | None]:
    """Whether the frames stay uint16 (0..65535) from the decoder to the encoder, and a warning when a deep
    source into a deep output is converted at 8 bits instead.

    Deep needs a source of more than 8 bits and an output pixel format of more than 8 (``yuv420p10le``). The
    depth source and the shot detector always see 8-bit views; the warp, the fast fill and the packing keep 16
    bits. The torch path and the diffusion filler work on 8-bit frames only.
    """
    deep_output = any(bits in plan.encode.pix_fmt for bits in ("10", "12", "16"))
    if not deep_output or not reader.is_video or reader.info.bit_depth <= 8:
        return False, None
    why = converter.eight_bit_reason()
    if why is None:
        return True, None
    return False, (f"{why} works on 8-bit frames: the {plan.encode.pix_fmt} output holds 8-bit pictures "
                   "(use --backend numpy and the fast fill to keep the source's bit depth)")


def write_output(segments: list[Path], source: str | None, plan: OutputPlan, cfg: ConvertConfig, *,
                 partial: bool) -> list[str]:
    """Join the finished segments (and the source's other streams) into the final file(s); returns warnings."""
    if cfg.output.stereo_metadata:
        tag_first_segment(segments, plan.layout)  # vr180: the spherical projection
    subtitles = join_plan(source, segments, cfg, plan.container, (plan.encode.width, plan.encode.height))
    return join_segments(segments, source, plan.outputs, stereo_metadata=cfg.output.stereo_metadata,
                         rate=plan.encode.rate, sar=plan.encode.sar, partial=partial, subtitles=subtitles)


class _Conversion:
    """One file's conversion: the steps of :func:`convert_file` between validation and the report."""

    def __init__(self, src: Path, dst: Path, cfg: ConvertConfig, converter: StereoConverter, progress: bool):
        self.src, self.dst, self.cfg, self.converter, self.progress = src, dst, cfg, converter, progress
        self.made_work = False  # whether this run opened (and so may remove) the work folder
        self.rows: list | None = None  # the depth script's rows of the converted frames, when asked for
        self.deep = False  # frames decoded as uint16 (see high_bit_depth)

    def run(self, resume: bool, keep_work: bool, report: FileReport) -> None:
        reader = open_input(self.src, deinterlace=self.cfg.input.deinterlace)
        try:
            plan = output_plan_for(reader, self.dst, self.cfg, self.converter)
            self.deep, notice = high_bit_depth(reader, plan, self.converter)
            plan = dataclasses.replace(plan, warnings=[*plan.warnings, *([notice] if notice else [])])
            if self.cfg.depth.source == "file":
                validate_depth_input(self.cfg.depth.path, reader.info, plan.outputs)
            self.converter.load()  # missing weights fail here, before anything is written
            manifest = Manifest.open(self.src, self.dst, self.cfg, resume=resume, regrade=True)
            self.made_work = True
            report.resumed_from = manifest.gaps()[0][0] if manifest.segments else 0
            total = self._encode(reader, plan, manifest)
        finally:
            reader.close()
        report.frames = total
        if total == 0:
            raise InputError(f"{self.src}: no frame could be decoded"
                             + (f" ({reader.decode_errors[0]})" if reader.decode_errors else ""))
        report.status, warnings, report.message = completeness(reader, total)
        report.warnings = (list(reader.info.warnings) + list(plan.warnings) + warnings + self.converter.notices()
                           + ([manifest.notice] if manifest.notice else []))
        source = str(self.src) if reader.is_video else None
        report.warnings += write_output(manifest.segment_paths(), source, plan, self.cfg,
                                        partial=report.status == "partial")
        if not keep_work:
            manifest.remove()

    def _frames(self, reader: Reader, start: int, start_pts: int | None) -> Iterator[Frame]:
        if not reader.is_video:  # images: decoded from ``start`` on (no seek), stamped by the reader
            return reader.frames(start_index=start)
        return reader.frames(start_pts=start_pts, start_index=start, high_bit_depth=self.deep)

    def _encode(self, reader, plan: OutputPlan, manifest: Manifest) -> int:
        """Decode, convert, pack and encode every frame not yet in a finished segment (the frame ranges of
        :meth:`Manifest.gaps`: the end of an interrupted run, and the shots a changed grading touches); returns
        the frame total."""
        gaps = manifest.gaps()
        done = sum(s.count for s in manifest.segments)
        bar = self._progress_bar(reader.info.frame_count, done)
        try:
            total = 0
            for first, first_pts, state, end in gaps:
                total = self._encode_range(reader, plan, manifest, (first, first_pts, state, end), bar)
        finally:
            bar.close()
        return total

    def _encode_range(self, reader, plan: OutputPlan, manifest: Manifest, gap, bar) -> int:
        """Convert the frames [first, end) of one gap, starting from the state after the frame before it."""
        from .grading import frame_time, shot_spans

        first, first_pts, state, end = gap
        conv, out, fps = self.converter, self.cfg.output, reader.info.fps
        resume = conv.resume_plan(state, first, first_pts)  # the temporal fill decodes from its look-back
        decoded = self._frames(reader, resume.index, resume.pts)
        head = next(decoded, None)  # its time lets a depth file seek to the resume point
        conv.start(reader.info, resume_index=resume.index, resume_time=head.exact_time if head else None)
        frames = itertools.chain([head], decoded) if head is not None else decoded
        written: list[tuple[int, int, float]] = []  # (index, shot, time) of the frames in the open segment

        def finished(segment) -> None:
            last = segment.first_index + segment.count
            manifest.add(segment, shot_spans([f for f in written if segment.first_index <= f[0] < last]))
            written[:] = [f for f in written if f[0] >= last]

        writer = SegmentWriter(manifest.folder, plan.encode, out.segment_frames, manifest.next_number, finished)
        probe = make_probe(str(self.src) if reader.is_video else None, self.cfg, plan.container)

        def produce():  # a worker thread: decode, depth, synthesis and packing overlap with the encoder
            for item in conv.process(frames, resume.state, emit_from=resume.emit_from):
                if end is not None and item.index >= end:
                    return
                if self.rows is not None:
                    from .script import frame_row

                    self.rows.append(frame_row(item, fps))
                yield item, conv.pictures(item, plan.layout, plan.encode), probe.record(item) if probe else None

        total, last_state = first, None
        items = background(produce(), depth=PREFETCH_FRAMES)
        try:
            for item, images, record in items:
                written.append((item.index, int(item.state["shots"]["shot"]), frame_time(item.frame, fps)))
                writer.write(images, item.index, item.frame.pts, item.state, record)
                total, last_state = total + 1, item.state
                bar.update(1)
            writer.close(last_state)
        except BaseException:
            writer.abort()
            raise
        finally:
            items.close()  # joins the worker thread, then the decode of this range ends (the next range seeks anew)
            decoded.close()
        return total

    def _progress_bar(self, total: int | None, initial: int):
        from tqdm.auto import tqdm

        return tqdm(total=total, initial=initial, unit="frame", desc=self.src.name, dynamic_ncols=True,
                    leave=False, disable=not self.progress)
