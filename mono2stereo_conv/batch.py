"""Batches: the inputs a command names -> (input, output) jobs -> conversions -> one report per input.

Public API (used by ``m2s convert``, the Ray driver and the Python API):

* :func:`collect_inputs`: the videos (and, into a folder output, the photos) of the named files and folders (a
  folder without them is one image-sequence input); a folder scan skips hidden entries (work folders
  ``.NAME.m2s-work``, ``.NAME.partial.mkv``), the batch's own output folder, and files whose name ends with a
  layout tag this tool writes (earlier outputs, stereo photos), MPO files (already stereo), and depth files beside
  their video (``<stem>_depth.*``, ``<stem>.depth.*``).
* :func:`plan_batch`: inputs + ``-o`` -> :class:`Batch` (jobs mirroring the input tree, one ``.mkv`` per video,
  one picture per photo: :mod:`mono2stereo_conv.photo`; a job is a photo job when its output is an image).
* :func:`refuse_collisions`: two jobs never share an output: the later one (in job order) is refused with a line
  naming both, before anything is converted; so is a job whose output is another job's input.
* :func:`precheck`: the jobs decided without converting (skipped, refused) and the ones left to convert.
* :func:`run_batch`: convert the jobs with one loaded converter (the videos, then the photos in one
  :class:`~mono2stereo_conv.photo.PhotoBatch`); :func:`exit_code`, :func:`summary_line`.
* Depth as a reusable asset: :func:`plan_depth_batch` (``m2s depth``: ``<stem>.depth.mkv`` in the mirrored
  tree), :func:`run_depth_batch`, and :func:`depth_configs` (``--depth DIR``: each input's depth found by its
  mirrored relative path, or beside the input as ``<stem>_depth.*`` / ``<stem>.depth.*``).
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
    relative: list[Path] = field(default_factory=list)  # each job's input relative to the folder it was found in


def output_tags() -> tuple[str, ...]:
    """Every file-name tag this tool writes (all layouts, anaglyph methods and name styles), lower case."""
    tags = {tag(layout, style, method).lower() for layout in LAYOUTS for style in STYLES for method in ANAGLYPHS}
    return tuple(sorted(t for t in tags if t))


def is_tagged_output(path: Path, tags: Sequence[str] | None = None) -> bool:
    """Whether ``path``'s name ends with a layout tag this tool writes (``a_LRF_Full_SBS.mkv``, ``a.3D.HSBS.mp4``)."""
    stem = Path(path).stem.lower()
    return any(stem.endswith(t) for t in (output_tags() if tags is None else tags))


def collect_inputs(inputs: Iterable[str | Path], recursive: bool = False, *, exclude: Iterable[str | Path] = (),
                   photos: bool = False) -> tuple[list[tuple[Path, Path]], bool, list[Path]]:
    """(input, path relative to its root) for every input; whether a folder of videos (or photos) was scanned; the
    files the scan skipped.

    A named file is always an input. A folder is scanned for videos, and with ``photos`` for photos too
    (recursively with ``recursive``); a folder without them is one input, an image sequence. The scan skips hidden
    files and folders (this tool's work folders and partial files are hidden), everything below the folders of
    ``exclude`` (the batch's output folder), and files named with a tag of :func:`output_tags` or MPO files
    (stereo already; reported in the third value).
    """
    from .photo import PHOTO_EXTENSIONS

    wanted = VIDEO_EXTENSIONS + (PHOTO_EXTENSIONS if photos else ())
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
            if not f.is_file() or f.suffix.lower() not in wanted or _hidden(rel):
                continue
            if _below(f.resolve(), excluded, root=p.resolve()):
                continue
            stereo = is_tagged_output(f, tags) or f.suffix.lower() == ".mpo"
            (tagged if stereo else vids).append((f, rel))
        vids, depths = _without_depth_files(vids)
        tagged += depths
        if not vids and not tagged:
            items.append((p, Path(p.name)))  # an image sequence
        scanned = scanned or bool(vids or tagged)
        items.extend(vids)
        skipped.extend(f for f, _ in tagged)
    return items, scanned, skipped


