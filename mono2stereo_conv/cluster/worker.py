"""Converting one work unit into segments: what a cluster worker runs (plain Python, no Ray here).

A worker (:class:`UnitWorker`, a long-lived Ray actor per GPU or CPU slot) keeps the loaded converter of the
job's settings for every unit it converts: the models load once per worker for the whole job. A unit's segments go to ``<work folder>/unit_NNNNN/`` and its manifest entry to
``<work folder>/units/unit_NNNNN.json``; the entry is written (atomically, after every segment is durable) only
when the unit is complete, so an entry always names complete segments. A re-run of a unit (a retried task, a
resumed job) starts by clearing the unit's folder.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from ..config import ConvertConfig
from ..converter import StereoConverter
from ..engine import output_plan_for
from ..errors import InputError
from ..io.reader import Frame, ImageReader, open_input
from ..io.segments import Segment, SegmentWriter
from ..manifest import settings_key
from ..planner import IMAGE_TIME_BASE
from ..stages import DisparityRecord
from ..subtitles.tracks import make_probe
from ..util import background, replace_durably
from .units import Unit

PREFETCH_FRAMES = 3
PROGRESS_EVERY = 8  # frames between two progress reports

_CONVERTERS: dict[tuple, object] = {}  # per worker process: the last settings' loaded converter (or depth source)
LOAD_SECONDS: list[float] = []  # per worker process: the time of each converter load


@dataclass
class UnitResult:
    """A finished unit, as its manifest entry records it.

    Attributes:
        seam_state: the stage state after frame ``first - 1`` from the unit's own warm-up (None without one).
        end_state: the stage state after its last frame ``end - 1``.
        seeded: converted from the predecessor's ``end_state`` instead of a warm-up.
    """

    unit: dict
    frames: int
    segments: list[dict]
    seam_state: dict | None
    end_state: dict
    seeded: bool = False

    @property
    def number(self) -> int:
        return self.unit["number"]


def unit_folder(work: Path, number: int) -> Path:
    return Path(work) / f"unit_{number:05d}"


def entry_path(work: Path, number: int) -> Path:
    return Path(work) / "units" / f"unit_{number:05d}.json"


def read_entry(work: Path, unit: Unit) -> UnitResult | None:
    """The finished entry of ``unit`` when it exists, is for that very unit, and its segments are all there."""
    try:
        result = UnitResult(**json.loads(entry_path(work, unit.number).read_text(encoding="utf-8")))
    except (OSError, ValueError, TypeError):
        return None
    if result.unit != unit.to_dict():
        return None
    if not all((unit_folder(work, unit.number) / s["file"]).is_file() for s in result.segments):
        return None
    return result


def segment_paths(work: Path, result: UnitResult) -> list[Path]:
    return [unit_folder(work, result.number) / s["file"] for s in result.segments]


def _loaded(kind: str, cfg: ConvertConfig, make: Callable):
    """``make()`` (a load) once while the settings stay the same; other settings replace it, so that one model at
    a time holds the worker's GPU memory. Every load is timed into ``LOAD_SECONDS``."""
    key = (kind, settings_key(cfg), cfg.depth.path, os.environ.get("CUDA_VISIBLE_DEVICES"))
    if key not in _CONVERTERS:
        _CONVERTERS.clear()
        started = time.perf_counter()
        _CONVERTERS[key] = make()
        LOAD_SECONDS.append(time.perf_counter() - started)
    return _CONVERTERS[key]


def converter_for(cfg: ConvertConfig) -> StereoConverter:
    """The loaded converter of ``cfg`` in this process (loaded on first use, then reused)."""
    def make() -> StereoConverter:
        converter = StereoConverter(cfg)
        converter.load()
        return converter

    return _loaded("converter", cfg, make)


def export_depth_file(src: str, dst: str, cfg: ConvertConfig) -> tuple[int, float]:
    """``m2s depth`` of one file on a worker, with the worker's loaded depth source: (frames, seconds)."""
    from ..depth.export import load_depth_source, write_depth_video

    source = _loaded("depth", cfg, lambda: load_depth_source(cfg))
    started = time.perf_counter()
    frames = write_depth_video(Path(src), Path(dst), cfg, progress=False, source=source)
    return frames, time.perf_counter() - started


class UnitWorker:
    """A long-lived worker process (the driver makes it a Ray actor): runs the job's planning passes, units and
    joins one at a time, its converter loaded once (:func:`converter_for`) and reused by every unit."""

    def __init__(self) -> None:
        self.units = 0

    def call(self, fn: Callable, *args):
        """``fn(*args)``: one piece of work the driver hands over (a function of :mod:`.driver`)."""
        return fn(*args)

    def unit(self, fn: Callable, *args):
        """``fn(*args)``, a unit (counted)."""
        result = fn(*args)
        self.units += 1
        return result

    def stats(self) -> dict:
        """This process's converter loads (their seconds), units converted since it started, and its GPU (the
        ``CUDA_VISIBLE_DEVICES`` Ray gave it; None: none)."""
        return {"pid": os.getpid(), "loads": len(LOAD_SECONDS), "load_seconds": list(LOAD_SECONDS),
                "units": self.units, "gpu": os.environ.get("CUDA_VISIBLE_DEVICES")}


