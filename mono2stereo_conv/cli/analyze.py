"""``m2s analyze INPUT [convert's options] [-o FOLDER]``: the depth script of a film, or of every film of a folder
(no warp, fill or encode)."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from ..errors import M2SError
from .common import exit_code_of, print_report, run_reporting_errors
from .convert import apply_preset, config_from_options, conversion_options


@click.command()
@click.argument("input_path", metavar="INPUT", type=click.Path())
@click.option("-o", "--output", "output", type=click.Path(),
              help="Folder for script.png/.csv/.json and summary.txt [default: INPUT's name + .script beside it]; "
                   "for a folder of films, the folder that mirrors it (one NAME.script per film).")
@click.option("--preset", is_eager=True, callback=apply_preset,
              help="Preset name (see `m2s presets`) or path to a .toml file.")
@conversion_options
@click.option("--recursive", "-r", is_flag=True, help="Scan an input folder recursively (the tree is mirrored).")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.pass_context
def analyze(ctx: click.Context, input_path, output, preset, recursive, no_progress, **options):
    """Write the depth script of INPUT (a video, an image folder, or a folder of videos) with the settings of
    `m2s convert`: a chart of the parallax over time per shot, the same numbers as CSV and JSON, and a summary
    with suggestions. With `--depth DIR`, each film's depth is found as `m2s convert --depth DIR` finds it."""
    from ..batch import Batch, collect_inputs

    cfg = config_from_options(ctx, preset, options)
    src = Path(input_path)
    root = Path(output) if output else src.with_name(f"{src.stem if src.is_file() else src.name}.script")
    items, scanned, _ = collect_inputs([src], recursive, exclude=[root])
    plan = Batch([(f, root / rel) for f, rel in items], scanned, [], [rel for _, rel in items])
    if not plan.many:
        try:
            run_reporting_errors(lambda: _analyze_one(src, root, _own_config(cfg, plan, 0), not no_progress))
        except M2SError as exc:
            raise click.ClickException(str(exc)) from None
        return
    sys.exit(_analyze_films(cfg, plan, root, not no_progress))


def _own_config(cfg, plan, index: int):
    """``cfg`` with job ``index``'s own depth file under ``--depth DIR`` (a missing one is an error)."""
    from ..batch import depth_configs, is_depth_library

    if not is_depth_library(cfg):
        return cfg
    configs, missing = depth_configs(cfg, plan)
    if index in missing:
        raise M2SError(f"{missing[index].input}: {missing[index].message}")
    return configs[index]


def _analyze_one(src: Path, folder: Path, cfg, progress: bool, *, quiet: bool = False) -> int:
    """The depth script of one film into ``folder`` (its summary and paths printed unless ``quiet``); its frames."""
    from ..script import analyze_file

    rows, paths = analyze_file(src, folder, cfg, progress=progress)
    if not quiet:
        click.echo(paths["txt"].read_text(encoding="utf-8"), nl=False)
        click.echo(f"wrote {', '.join(str(p) for p in paths.values())}")
    return len(rows)


def _analyze_films(cfg, plan, root: Path, progress: bool) -> int:
    """One depth script per film of a folder (``root/<relative path>.script``), one line each; the exit code."""
    import time

    from ..batch import depth_configs, is_depth_library
    from ..engine import FileReport
    from ..errors import describe_unexpected

    configs, missing = depth_configs(cfg, plan) if is_depth_library(cfg) else ({}, {})
    reports = []
    for i, ((src, _), rel) in enumerate(zip(plan.jobs, plan.relative, strict=True)):
        folder = root / rel.parent / f"{rel.stem if rel.suffix else rel.name}.script"
        started = time.perf_counter()
        if i in missing:
            report = missing[i]
        else:
            try:
                frames = _analyze_one(Path(src), folder, configs.get(i, cfg), progress, quiet=True)
                report = FileReport(input=str(src), outputs=[str(folder)], status="ok", frames=frames,
                                    seconds=time.perf_counter() - started)
            except M2SError as exc:
                report = FileReport(input=str(src), outputs=[], status="failed", message=str(exc))
            except Exception as exc:  # noqa: BLE001 - a bug met by one film does not stop the others
                report = FileReport(input=str(src), outputs=[], status="failed", message=describe_unexpected(exc))
        reports.append(report)
        print_report(report)
    return exit_code_of(reports)


__all__ = ["analyze"]