def _without_depth_files(vids: list[tuple[Path, Path]]) -> tuple[list, list]:
    """(the videos, the depth files beside them: ``<stem>_depth.*`` / ``<stem>.depth.*`` next to a video ``<stem>.*``,
    which are not inputs)."""
    stems = {(f.parent, f.stem) for f, _ in vids}

    def is_depth(f: Path) -> bool:
        return any(f.stem.endswith(end) and (f.parent, f.stem[:-len(end)]) in stems for end in ("_depth", DEPTH_SUFFIX))

    return [v for v in vids if not is_depth(v[0])], [v for v in vids if is_depth(v[0])]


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
    from .photo import is_photo

    out = Path(output)
    items, scanned, skipped = collect_inputs(inputs, recursive, exclude=[out], photos=not out.suffix)
    # a photo into a folder is a batch of one
    many = len(items) > 1 or scanned or (not out.suffix and any(is_photo(s) and s.is_file() for s, _ in items))
    if many and out.suffix:
        raise ValueError(f"{out}: with several inputs or a folder, -o must be a folder (no extension)")
    style = cfg.output.name_style or (BATCH_STYLE if many else "none")
    return Batch([(src, _output_name(src, rel, out, cfg, style, many)) for src, rel in items], many, skipped,
                 [rel for _, rel in items])


def _output_name(src: Path, rel: Path, out: Path, cfg: ConvertConfig, style: str, many: bool) -> Path:
    """OUT itself for a single input, else OUT/<the input's relative path> with the batch's extension (.mkv for
    videos; photos: ``output.image_format`` or the input's format); plus the style's tag (none for an MPO: the
    file itself says it is stereo)."""
    from .photo import is_photo, output_suffix

    o = cfg.output
    if many:
        photo = is_photo(src) and src.is_file()
        out = out / rel.parent / f"{rel.stem if rel.suffix else rel.name}{output_suffix(src, cfg) if photo else '.mkv'}"
    if out.suffix.lower() == ".mpo":
        return out
    return styled_path(out, o.layout, style, o.anaglyph)


def is_photo_job(dst: Path) -> bool:
    """Whether a job writes a photo (its output is an image), not a video."""
    from .photo import is_photo_output

    return is_photo_output(dst)


def job_outputs(dst: Path, cfg: ConvertConfig) -> list[Path]:
    """The file(s) a job writes (two-stream: ``_L`` / ``_R``; an MPO: one)."""
    from .photo import photo_outputs
    from .planner import output_paths

    return photo_outputs(Path(dst), cfg) if is_photo_job(dst) else output_paths(Path(dst), cfg)


def _key(path: Path) -> str:
    # case-insensitive: outputs are often copied to exFAT, macOS or Windows drives, where a.mkv is A.mkv
    return str(Path(path).absolute().resolve()).casefold()


def refuse_collisions(jobs: Sequence[Job], cfg: ConvertConfig) -> dict[int, FileReport]:
    """The jobs (by index) refused because an earlier job writes the same output, or because their output is
    another job's input; every other job keeps distinct outputs. Outputs are compared ignoring case."""
    inputs = {_key(src): src for src, _ in jobs}
    owners: dict[str, Path] = {}
    refused: dict[int, FileReport] = {}
    for i, (src, dst) in enumerate(jobs):
        outs = job_outputs(Path(dst), cfg)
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
    """Whether every output of ``dst`` exists complete (an output of a source that lost frames is not; a photo is
    written whole or not at all)."""
    from .io.join import read_status

    if is_photo_job(dst):
        return all(p.exists() for p in job_outputs(dst, cfg))
    return all(p.exists() and read_status(p) == "ok" for p in job_outputs(dst, cfg))


