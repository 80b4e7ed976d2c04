"""``m2s preview INPUT --at TIME [convert's options] -o preview.png``: one frame with the conversion's settings."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import M2SError
from .common import run_reporting_errors
from .convert import apply_preset, config_from_options, conversion_options


@click.command()
@click.argument("input_path", metavar="INPUT", type=click.Path())
@click.option("--at", "at", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Time of the frame, in seconds (videos).")
@click.option("-o", "--output", "output", required=True, type=click.Path(), help="The PNG to write.")
@click.option("--preset", is_eager=True, callback=apply_preset,
              help="Preset name (see `m2s presets`) or path to a .toml file.")
@conversion_options
@click.pass_context
def preview(ctx: click.Context, input_path, at, output, preset, **options):
    """Render the frame of INPUT at --at with the settings of `m2s convert`: anaglyph, SBS pair, disparity
    map and parallax histogram against the comfort limits, as one PNG."""
    out = Path(output)
    if out.suffix.lower() != ".png":
        raise click.UsageError(f"{out}: the preview is a PNG (use a .png name)")
    cfg = config_from_options(ctx, preset, options)

    def work():
        from ..batch import depth_configs, is_depth_library, plan_batch
        from ..preview import render_frame, save_png

        if not Path(input_path).exists():
            raise click.UsageError(f"{input_path}: no such file or folder")
        config = cfg
        if is_depth_library(cfg):  # --depth DIR: this input's depth file in it, or beside the input
            configs, missing = depth_configs(cfg, plan_batch([input_path], out.with_suffix(".mkv"), cfg))
            if missing:
                raise click.ClickException(f"{input_path}: {missing[0].message}")
            config = configs[0]
        frame = render_frame(input_path, config, at)
        s = cfg.stereo
        title = (f"{Path(input_path).name} at {frame.time or 0:.2f} s - layout {cfg.output.layout}, mode {s.mode}, "
                 f"convergence {s.convergence}, limits +{s.parallax_front_pct:g} % / -{s.parallax_behind_pct:g} %")
        save_png(frame, out, title)
        click.echo(f"wrote {out}")

    try:
        run_reporting_errors(work)
    except M2SError as exc:
        raise click.ClickException(str(exc)) from None
