"""The ``m2s`` command line. Options become a validated :class:`~mono2stereo_conv.config.ConvertConfig`; the
library does the work.

Every sub-command lives in its own module and is imported only when invoked, so ``m2s --help`` imports neither
torch nor the models. Exit codes: 0 success; 1 some file failed (batch) or a command failed; 2 bad usage,
settings or missing weights; 130 interrupted.
"""

from __future__ import annotations

import importlib
import logging

import click

_COMMANDS = {
    "analyze": ("mono2stereo_conv.cli.analyze:analyze",
                "The depth script of a film: parallax per shot over time (PNG, CSV, JSON) and suggestions."),
    "convert": ("mono2stereo_conv.cli.convert:convert", "Convert videos, images or folders to stereo 3D video."),
    "depth": ("mono2stereo_conv.cli.depth:depth",
              "Write the depth of a video as a lossless 16-bit video (reused by convert --depth)."),
    "presets": ("mono2stereo_conv.cli.presets:presets", "List the shipped presets, or show one."),
    "preview": ("mono2stereo_conv.cli.preview:preview",
                "Render one frame with convert's settings (anaglyph, pair, disparity, parallax histogram) to a PNG."),
    "weights": ("mono2stereo_conv.cli.weights:weights_group", "List, download and verify model checkpoints."),
    "merge": ("mono2stereo_conv.cli.weights:merge_command",
              "Merge the VGGT and MoGe-2 encoders (EMWM); print the report."),
    "eval": ("mono2stereo_conv.cli.eval:eval_group",
             "The paper's measurements: FoV, structure, disparity, conversion."),
}


class LazyGroup(click.Group):
    """A group whose sub-commands are imported only when invoked; their one-line help is static."""

    def __init__(self, *args, lazy: dict[str, tuple[str, str]], **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy = lazy

    def list_commands(self, ctx):
        return sorted(self.lazy)

    def get_command(self, ctx, name):
        if name not in self.lazy:
            return None
        module, attr = self.lazy[name][0].split(":")
        return getattr(importlib.import_module(module), attr)

    def format_commands(self, ctx, formatter):
        with formatter.section("Commands"):
            formatter.write_dl([(name, self.lazy[name][1]) for name in self.list_commands(ctx)])


@click.group(cls=LazyGroup, lazy=_COMMANDS)
@click.version_option(package_name="mono2stereo-conv")
@click.option("-v", "--verbose", is_flag=True, help="Log more detail, with the traceback of unexpected errors.")
@click.pass_context
def main(ctx: click.Context, verbose: bool) -> None:
    """mono2stereo_conv: convert 2D video to stereo 3D (StereoVGGT depth)."""
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING, format="%(levelname)s %(message)s")
    ctx.obj = {"verbose": verbose}