def precheck(cfg: ConvertConfig, jobs: Sequence[Job], skip_existing: bool,
             on_report: Reporter | None = None, *, resume: bool = False) -> tuple[list[FileReport], list[Job]]:
    """(reports of the jobs decided without converting: refused or skipped, the jobs left to convert).

    Collisions are refused first (:func:`refuse_collisions`), then each job's paths are validated; a missing
    input is reported as such even when the weights are missing too. A photo's existing output is finished, so
    ``resume`` skips it too.
    """
    from .engine import validate_paths
    from .photo import photo_job

    on_report = on_report or (lambda r: None)
    refused = refuse_collisions(jobs, cfg)
    reports, todo = [], []
    for i, (src, dst) in enumerate(jobs):
        photo = is_photo_job(dst)
        if i in refused:
            reports.append(refused[i])
        elif (skip_existing or (resume and photo)) and output_done(dst, cfg):
            reports.append(FileReport(input=str(src), outputs=[str(p) for p in job_outputs(dst, cfg)],
                                      status="skipped", message="output exists"))
        else:
            try:
                (photo_job if photo else validate_paths)(Path(src), Path(dst), cfg)
                todo.append((Path(src), Path(dst)))
                continue
            except M2SError as exc:
                reports.append(FileReport(input=str(src), outputs=[], status="failed", message=str(exc)))
        on_report(reports[-1])
    return reports, todo


def run_batch(cfg: ConvertConfig, jobs: Sequence[Job], *, skip_existing: bool = False, resume: bool = False,
              progress: bool = True, on_report: Reporter | None = None,
              report_script: bool = False, job_configs: dict[Job, ConvertConfig] | None = None) -> list[FileReport]:
    """Convert every (input, output) job with one loaded converter; returns every job's report.

    The jobs are prechecked (:func:`precheck`), then the models are loaded once (a
    :class:`~mono2stereo_conv.errors.WeightsError` propagates), then the files are converted in order, each report
    passed to ``on_report`` as it is known; an unexpected exception (a bug) fails its file, not the batch.
    ``KeyboardInterrupt`` propagates (``resume=True`` continues). ``report_script``: also write each film's depth
    script beside its output (``convert_file``'s ``report_script``). ``job_configs``: a job's own settings (its
    depth file, :func:`depth_configs`); its converter shares the loaded hole filler.
    """
    from tqdm.auto import tqdm

    from .converter import StereoConverter
    from .engine import convert_file
    from .photo import PhotoBatch, check_batch, photo_job

    on_report = on_report or (lambda r: None)
    check_batch(cfg, sum(is_photo_job(dst) for _, dst in jobs))
    reports, todo = precheck(cfg, jobs, skip_existing, on_report, resume=resume)
    if not todo:
        return reports
    configs = job_configs or {}
    converter = StereoConverter(configs.get(todo[0], cfg))
    converter.load()
    if configs and any(is_photo_job(dst) for _, dst in todo):
        for src, dst in [job for job in todo if is_photo_job(job[1])]:
            reports.append(FileReport(input=str(src), outputs=[], status="failed",
                                      message="--depth DIR gives videos their depth; convert a photo with --depth FILE"))
            on_report(reports[-1])
        todo = [job for job in todo if not is_photo_job(job[1])]
    photos = [photo_job(src, dst, cfg) for src, dst in todo if is_photo_job(dst)]
    videos = [(src, dst) for src, dst in todo if not is_photo_job(dst)]
    with tqdm(total=len(videos), unit="file", desc="batch", disable=not progress or len(videos) < 2) as bar:
        for src, dst in videos:
            own = configs.get((src, dst), cfg)
            try:
                rep = convert_file(src, dst, own, resume=resume, progress=progress, report_script=report_script,
                                   converter=converter if own is cfg else converter.sharing_filler(own))
            except Exception as exc:  # noqa: BLE001 - a bug met by one file does not stop the batch
                rep = FileReport(input=str(src), outputs=[], status="failed", message=describe_unexpected(exc))
            reports.append(rep)
            on_report(rep)
            bar.update(1)
    if photos:
        reports += PhotoBatch(cfg, converter, on_report=on_report, progress=progress).run(photos)
    return reports


# -- depth as a reusable asset -----------------------------------------------------------------------------
DEPTH_SUFFIX = ".depth"  # m2s depth writes <stem>.depth.mkv


