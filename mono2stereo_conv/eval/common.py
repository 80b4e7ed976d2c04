"""What the evaluations share: the result record, the per-sample loop, and where prediction files are found.

Prediction files are looked up as ``PRED_DIR/<sample name>.<ext>`` (a name may contain ``/``, e.g. the
Mono2Stereo groups, which then are sub-folders of PRED_DIR).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import metrics as metric_fns
from .datasets import StereoSample, find_file, read_npy

Predictor = Callable[[StereoSample], np.ndarray]


@dataclass
class EvalResult:
    """Per-sample metric rows (each with a ``name``) and their mean (``name = "mean"``)."""

    task: str
    rows: list[dict] = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    extra_summary: dict = field(default_factory=dict)

    @property
    def summary(self) -> dict:
        numeric = [{k: v for k, v in row.items() if k != "name"} for row in self.rows]
        return {"name": "mean", "samples": len(self.rows), **metric_fns.mean_metrics(numeric), **self.extra_summary}

    def as_dict(self) -> dict:
        return {"task": self.task, "settings": self.settings, "summary": self.summary, "samples": self.rows}


def limited_samples(samples: Iterable[StereoSample], limit: int | None) -> Iterable[StereoSample]:
    """The first ``limit`` samples (all of them when ``limit`` is None), read one at a time."""
    for index, sample in enumerate(samples):
        if limit is not None and index >= limit:
            return
        yield sample


def figure_path(figures_dir: str | Path, name: str) -> Path:
    """Where a sample's figure goes: ``figures_dir/<sample name>.png``."""
    return Path(figures_dir) / f"{name}.png"


def collect_rows(result: EvalResult, samples: Iterable[StereoSample], row_of: Callable[[StereoSample], dict],
                 limit: int | None) -> EvalResult:
    """The per-sample loop: ``result.rows`` gets ``row_of(sample)`` of each of the first ``limit`` samples."""
    for sample in limited_samples(samples, limit):
        result.rows.append(row_of(sample))
    return result


def existing_folder(folder: str | Path, what: str) -> Path:
    """``folder`` as a Path; InputError naming the ``what`` folder when it does not exist."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: {what} folder does not exist")
    return folder


def read_sample_npy(folder: Path, sample: StereoSample, what: str, layout: str) -> tuple[np.ndarray, Path]:
    """``folder/<sample name>.npy`` as an array, with its path; InputError naming the file when it is missing."""
    path = folder / f"{sample.name}.npy"
    if not path.is_file():
        raise InputError(f"{folder}: no {what} for sample {sample.name!r}; expected {path} {layout} float")
    return read_npy(path, what), path


def find_sample_file(folder: Path, sample: StereoSample, extensions) -> tuple[Path | None, Path]:
    """``(found file or None, the path without extension)`` of ``folder/<sample name>.<ext>``."""
    target = folder / sample.name
    return find_file(target.parent, target.name, extensions), target
