"""Batches: the inputs a command names -> (input, output) jobs -> conversions -> one report per input.

Public API (used by ``m2s convert``, the Ray driver and the Python API):

* :func:`collect_inputs`: the videos of the named files and folders (a folder without videos is one image-sequence
  input); a folder scan skips hidden entries (work folders ``.NAME.m2s-work``, ``.NAME.partial.mkv``), the
  batch's own output folder, and videos whose name ends with a layout tag this tool writes (earlier outputs).
* :func:`plan_batch`: inputs + ``-o`` -> :class:`Batch` (jobs mirroring the input tree, one ``.mkv`` per input).
* :func:`refuse_collisions`: two jobs never share an output: the later one (in job order) is refused with a line
  naming both, before anything is converted; so is a job whose output is another job's input.
* :func:`precheck`: the jobs decided without converting (skipped, refused) and the ones left to convert.
* :func:`run_batch`: convert the jobs with one loaded converter; :func:`exit_code`, :func:`summary_line`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .config import ANAGLYPHS, LAYOUTS, ConvertConfig
from .engine import FileReport
from .errors import M2SError, describe_unexpected
from .naming import BATCH_STYLE, STYLES, styled_path, tag

VIDEO_EXTENSIONS = (".mp4", ".mkv", ".mov", ".avi", ".webm", ".m4v", ".ts", ".m2ts", ".mts", ".mpg", ".mpeg", ".wmv",
                    ".flv", ".3gp", ".ogv", ".vob")

Job = tuple[Path, Path]  # (input, output)
Reporter = Callable[[FileReport], None]


@dataclass
class Batch:
    """The jobs of one command: ``jobs`` (input, output) in order; ``many``: the output is a folder;
    ``skipped``: videos a folder scan left out as this tool's own outputs or work (not inputs)."""

    jobs: list[Job]
    many: bool
    skipped: list[Path] = field(default_factory=list)


def output_tags() -> tuple[str, ...]:
    """Every file-name tag this tool writes (all layouts, anaglyph methods and name styles), lower case."""
    tags = {tag(layout, style, method).lower() for layout in LAYOUTS for style in STYLES for method in ANAGLYPHS}
    return tuple(sorted(t for t in tags if t))


def is_tagged_output(path: Path, tags: Sequence[str] | None = None) -> bool:
    """Whether ``path``'s name ends with a layout tag this tool writes (``a_LRF_Full_SBS.mkv``, ``a.3D.HSBS.mp4``)."""
    stem = Path(path).stem.lower()
    return any(stem.endswith(t) for t in (output_tags() if tags is None else tags))


def collect_inputs(inputs: Iterable[str | Path], recursive: bool = False, *,
                   exclude: Iterable[str | Path] = ()) -> tuple[list[tuple[Path, Path]], bool, list[Path]]:
    """(input, path relative to its root) for every input; whether a folder of videos was scanned; the videos
    the scan skipped.

    A named file is always an input. A folder is scanned for videos (recursively with ``recursive``); a folder
    without videos is one input, an image sequence. The scan skips hidden files and folders (this tool's work
    folders and partial files are hidden), everything below the folders of ``exclude`` (the batch's output
    folder), and videos named with a tag of :func:`output_tags` (reported in the third value).
    """
    items: list[tuple[Path, Path]] = []
    skipped: list[Path] = []
    scanned = False
    excluded = [Path(e).resolve() for e in exclude]
    tags = output_tags()
    for raw in inputs:
        p = Path(raw)
        if not p.is_dir():
            items.append((p, Path(p.name)))
            continue
        vids, tagged = [], []
        for f in sorted(p.glob("**/*" if recursive else "*")):
            rel = f.relative_to(p)
            if not f.is_file() or f.suffix.lower() not in VIDEO_EXTENSIONS or _hidden(rel):
                continue
            if _below(f.resolve(), excluded, root=p.resolve()):
                continue
            (tagged if is_tagged_output(f, tags) else vids).append((f, rel))
        if not vids and not tagged:
            items.append((p, Path(p.name)))  # an image sequence
        scanned = scanned or bool(vids or tagged)
        items.extend(vids)
        skipped.extend(f for f, _ in tagged)
    return items, scanned, skipped


def _hidden(rel: Path) -> bool:
    return any(part.startswith(".") for part in rel.parts)


def _below(f: Path, folders: list[Path], *, root: Path) -> bool:
    """Whether ``f`` lies in one of ``folders`` that is strictly inside the scanned ``root``."""
    return any(d != root and d in f.parents and root in d.parents for d in folders)


def plan_batch(inputs: Iterable[str | Path], output: str | Path, cfg: ConvertConfig, *,
               recursive: bool = False) -> Batch:
    """The jobs converting ``inputs`` to ``output``.

    With several inputs or a scanned folder, ``output`` is a folder: the input tree is mirrored below it, one
    ``.mkv`` per input (Matroska holds every audio and subtitle codec), named with the layout tag of the name
    style (``iw3`` unless ``cfg.output.name_style`` says otherwise) so that players detect the layout. With one
    file, ``output`` is the file name, kept unless a name style is asked for. Raises :class:`ValueError` when a
    batch is given an output with an extension.
    """
    out = Path(output)
    items, scanned, skipped = collect_inputs(inputs, recursive, exclude=[out])
    many = len(items) > 1 or scanned
    if many and out.suffix:
        raise ValueError(f"{out}: with several inputs or a folder, -o must be a folder (no extension)")
    o = cfg.output
    style = o.name_style or (BATCH_STYLE if many else "none")
    jobs = [(src, styled_path(out / rel.parent / f"{rel.stem if rel.suffix else rel.name}.mkv" if many else out,
                              o.layout, style, o.anaglyph))
            for src, rel in items]
    return Batch(jobs, many, skipped)


