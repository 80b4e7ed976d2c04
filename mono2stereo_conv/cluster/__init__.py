"""Scale-out on Ray: a batch of films, and the work units of each long film, spread over workers.

The result is the single-process result (same frames, timestamps, streams, metadata and the same pictures fed
to the encoder): a film is split at shot cuts found by the conversion's own shot detector in a decode-only
planning pass (:mod:`.units`), every unit is converted from the state a single run has there (:mod:`.worker`),
and the driver joins the units' segments in order (:mod:`.driver`). Ray is imported only when a cluster is used.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from ..config import ConvertConfig
from ..engine import FileReport
from .connect import ClusterSpec, connect, parse_cluster
from .driver import DEFAULT_UNIT_FRAMES, ClusterDriver

__all__ = ["DEFAULT_UNIT_FRAMES", "ClusterDriver", "ClusterSpec", "connect", "convert_on_cluster", "depth_on_cluster",
           "parse_cluster"]


def convert_on_cluster(cfg: ConvertConfig, jobs: Sequence[tuple[Path, Path]], cluster: str | ClusterSpec, *,
                       resume: bool = False, skip_existing: bool = False, unit_frames: int = DEFAULT_UNIT_FRAMES,
                       cpus_per_unit: float = 1, progress: bool = True, on_report: Callable[[FileReport], None] | None = None,
                       keep_work: bool = False, job_configs: dict | None = None) -> list[FileReport]:
    """Convert every (input, output) of ``jobs`` on the Ray cluster ``cluster`` (a ``--cluster`` value);
    ``job_configs``: a job's own settings (its depth file), by job."""
    spec = parse_cluster(cluster) if isinstance(cluster, str) else cluster
    ray = connect(spec)
    driver = ClusterDriver(ray, cfg, resume=resume, skip_existing=skip_existing, unit_frames=unit_frames,
                           cpus_per_unit=cpus_per_unit, progress=progress, on_report=on_report, keep_work=keep_work)
    return driver.run(jobs, job_configs)


def depth_on_cluster(cfg: ConvertConfig, jobs: Sequence[tuple[Path, Path]], cluster: str | ClusterSpec, *,
                     cpus_per_unit: float = 1, progress: bool = True,
                     on_report: Callable[[FileReport], None] | None = None) -> list[FileReport]:
    """``m2s depth`` of every (input, depth file) of ``jobs`` on the Ray cluster ``cluster``, a file per worker."""
    from .driver import export_depths

    ray = connect(parse_cluster(cluster) if isinstance(cluster, str) else cluster)
    return export_depths(ray, cfg, jobs, cpus_per_unit=cpus_per_unit, progress=progress, on_report=on_report)