def depth_name(rel: Path) -> Path:
    """The depth file ``m2s depth`` writes for the input at ``rel`` (relative to its folder): ``<stem>.depth.mkv``."""
    return rel.parent / f"{rel.stem if rel.suffix else rel.name}{DEPTH_SUFFIX}.mkv"


def plan_depth_batch(inputs: Iterable[str | Path], output: str | Path, *, recursive: bool = False) -> Batch:
    """The jobs of ``m2s depth``: with several inputs or a scanned folder, ``output`` is a folder mirroring the
    input tree, one :func:`depth_name` per input; with one input, ``output`` is the depth file (``.mkv``)."""
    out = Path(output)
    items, scanned, skipped = collect_inputs(inputs, recursive, exclude=[out])
    many = len(items) > 1 or scanned
    if many and out.suffix:
        raise ValueError(f"{out}: with several inputs or a folder, -o must be a folder (no extension)")
    if not many and out.suffix.lower() not in (".mkv", ".mka", ".mk3d"):
        raise ValueError(f"{out}: the depth video is Matroska: give a .mkv output")
    jobs = [(src, out / depth_name(rel) if many else out) for src, rel in items]
    return Batch(jobs, many, skipped, [rel for _, rel in items])


def depth_candidates(src: Path, rel: Path, depth_dir: Path) -> list[Path]:
    """Where the depth of input ``src`` (found at ``rel`` below its folder) is looked for, in order: the name
    ``m2s depth`` writes in ``depth_dir``'s mirrored tree, ``<stem>_depth.*`` and ``<stem>.depth.*`` there, then
    the same two beside the input. A pattern ``*`` stands for any video or image extension."""
    stem = rel.stem if rel.suffix else rel.name
    mirrored = depth_dir / rel.parent
    return [depth_dir / depth_name(rel), mirrored / f"{stem}_depth.*", mirrored / f"{stem}{DEPTH_SUFFIX}.*",
            src.parent / f"{stem}_depth.*", src.parent / f"{stem}{DEPTH_SUFFIX}.*"]


def find_depth(src: Path, rel: Path, depth_dir: Path) -> Path | None:
    """The first existing :func:`depth_candidates` file, else None."""
    from .io.reader import IMAGE_EXTENSIONS

    for pattern in depth_candidates(Path(src), Path(rel), Path(depth_dir)):
        if "*" not in pattern.name:
            if pattern.is_file():
                return pattern
            continue
        found = sorted(f for f in pattern.parent.glob(pattern.name) if f.is_file() and f.suffix.lower() in
                       VIDEO_EXTENSIONS + IMAGE_EXTENSIONS) if pattern.parent.is_dir() else []
        if found:
            return found[0]
    return None


def is_depth_library(cfg: ConvertConfig) -> bool:
    """Whether ``--depth`` names a folder of per-input depth files rather than one depth (a folder of depth
    images for a single input holds images only: it is one depth)."""
    from .io.reader import IMAGE_EXTENSIONS

    path = Path(cfg.depth.path) if cfg.depth.source == "file" and cfg.depth.path else None
    if path is None or not path.is_dir():
        return False
    return not any(f.suffix.lower() in IMAGE_EXTENSIONS for f in path.iterdir() if f.is_file())


def depth_configs(cfg: ConvertConfig, batch: Batch) -> tuple[dict[int, ConvertConfig], dict[int, FileReport]]:
    """With ``--depth DIR`` (:func:`is_depth_library`): each job's settings with its own depth file (by job index),
    and a failed report for each job whose depth is missing, naming where it was looked for."""
    import dataclasses

    root = Path(cfg.depth.path)
    configs, missing = {}, {}
    for i, ((src, _), rel) in enumerate(zip(batch.jobs, batch.relative, strict=True)):
        found = find_depth(Path(src), rel, root)
        if found is None:
            looked = ", ".join(str(c) for c in depth_candidates(Path(src), rel, root))
            missing[i] = FileReport(input=str(src), outputs=[], status="failed",
                                    message=f"no depth for it in {root} (looked for {looked}); write it with "
                                            f"`m2s depth` first")
        else:
            configs[i] = dataclasses.replace(cfg, depth=dataclasses.replace(cfg.depth, path=str(found)))
    return configs, missing