def _key(path: Path) -> str:
    # case-insensitive: outputs are often copied to exFAT, macOS or Windows drives, where a.mkv is A.mkv
    return str(Path(path).absolute().resolve()).casefold()


def refuse_collisions(jobs: Sequence[Job], cfg: ConvertConfig) -> dict[int, FileReport]:
    """The jobs (by index) refused because an earlier job writes the same output, or because their output is
    another job's input; every other job keeps distinct outputs. Outputs are compared ignoring case."""
    from .planner import output_paths

    inputs = {_key(src): src for src, _ in jobs}
    owners: dict[str, Path] = {}
    refused: dict[int, FileReport] = {}
    for i, (src, dst) in enumerate(jobs):
        outs = output_paths(Path(dst), cfg)
        clash = next(((o, owners[_key(o)]) for o in outs if _key(o) in owners), None)
        overwrite = next(((o, inputs[_key(o)]) for o in outs if _key(o) in inputs), None)
        if clash:
            message = (f"not converted: its output {clash[0]} is also the output of {clash[1]} (rename one of "
                       f"them, or convert this one on its own with -o NAME)")
        elif overwrite and _key(overwrite[1]) != _key(src):
            message = f"not converted: its output {overwrite[0]} is the input {overwrite[1]} of this batch"
        else:
            owners.update({_key(o): Path(src) for o in outs})
            continue
        refused[i] = FileReport(input=str(src), outputs=[], status="failed", message=message)
    return refused


def output_done(dst: Path, cfg: ConvertConfig) -> bool:
    """Whether every output of ``dst`` exists complete (an output of a source that lost frames is not)."""
    from .io.join import read_status
    from .planner import output_paths

    return all(p.exists() and read_status(p) == "ok" for p in output_paths(Path(dst), cfg))


def precheck(cfg: ConvertConfig, jobs: Sequence[Job], skip_existing: bool,
             on_report: Reporter | None = None) -> tuple[list[FileReport], list[Job]]:
    """(reports of the jobs decided without converting: refused or skipped, the jobs left to convert).

    Collisions are refused first (:func:`refuse_collisions`), then each job's paths are validated; a missing
    input is reported as such even when the weights are missing too.
    """
    from .engine import validate_paths

    on_report = on_report or (lambda r: None)
    refused = refuse_collisions(jobs, cfg)
    reports, todo = [], []
    for i, (src, dst) in enumerate(jobs):
        if i in refused:
            reports.append(refused[i])
        elif skip_existing and output_done(dst, cfg):
            reports.append(FileReport(input=str(src), outputs=[str(dst)], status="skipped", message="output exists"))
        else:
            try:
                validate_paths(Path(src), Path(dst), cfg)
                todo.append((Path(src), Path(dst)))
                continue
            except M2SError as exc:
                reports.append(FileReport(input=str(src), outputs=[], status="failed", message=str(exc)))
        on_report(reports[-1])
    return reports, todo


def run_batch(cfg: ConvertConfig, jobs: Sequence[Job], *, skip_existing: bool = False, resume: bool = False,
              progress: bool = True, on_report: Reporter | None = None) -> list[FileReport]:
    """Convert every (input, output) job with one loaded converter; returns every job's report.

    The jobs are prechecked (:func:`precheck`), then the models are loaded once (a
    :class:`~mono2stereo_conv.errors.WeightsError` propagates), then the files are converted in order, each report
    passed to ``on_report`` as it is known; an unexpected exception (a bug) fails its file, not the batch.
    ``KeyboardInterrupt`` propagates (``resume=True`` continues).
    """
    from tqdm.auto import tqdm

    from .converter import StereoConverter
    from .engine import convert_file

    on_report = on_report or (lambda r: None)
    reports, todo = precheck(cfg, jobs, skip_existing, on_report)
    if not todo:
        return reports
    converter = StereoConverter(cfg)
    converter.load()
    with tqdm(total=len(todo), unit="file", desc="batch", disable=not progress or len(todo) < 2) as bar:
        for src, dst in todo:
            try:
                rep = convert_file(src, dst, cfg, resume=resume, converter=converter, progress=progress)
            except Exception as exc:  # noqa: BLE001 - a bug met by one file does not stop the batch
                rep = FileReport(input=str(src), outputs=[], status="failed", message=describe_unexpected(exc))
            reports.append(rep)
            on_report(rep)
            bar.update(1)
    return reports


def summary_line(reports: Sequence[FileReport]) -> str | None:
    """"N of M file(s) converted[, K failed]" for a batch of several files, else None."""
    if len(reports) < 2:
        return None
    failed = sum(not r.ok for r in reports)
    return f"{len(reports) - failed} of {len(reports)} file(s) converted" + (f", {failed} failed" if failed else "")


def exit_code(reports: Sequence[FileReport]) -> int:
    """0 when every file was converted or skipped, 1 when one failed."""
    return 1 if any(not r.ok for r in reports) else 0


__all__ = ["Batch", "VIDEO_EXTENSIONS", "collect_inputs", "exit_code", "is_tagged_output", "output_done",
           "output_tags", "plan_batch", "precheck", "refuse_collisions", "run_batch", "summary_line"]
