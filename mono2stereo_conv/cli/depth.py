"""``m2s depth INPUT -o depth.mkv``: the depth source's raw output as a lossless 16-bit video (see
:mod:`mono2stereo_conv.depth.export`), to inspect, edit, or reuse with ``m2s convert --depth depth.mkv``."""

from __future__ import annotations

from collections.abc import Iterable
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING

import click

from ..config import DEPTH_SOURCES, build_config
from ..errors import M2SError, OutputError
from .common import USAGE_EXIT, run_reporting_errors

if TYPE_CHECKING:
    from ..depth.export import DepthWriter


@click.command()
@click.argument("input_path", metavar="INPUT", type=click.Path())
@click.option("-o", "--output", required=True, type=click.Path(), help="The depth video to write (.mkv).")
@click.option("--depth-source", type=click.Choice(DEPTH_SOURCES), default="stereovggt", show_default=True,
              help="Where depth comes from.")
@click.option("--depth", "depth_path", type=click.Path(), help="With --depth-source file: the depth to re-encode.")
@click.option("--pipeline", default=None, help="StereoVGGT pipeline spec (see pipelines/).")
@click.option("--weights", "--weights-dir", "weights_dir", type=click.Path(), envvar="M2S_WEIGHTS_DIR",
              help="Folder with offline copies of the checkpoints.")
@click.option("--revision", "revisions", multiple=True, metavar="KEY=REV",
              help="Use this revision of checkpoint KEY instead of its pin; repeatable [env: M2S_REVISION_<KEY>].")
@click.option("--device", default="auto", show_default=True, help="auto, cpu, cuda, cuda:N.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def depth(input_path, output, depth_source, depth_path, pipeline, weights_dir, revisions, device, no_progress):
    """Write the depth of INPUT (video, image or image folder) as a 16-bit FFV1 Matroska video."""
    dst = Path(output)
    if dst.suffix.lower() not in (".mkv", ".mka", ".mk3d"):
        raise click.UsageError(f"{dst}: the depth video is Matroska: give a .mkv output")
    section = {"source": "file" if depth_path else depth_source, "path": depth_path, "weights_dir": weights_dir,
               "revisions": revisions or None}
    if pipeline:
        section["pipeline"] = pipeline
    try:
        cfg = build_config(None, {"depth": {k: v for k, v in section.items() if v is not None}, "device": device})
    except M2SError as exc:
        click.echo(f"Error: {exc}", err=True)
        raise SystemExit(USAGE_EXIT) from None
    frames = run_reporting_errors(lambda: write_depth_video(Path(input_path), dst, cfg, progress=not no_progress))
    click.echo(f"OK      {input_path} -> {dst} ({frames} depth frames)")


def write_depth_video(src: Path, dst: Path, cfg, *, progress: bool = True) -> int:
    """Run the configured depth source over ``src`` into ``dst``; returns the frame count."""
    from tqdm.auto import tqdm

    from ..depth import create_depth_source
    from ..depth.export import DepthWriter
    from ..devices import resolve_device
    from ..io.reader import open_input

    if dst.resolve() == src.resolve():
        raise OutputError(f"{dst}: output is the input file; choose another output name")
    reader = open_input(src)
    try:
        source = create_depth_source(cfg.depth, device=str(resolve_device(cfg.device)))
        source.load()
        source.start(reader.info)
        info = reader.info
        rate = Fraction(info.fps).limit_denominator(1001) if info.fps else None
        # the bar wraps the frames: it counts them and passes each one on unchanged
        with tqdm(reader.frames(), total=info.frame_count, unit="frame", desc=src.name, disable=not progress,
                  leave=False) as frames, \
                DepthWriter(dst, metric=source.metric, source=source.name, time_base=info.time_base, rate=rate) as w:
            count = export_depth(frames, source, w)
    finally:
        reader.close()
    return count


def export_depth(frames: Iterable, source, writer: DepthWriter) -> int:
    """Run ``source`` over ``frames`` (display order, in batches) into ``writer``; returns the frame count."""
    from ..stages.depth import DepthStage

    for rec in DepthStage(source)(frames):
        writer.write(rec.raw, rec.frame.pts if rec.frame.pts is not None else rec.frame.index)
    return writer.frames