def depth_done(dst: Path) -> bool:
    """Whether the depth file ``dst`` is complete (``m2s depth`` renames it to its name only when it is)."""
    from .depth.export import is_depth_export

    return Path(dst).is_file() and is_depth_export(dst)


def run_depth_batch(cfg: ConvertConfig, jobs: Sequence[Job], *, skip_existing: bool = False,
                    progress: bool = True, on_report: Reporter | None = None) -> list[FileReport]:
    """Write the depth of every (input, depth file) job with one loaded depth source; returns every report.

    Jobs whose depth file is complete are skipped with ``skip_existing`` (``--skip-existing``, ``--resume``: a
    killed export leaves only a hidden partial file, redone). Collisions are refused first; an error or a bug
    fails its file, not the batch; ``KeyboardInterrupt`` propagates.
    """
    from tqdm.auto import tqdm

    from .depth.export import load_depth_source, write_depth_video

    on_report = on_report or (lambda r: None)
    reports, todo = depth_precheck(cfg, jobs, skip_existing, on_report)
    if not todo:
        return reports
    source = load_depth_source(cfg)
    with tqdm(total=len(todo), unit="file", desc="batch", disable=not progress or len(todo) < 2) as bar:
        for src, dst in todo:
            reports.append(depth_report(src, dst, lambda: write_depth_video(src, dst, cfg, progress=progress,
                                                                            source=source)))
            on_report(reports[-1])
            bar.update(1)
    return reports


def depth_precheck(cfg: ConvertConfig, jobs: Sequence[Job], skip_existing: bool,
                   on_report: Reporter) -> tuple[list[FileReport], list[Job]]:
    """(reports of the depth jobs decided without work: refused collisions, complete depth files skipped with
    ``skip_existing``, missing inputs; the jobs left to do)."""
    refused = refuse_collisions(jobs, cfg)
    reports, todo = [], []
    for i, (src, dst) in enumerate(jobs):
        if i in refused or (skip_existing and depth_done(dst)):
            reports.append(refused.get(i) or FileReport(input=str(src), outputs=[str(dst)], status="skipped",
                                                        message="depth exists"))
        elif not Path(src).exists():
            reports.append(FileReport(input=str(src), outputs=[], status="failed", message="no such file or folder"))
        else:
            todo.append((Path(src), Path(dst)))
            continue
        on_report(reports[-1])
    return reports, todo


def depth_report(src: Path, dst: Path, write: Callable[[], int]) -> FileReport:
    """The report of one depth export ``write()`` (returns its frame count); an error fails the file only."""
    import time

    started = time.perf_counter()
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        frames = write()
    except (M2SError, OSError) as exc:
        return FileReport(input=str(src), outputs=[], status="failed", message=str(exc))
    except Exception as exc:  # noqa: BLE001 - a bug met by one file does not stop the batch
        return FileReport(input=str(src), outputs=[], status="failed", message=describe_unexpected(exc))
    return FileReport(input=str(src), outputs=[str(dst)], status="ok", frames=frames,
                      seconds=time.perf_counter() - started)


def summary_line(reports: Sequence[FileReport]) -> str | None:
    """"N of M file(s) converted[, K failed]" for a batch of several files, else None."""
    if len(reports) < 2:
        return None
    failed = sum(not r.ok for r in reports)
    return f"{len(reports) - failed} of {len(reports)} file(s) converted" + (f", {failed} failed" if failed else "")


def exit_code(reports: Sequence[FileReport]) -> int:
    """0 when every file was converted or skipped, 1 when one failed."""
    return 1 if any(not r.ok for r in reports) else 0


__all__ = ["Batch", "VIDEO_EXTENSIONS", "collect_inputs", "depth_configs", "depth_name", "exit_code", "find_depth",
           "is_depth_library", "is_photo_job", "is_tagged_output", "job_outputs", "output_done", "output_tags",
           "plan_batch", "plan_depth_batch", "precheck", "refuse_collisions", "run_batch", "run_depth_batch",
           "summary_line"]
