"""The driver of a cluster job: plans every file, streams the units to long-lived workers, verifies seams, joins.

The work runs on a pool of :class:`~.worker.UnitWorker` Ray actors, one per GPU (or CPU slot without a model),
each loading the models once for the whole job and handed one piece of work at a time (:class:`WorkerPool`; a
killed worker is restarted by Ray and its piece retried). Per file: a decode-only planning pass
(:mod:`.planning`: in ``plan_parts`` time ranges decoded in parallel and joined, or in one pass when they do not
join), one piece per unit (:func:`~.worker.convert_unit`), and the final join
(:func:`~mono2stereo_conv.io.join.join_segments` over every unit's segments, in order). The driver only
submits, waits and bookkeeps; the work folder beside each output (``Manifest.open``) holds ``plan.json``, the
unit entries and the segments, on storage every node sees. A re-run with ``resume`` reuses the plan and every
finished unit.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ..batch import output_done
from ..config import ConvertConfig
from ..engine import FileReport, output_plan_for, validate_paths, write_output
from ..errors import ConfigError, InputError, M2SError
from ..manifest import Manifest
from .planning import FilePlan, PlanPart, join_plan, plan_file, plan_part, plan_ranges, save_plan, saved_plan
from .units import Unit
from .worker import UnitResult, UnitWorker, convert_unit, export_depth_file, read_entry, segment_paths

log = logging.getLogger(__name__)
DEFAULT_UNIT_FRAMES = 1200
POLL_SECONDS = 0.5
TASK_RETRIES = 3  # a piece of work whose worker died is retried this often (on the restarted worker)


# -- what the workers run ------------------------------------------------------------------------------------
def _run_unit(src: str, dst: str, cfg: ConvertConfig, unit: dict, work: str, state: dict | None,
              progress, key: str) -> dict:
    report = (lambda n: progress.report.remote(key, n)) if progress is not None else None
    return dataclasses.asdict(convert_unit(src, dst, cfg, Unit(**unit), work, state=state, on_frames=report))


def _join(segments: list[str], src: str, dst: str, cfg: ConvertConfig, partial: bool) -> list[str]:
    """The single-process join (:func:`~mono2stereo_conv.engine.write_output`) with the same output plan."""
    from ..converter import StereoConverter
    from ..io.reader import VideoReader, open_input

    with open_input(src, deinterlace=cfg.input.deinterlace) as reader:
        plan = output_plan_for(reader, Path(dst), cfg, StereoConverter(cfg))
        source = src if isinstance(reader, VideoReader) else None
    return write_output([Path(s) for s in segments], source, plan, cfg, partial=partial)


class _Progress:
    """Frames encoded so far per unit (a re-run unit replaces its count, so nothing is counted twice)."""

    def __init__(self) -> None:
        self.done: dict[str, int] = {}

    def report(self, key: str, frames: int) -> None:
        self.done[key] = frames

    def total(self) -> int:
        return sum(self.done.values())


def unit_resources(cfg: ConvertConfig, cluster_gpus: float, cpus_per_unit: float = 1) -> dict:
    """``cpus_per_unit`` CPUs per unit (synthesis and encoding are CPU work: on a GPU node give each unit its share
    of the cores); plus one GPU when a model runs (depth model or diffusion fill) and the cluster has GPUs."""
    if not cpus_per_unit > 0:
        raise ValueError(f"cpus_per_unit must be > 0, got {cpus_per_unit}")
    model = cfg.depth.source != "file" or cfg.fill.method == "mono2stereo"
    gpu = model and cfg.device != "cpu" and cluster_gpus >= 1
    return {"num_cpus": cpus_per_unit, "num_gpus": 1 if gpu else 0}


def pool_size(ray, resources: dict) -> int:
    """How many workers asking for ``resources`` fit on the cluster's live nodes (a worker lives on one node)."""
    nodes = getattr(ray, "nodes", None)
    capacities = ([n.get("Resources", {}) for n in nodes() if n.get("Alive")] if nodes
                  else [ray.cluster_resources()])
    asked = [(key, amount) for key, amount in (("CPU", resources["num_cpus"]), ("GPU", resources["num_gpus"]))
             if amount]
    return sum(min(math.floor(node.get(key, 0) / amount + 1e-9) for key, amount in asked) for node in capacities)


