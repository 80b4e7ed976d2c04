"""``m2s depth INPUT... -o OUT``: the depth source's raw output as lossless 16-bit videos (see
:mod:`mono2stereo_conv.depth.export`), to inspect, edit, or reuse with ``m2s convert --depth``. Files and folders
as ``m2s convert`` takes them (:mod:`mono2stereo_conv.batch`): a batch mirrors the input tree below OUT, one
``<stem>.depth.mkv`` per input, which ``m2s convert TREE --depth OUT`` finds again."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from ..config import DEPTH_SOURCES, build_config
from ..errors import M2SError
from .common import USAGE_EXIT, print_report, run_jobs, run_reporting_errors


@click.command()
@click.argument("inputs", nargs=-1, required=True, metavar="INPUT...", type=click.Path())
@click.option("-o", "--output", required=True, type=click.Path(),
              help="The depth video (.mkv); a folder when there are several inputs or a folder input (the input "
                   "tree is mirrored, one <stem>.depth.mkv per input).")
@click.option("--depth-source", type=click.Choice(DEPTH_SOURCES), default="stereovggt", show_default=True,
              help="Where depth comes from.")
@click.option("--depth", "depth_path", type=click.Path(), help="With --depth-source file: the depth to re-encode.")
@click.option("--pipeline", default=None, help="StereoVGGT pipeline spec (see pipelines/).")
@click.option("--weights", "--weights-dir", "weights_dir", type=click.Path(), envvar="M2S_WEIGHTS_DIR",
              help="Folder with offline copies of the checkpoints.")
@click.option("--revision", "revisions", multiple=True, metavar="KEY=REV",
              help="Use this revision of checkpoint KEY instead of its pin; repeatable [env: M2S_REVISION_<KEY>].")
@click.option("--device", default="auto", show_default=True, help="auto, cpu, cuda, cuda:N.")
@click.option("--recursive", "-r", is_flag=True, help="Scan input folders recursively (the tree is mirrored in OUT).")
@click.option("--skip-existing", is_flag=True, help="Skip inputs whose depth file already exists.")
@click.option("--resume", is_flag=True,
              help="Continue an interrupted export: finished depth files are kept, the rest is (re)done.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.option("--cluster", metavar="local[:N]|auto|HOST:PORT|ray://HOST:PORT",
              help="Run on Ray: one file per worker at a time, the model loaded once per GPU (outputs on storage "
                   "every node sees).")
@click.option("--cpus-per-unit", type=click.FloatRange(min=0, min_open=True), default=1, show_default=True,
              help="With --cluster: CPUs each worker asks for.")
def depth(inputs, output, depth_source, depth_path, pipeline, weights_dir, revisions, device, recursive,
          skip_existing, resume, no_progress, cluster, cpus_per_unit):
    """Write the depth of INPUTS (videos, images, folders) as 16-bit FFV1 Matroska videos."""
    from .. import batch

    section = {"source": "file" if depth_path else depth_source, "path": depth_path, "weights_dir": weights_dir,
               "revisions": revisions or None}
    if pipeline:
        section["pipeline"] = pipeline
    try:
        cfg = build_config(None, {"depth": {k: v for k, v in section.items() if v is not None}, "device": device})
    except M2SError as exc:
        click.echo(f"Error: {exc}", err=True)
        raise SystemExit(USAGE_EXIT) from None
    try:
        plan = batch.plan_depth_batch(inputs, output, recursive=recursive)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    if not plan.jobs:
        raise click.UsageError("no input videos left to write the depth of")
    if batch.is_depth_library(cfg):
        raise click.UsageError(f"{depth_path}: --depth here re-encodes one depth file; a folder of stored depth needs "
                               "no export: give it to m2s convert, preview or analyze as --depth DIR")
    progress, keep = not no_progress, skip_existing or resume
    if cluster:
        from ..cluster import depth_on_cluster

        def run():
            reports, todo = batch.depth_precheck(cfg, plan.jobs, keep, print_report)
            return reports + (depth_on_cluster(cfg, todo, cluster, cpus_per_unit=cpus_per_unit, progress=progress,
                                               on_report=print_report) if todo else [])

        sys.exit(run_jobs(run))
    if plan.many:
        sys.exit(run_jobs(lambda: batch.run_depth_batch(cfg, plan.jobs, skip_existing=keep, progress=progress,
                                                        on_report=print_report)))
    src, dst = plan.jobs[0]
    if keep and batch.depth_done(dst):
        click.echo(f"SKIPPED {src} -> {dst}: depth exists")
        return
    from ..depth import export

    frames = run_reporting_errors(lambda: export.write_depth_video(Path(src), Path(dst), cfg, progress=progress))
    click.echo(f"OK      {src} -> {dst} ({frames} depth frames)")