def unit_frames(reader, unit: Unit) -> Iterator[Frame]:
    """The decoded frames ``[decode_from, decode_to)`` of the unit (a seek to ``decode_pts`` when it is known)."""
    if isinstance(reader, ImageReader):
        frames: Iterable[Frame] = reader.frames(start_index=unit.decode_from)
    elif unit.decode_from and unit.decode_pts is not None:
        frames = _checked_seek(reader, unit)
    else:
        frames = (f for f in reader.frames() if f.index >= unit.decode_from)
    for frame in frames:
        if frame.index >= unit.decode_to:
            return
        if isinstance(reader, ImageReader):
            frame.pts, frame.time_base = frame.index, IMAGE_TIME_BASE
        yield frame


def _checked_seek(reader, unit: Unit) -> Iterator[Frame]:
    """Seek to the unit's first pts; a container whose seek misses it is decoded from the start instead."""
    frames = reader.frames(start_pts=unit.decode_pts, start_index=unit.decode_from)
    head = next(frames, None)
    if head is not None and head.pts == unit.decode_pts:
        yield head
        yield from frames
        return
    frames.close()
    yield from (f for f in reader.frames() if f.index >= unit.decode_from)


def convert_unit(src: str | Path, dst: str | Path, cfg: ConvertConfig, unit: Unit, work: str | Path, *,
                 state: dict | None = None, on_frames: Callable[[int], None] | None = None) -> UnitResult:
    """Convert ``unit`` of ``src`` (output ``dst``) into segments under ``work``; write and return its entry.

    ``on_frames(n)``: called now and then with the number of the unit's frames encoded so far.

    ``state``: the stage state after frame ``unit.first - 1`` (a predecessor's ``end_state``) to start from
    instead of the unit's warm-up.
    """
    work = Path(work)
    folder = unit_folder(work, unit.number)
    shutil.rmtree(folder, ignore_errors=True)  # what a killed attempt left
    folder.mkdir(parents=True)
    reader = open_input(src, deinterlace=cfg.input.deinterlace)
    try:
        converter = converter_for(cfg)
        tb = reader.info.time_base
        converter.start(reader.info, resume_index=unit.decode_from,
                        resume_time=unit.decode_pts * tb if unit.decode_pts is not None and tb else None)
        plan = output_plan_for(reader, Path(dst), cfg, converter)
        result = _encode_unit(converter, reader, plan, unit, folder, state,
                              on_frames or (lambda n: None))
    finally:
        reader.close()
    if result.frames != unit.frames:
        raise InputError(f"{src}: unit {unit.number} decoded {result.frames} of its {unit.frames} frames "
                         f"({'; '.join(reader.decode_errors) or 'the input changed since planning?'})")
    _write_entry(work, result)
    return result


def _encode_unit(converter: StereoConverter, reader, plan, unit: Unit, folder: Path, state: dict | None,
                 on_frames: Callable[[int], None]) -> UnitResult:
    cfg = converter.config
    states: dict[str, dict] = {}
    start = unit.first if state is not None else unit.warm_from

    def kept(records: Iterable[DisparityRecord]) -> Iterator[DisparityRecord]:
        for rec in records:
            index = rec.frame.index
            if index == unit.first - 1:
                states["seam"] = rec.state
            if unit.first <= index < unit.end:
                yield rec
            if index == unit.end - 1:
                states["end"] = rec.state
                return

    probe = make_probe(str(reader.info.path) if not isinstance(reader, ImageReader) else None, cfg, plan.container)

    def produce():
        records = converter.analyse(unit_frames(reader, unit), state, from_index=start, first_shot=unit.shot_index)
        for item in converter.render(kept(records)):
            yield item, converter.pictures(item, plan.layout, plan.encode), probe.record(item) if probe else None

    segments: list[Segment] = []
    writer = SegmentWriter(folder, plan.encode, cfg.output.segment_frames, 0, segments.append)
    count = 0
    try:
        for item, images, record in background(produce(), depth=PREFETCH_FRAMES):
            writer.write(images, item.index, item.frame.pts, item.state, record)
            count += 1
            if count % PROGRESS_EVERY == 0 or count == unit.frames:
                on_frames(count)
        writer.close(states.get("end"))
    except BaseException:
        writer.abort()
        raise
    return UnitResult(unit.to_dict(), count, [dataclasses.asdict(s) for s in segments],
                      None if state is not None else states.get("seam"), states.get("end", {}), state is not None)


def _write_entry(work: Path, result: UnitResult) -> None:
    path = entry_path(work, result.number)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(dataclasses.asdict(result)), encoding="utf-8")
    replace_durably(tmp, path)