def workers_for(ray, resources: dict) -> int:
    """:func:`pool_size`, refusing a cluster where no worker fits."""
    size = pool_size(ray, resources)
    if size < 1:
        raise ConfigError(f"no node of the cluster has the {resources['num_cpus']:g} CPU(s)"
                          + (" and the GPU" if resources["num_gpus"] else "") + " a worker asks for "
                          "(see --cpus-per-unit)")
    return size


class WorkerPool:
    """Long-lived :class:`~.worker.UnitWorker` actors, each handed one piece of work at a time from a queue on
    the driver (work streams to whichever worker is free). A worker process that dies is restarted by Ray and the
    piece it held is retried (``TASK_RETRIES`` times); :meth:`close` ends the workers and frees their memory."""

    def __init__(self, ray, size: int, resources: dict):
        self.ray = ray
        actor = ray.remote(max_restarts=-1, max_task_retries=TASK_RETRIES)(UnitWorker)
        self.workers = [actor.options(**resources, scheduling_strategy="SPREAD").remote() for _ in range(size)]
        self.idle = list(self.workers)
        self.queue: deque = deque()  # (method, fn, args, tag)
        self.running: dict = {}  # ObjectRef -> (worker, tag)

    @property
    def busy(self) -> bool:
        return bool(self.queue or self.running)

    def submit(self, method: str, fn: Callable, args: tuple, tag) -> None:
        """Queue ``fn(*args)`` to run as the worker's ``method`` (``call`` or ``unit``); ``tag`` comes back."""
        self.queue.append((method, fn, args, tag))
        self._dispatch()

    def drop(self, keep: Callable[[object], bool]) -> None:
        """Forget the queued work whose tag ``keep`` refuses (work already running finishes and is ignored)."""
        self.queue = deque(item for item in self.queue if keep(item[3]))

    def wait(self, timeout: float) -> list[tuple[object, object]]:
        """(tag, ObjectRef) of the work that finished within ``timeout`` seconds; its workers take the next."""
        ready, _ = self.ray.wait(list(self.running), num_returns=1, timeout=timeout)
        done = []
        for ref in ready:
            worker, tag = self.running.pop(ref)
            self.idle.append(worker)
            done.append((tag, ref))
        self._dispatch()
        return done

    def _dispatch(self) -> None:
        while self.idle and self.queue:
            method, fn, args, tag = self.queue.popleft()
            worker = self.idle.pop(0)
            self.running[getattr(worker, method).remote(fn, *args)] = (worker, tag)

    def stats(self) -> list[dict]:
        """Each worker's :meth:`~.worker.UnitWorker.stats` (of its current process)."""
        return self.ray.get([w.stats.remote() for w in self.workers])

    def close(self) -> None:
        for worker in self.workers:
            self.ray.kill(worker)


def export_depths(ray, cfg: ConvertConfig, jobs: Sequence[tuple[Path, Path]], *, cpus_per_unit: float = 1,
                  progress: bool = True, on_report: Callable[[FileReport], None] | None = None) -> list[FileReport]:
    """``m2s depth`` of every (input, depth file) job on the worker pool, one file per worker at a time, the
    depth model loaded once per worker; returns the reports in job order."""
    from tqdm.auto import tqdm

    on_report, cfg = on_report or (lambda r: None), _absolute_paths(cfg)
    resources = unit_resources(cfg, ray.cluster_resources().get("GPU", 0), cpus_per_unit)
    pool = WorkerPool(ray, workers_for(ray, resources), resources)
    reports: list[FileReport | None] = [None] * len(jobs)
    try:
        for i, (src, dst) in enumerate(jobs):
            Path(dst).parent.mkdir(parents=True, exist_ok=True)
            pool.submit("unit", export_depth_file, (str(Path(src).absolute()), str(Path(dst).absolute()), cfg), i)
        with tqdm(total=len(jobs), unit="file", desc="depth", disable=not progress) as bar:
            while pool.busy:
                for i, ref in pool.wait(POLL_SECONDS):
                    reports[i] = _depth_report(ray, ref, *jobs[i])
                    on_report(reports[i])
                    bar.update(1)
    finally:
        pool.close()
    return [r for r in reports if r is not None]


