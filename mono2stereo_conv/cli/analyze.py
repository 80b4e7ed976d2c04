"""``m2s analyze INPUT [convert's options] [-o FOLDER]``: the depth script of a film (no warp, fill or encode)."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import M2SError
from .common import run_reporting_errors
from .convert import apply_preset, config_from_options, conversion_options


@click.command()
@click.argument("input_path", metavar="INPUT", type=click.Path())
@click.option("-o", "--output", "output", type=click.Path(),
              help="Folder for script.png/.csv/.json and summary.txt [default: INPUT's name + .script beside it].")
@click.option("--preset", is_eager=True, callback=apply_preset,
              help="Preset name (see `m2s presets`) or path to a .toml file.")
@conversion_options
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@click.pass_context
def analyze(ctx: click.Context, input_path, output, preset, no_progress, **options):
    """Write the depth script of INPUT (a video or an image folder) with the settings of `m2s convert`: a chart
    of the parallax over time per shot, the same numbers as CSV and JSON, and a summary with suggestions."""
    cfg = config_from_options(ctx, preset, options)
    src = Path(input_path)
    folder = Path(output) if output else src.with_name(f"{src.stem if src.is_file() else src.name}.script")

    def work():
        from ..script import analyze_file

        _, paths = analyze_file(src, folder, cfg, progress=not no_progress)
        click.echo(paths["txt"].read_text(encoding="utf-8"), nl=False)
        click.echo(f"wrote {', '.join(str(p) for p in paths.values())}")

    try:
        run_reporting_errors(work)
    except M2SError as exc:
        raise click.ClickException(str(exc)) from None