def _depth_report(ray, ref, src: Path, dst: Path) -> FileReport:
    try:
        frames, seconds = ray.get(ref)
    except Exception as exc:  # noqa: BLE001 - a failed file must not stop the batch
        return FileReport(input=str(src), outputs=[], status="failed", message=_message(exc))
    return FileReport(input=str(src), outputs=[str(dst)], status="ok", frames=frames, seconds=seconds)


def _message(exc: BaseException) -> str:
    """The one line of a failed piece of work: the package's own error as it is, else its type and text."""
    cause = getattr(exc, "cause", None) or exc
    return str(cause) if isinstance(cause, M2SError) else f"{type(cause).__name__}: {cause}"


# -- the driver ----------------------------------------------------------------------------------------------
@dataclass
class _Job:
    index: int
    src: Path
    dst: Path
    manifest: Manifest
    report: FileReport
    cfg: ConvertConfig
    started: float = field(default_factory=time.perf_counter)
    plan: FilePlan | None = None
    units: list[Unit] = field(default_factory=list)
    results: dict[int, UnitResult] = field(default_factory=dict)
    parts: list[PlanPart | None] = field(default_factory=list)  # the planning parts received so far
    reused: int = 0
    reseeded: int = 0
    verified: int = 0
    failed: bool = False

    @property
    def work(self) -> Path:
        return self.manifest.folder


class ClusterDriver:
    """Runs a batch of (input, output) jobs on the connected Ray cluster.

    Args:
        ray: the connected ``ray`` module (:func:`~.connect.connect`).
        cfg: the validated settings (paths in it are made absolute: workers may run elsewhere).
        resume: reuse the plans and finished units of interrupted jobs.
        unit_frames: about this many frames per unit.
        cpus_per_unit: CPUs each worker asks Ray for (with one GPU when a model runs on a GPU cluster).
        plan_parts: how many time ranges the planning pass of each file is decoded in, in parallel, spread over the
            nodes (None: one per ``PLAN_PART_FRAMES`` frames, at most one per node of the cluster).
        on_report: called with each file's :class:`FileReport` as it finishes.
        keep_work: keep the work folders (debugging).
    """

    def __init__(self, ray, cfg: ConvertConfig, *, resume: bool = False, skip_existing: bool = False,
                 unit_frames: int = DEFAULT_UNIT_FRAMES, cpus_per_unit: float = 1, progress: bool = True,
                 on_report: Callable[[FileReport], None] | None = None, keep_work: bool = False,
                 plan_parts: int | None = None):
        if unit_frames < 1:
            raise ValueError(f"unit_frames must be >= 1, got {unit_frames}")
        self.ray, self.cfg = ray, _absolute_paths(cfg)
        self.resume, self.skip_existing, self.unit_frames = resume, skip_existing, unit_frames
        self.show_progress, self.on_report, self.keep_work = progress, on_report or (lambda r: None), keep_work
        self.resources = unit_resources(self.cfg, ray.cluster_resources().get("GPU", 0), cpus_per_unit)
        self.workers = workers_for(ray, self.resources)
        self.plan_parts = plan_parts
        self.worker_stats: list[dict] = []  # after :meth:`run`: each worker's model loads and units
        self._frames_total = self._frames_reused = 0

    def run(self, jobs: Sequence[tuple[Path, Path]], configs: dict | None = None) -> list[FileReport]:
        """Convert every job on a pool of long-lived workers; returns the reports in job order. ``configs``: a
        job's own settings (its depth file), by job."""
        self._configs = {job: _absolute_paths(c) for job, c in (configs or {}).items()}
        self._progress = self.ray.remote(num_cpus=0)(_Progress).remote()
        self.pool = WorkerPool(self.ray, self.workers, self.resources)
        try:
            return self._run(jobs)
        finally:
            try:
                self.worker_stats = self.pool.stats()
                loads = [s for stats in self.worker_stats for s in stats["load_seconds"]]
                log.info("%d worker(s) loaded the models %d time(s) in %.1f s", self.workers, len(loads), sum(loads))
            finally:
                self.pool.close()

    def _run(self, jobs: Sequence[tuple[Path, Path]]) -> list[FileReport]:
        from tqdm.auto import tqdm

        from ..batch import refuse_collisions

        reports: list[FileReport | None] = [None] * len(jobs)
        refused = refuse_collisions(jobs, self.cfg)
        self._bar = tqdm(total=0, unit="frame", desc="cluster", dynamic_ncols=True, disable=not self.show_progress)
        try:
            for i, (src, dst) in enumerate(jobs):
                cfg = self._configs.get((src, dst), self.cfg)
                job = refused.get(i) or self._start(i, Path(src).absolute(), Path(dst).absolute(), cfg)
                if isinstance(job, FileReport):
                    reports[i] = job
                    self.on_report(job)
            while self.pool.busy:
                for job in self._wait():
                    reports[job.index] = job.report
                    self.on_report(job.report)
        finally:
            self._bar.close()
        return [r for r in reports if r is not None]

    # -- per file ----------------------------------------------------------------------------------------
    def _start(self, index: int, src: Path, dst: Path, cfg: ConvertConfig) -> _Job | FileReport:
        report = FileReport(input=str(src), outputs=[], status="failed")
        if self.skip_existing and output_done(dst, cfg):
            return FileReport(input=str(src), outputs=[str(dst)], status="skipped", message="output exists")
        try:
            report.outputs = [str(o) for o in validate_paths(src, dst, cfg)]
            manifest = Manifest.open(src, dst, cfg, resume=self.resume)
        except M2SError as exc:
            report.message = str(exc)
            return report
        job = _Job(index, src, dst, manifest, report, cfg)
        plan = self._saved_plan(job) if self.resume else None
        if plan is not None:
            try:
                self._planned(job, plan, fresh=False)
            except M2SError as exc:
                self._fail(job, exc)
                return job.report
        else:
            try:
                self._submit_plan(job)
            except M2SError as exc:
                self._fail(job, exc)
                return job.report
        return job

    def _submit_plan(self, job: _Job) -> None:
        ranges = plan_ranges(job.src, job.cfg, self.plan_parts, _node_count(self.ray))
        if len(ranges) == 1:
            self._submit(plan_file, (str(job.src), job.cfg, self.unit_frames), job, "plan")
            return
        job.parts = [None] * len(ranges)
        for number, (start, end) in enumerate(ranges):
            self._submit(plan_part, (str(job.src), job.cfg, start, end), job, "part", number)

    def _joined(self, job: _Job) -> None:
        """Every planning part is in: the plan, or one pass of the whole file when the parts do not join."""
        plan = join_plan(job.parts, job.cfg, self.unit_frames)
        job.parts = []
        if plan is None:
            log.info("%s: the planning parts do not join; planning in one pass", job.src)
            self._submit(plan_file, (str(job.src), job.cfg, self.unit_frames), job, "plan")
        else:
            self._planned(job, plan, fresh=True)

    def _saved_plan(self, job: _Job) -> FilePlan | None:
        return saved_plan(job.work, self.unit_frames)

    def _planned(self, job: _Job, plan: FilePlan, *, fresh: bool) -> None:
        if fresh:
            save_plan(job.work, plan)
        if plan.total == 0:
            errors = plan.decode_errors
            raise InputError(f"{job.src}: no frame could be decoded" + (f" ({errors[0]})" if errors else ""))
        job.plan, job.units = plan, list(plan.units)
        self._frames_total += plan.total
        for unit in job.units:
            entry = read_entry(job.work, unit)
            if entry is not None:
                job.results[unit.number], job.reused = entry, job.reused + 1
                self._frames_reused += entry.frames
            else:
                self._submit_unit(job, unit, None, "unit")
        self._bar.total = self._frames_total
        if len(job.results) == len(job.units):
            self._verify(job)

    def _submit_unit(self, job: _Job, unit: Unit, state: dict | None, kind: str) -> None:
        self._submit(_run_unit, (str(job.src), str(job.dst), job.cfg, unit.to_dict(), str(job.work), state,
                                 self._progress, f"{job.index}:{unit.number}"), job, kind, unit.number)

    def _submit(self, fn: Callable, args: tuple, job: _Job, kind: str, number: int = -1) -> None:
        self.pool.submit("unit" if kind in ("unit", "reseed") else "call", fn, args, (job, kind, number))

    def _verify(self, job: _Job) -> None:
        """Walk the seams in order; a unit whose warm-up missed its predecessor's state is re-run from it."""
        while job.verified < len(job.units):
            unit = job.units[job.verified]
            result = job.results[unit.number]
            if result.seam_state is not None:
                before = job.results[unit.number - 1].end_state
                if not same_seam(result.seam_state, before):
                    job.reseeded += 1
                    self._submit_unit(job, unit, before, "reseed")
                    return
            job.verified += 1
        paths = [str(p) for n in range(len(job.units)) for p in segment_paths(job.work, job.results[n])]
        self._submit(_join, (paths, str(job.src), str(job.dst), job.cfg, job.plan.status == "partial"),
                     job, "join")

    # -- events ------------------------------------------------------------------------------------------
    def _wait(self) -> list[_Job]:
        """Handle what finished within one poll; returns the jobs that completed (or failed)."""
        ready = self.pool.wait(POLL_SECONDS)
        done = self.ray.get(self._progress.total.remote())
        self._bar.n = min(self._bar.total, done + self._frames_reused)
        self._bar.refresh()
        finished = []
        for (job, kind, number), ref in ready:
            if job.failed:
                continue
            try:
                value = self.ray.get(ref)
                if self._handle(job, kind, number, value):
                    finished.append(job)
            except Exception as exc:  # noqa: BLE001 - a failed file must not stop the batch
                self._fail(job, exc)
                finished.append(job)
        return finished

    def _handle(self, job: _Job, kind: str, number: int, value) -> bool:
        if kind == "plan":
            self._planned(job, value, fresh=True)
        elif kind == "part":
            job.parts[number] = value
            if all(part is not None for part in job.parts):
                self._joined(job)
        elif kind in ("unit", "reseed"):
            job.results[number] = UnitResult(**value)
            if kind == "reseed" or len(job.results) == len(job.units):
                self._verify(job)
        else:
            self._finish(job, value)
            return True
        return False

    def _finish(self, job: _Job, warnings: list[str]) -> None:
        report, plan = job.report, job.plan
        report.frames, report.seconds = plan.total, time.perf_counter() - job.started
        report.status, report.warnings = plan.status, list(plan.warnings) + list(warnings)
        notes = [plan.message] if plan.message else []
        if job.reused:
            notes.append(f"{job.reused} of {len(job.units)} units reused")
        if job.reseeded:
            notes.append(f"{job.reseeded} unit(s) re-run from the predecessor's state (warm-up too short)")
        report.message = "; ".join(notes)
        if not self.keep_work:
            job.manifest.remove()

    def _fail(self, job: _Job, exc: BaseException) -> None:
        job.failed = True
        self.pool.drop(lambda tag: tag[0] is not job)
        job.report.message = _message(exc)
        job.report.seconds = time.perf_counter() - job.started
        log.debug("cluster job %s failed", job.src, exc_info=exc)


def _node_count(ray) -> int:
    """The cluster's live nodes (1 when the ``ray`` module cannot say)."""
    nodes = getattr(ray, "nodes", None)
    return max(1, sum(1 for node in nodes() if node.get("Alive"))) if nodes else 1


def same_seam(seam: dict, before: dict) -> bool:
    """The warm-up's state after frame ``first - 1`` equals the predecessor's: the statistics EMA and the shot
    detector's last histogram and the comfort model's rate-limited shift and gain (shot numbers are per unit and
    differ)."""
    return (seam["statistics"]["ema"] == before["statistics"]["ema"]
            and seam["shots"]["histogram"] == before["shots"]["histogram"]
            and seam["mapping"]["last"] == before["mapping"]["last"]
            and seam.get("window") == before.get("window"))


def _absolute_paths(cfg: ConvertConfig) -> ConvertConfig:
    if not cfg.depth.path:
        return cfg
    return dataclasses.replace(cfg, depth=dataclasses.replace(cfg.depth, path=str(Path(cfg.depth.path).resolve())))
