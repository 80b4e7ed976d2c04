"""``m2s convert INPUT... -o OUT``: options -> a validated config -> :func:`~mono2stereo_conv.engine.convert_file`.

Settings are layered: defaults < ``--preset`` < explicit flags. The preset is read first (an eager option) and
becomes click's ``default_map``, so ``m2s convert --preset NAME --help`` shows what that preset sets.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click
from click.core import ParameterSource

from ..config import (
    ANAGLYPHS,
    BACKENDS,
    CODECS,
    DEPTH_SOURCES,
    FILL_METHODS,
    LAYOUTS,
    ConvertConfig,
    build_config,
    load_preset,
)
from ..encoders import X264_PRESETS
from ..errors import M2SError
from ..naming import BATCH_STYLE, styled_path
from ..naming import STYLES as NAME_STYLES
from .common import USAGE_EXIT

VIDEO_EXTENSIONS = (".mp4", ".mkv", ".mov", ".avi", ".webm", ".m4v", ".ts", ".m2ts", ".mts", ".mpg", ".mpeg", ".wmv",
                    ".flv", ".3gp", ".ogv", ".vob")

# CLI parameter -> (config section, key); None section = a top-level key
CONFIG_KEYS = {
    "layout": ("output", "layout"), "anaglyph": ("output", "anaglyph"), "codec": ("output", "codec"),
    "crf": ("output", "crf"), "encoder_preset": ("output", "preset"), "segment_frames": ("output", "segment_frames"),
    "depth_source": ("depth", "source"), "depth_path": ("depth", "path"), "depth_near": ("depth", "near"),
    "pipeline": ("depth", "pipeline"), "weights_dir": ("depth", "weights_dir"), "revisions": ("depth", "revisions"),
    "stereo_mode": ("stereo", "mode"), "baseline": ("stereo", "baseline"), "divergence": ("stereo", "divergence"),
    "convergence": ("stereo", "convergence"), "symmetric": ("stereo", "symmetric"),
    "zero_parallax_percentile": ("stereo", "zero_parallax_percentile"),
    "parallax_front": ("stereo", "parallax_front_pct"), "parallax_behind": ("stereo", "parallax_behind_pct"),
    "name_style": ("output", "name_style"), "vr_fov": ("output", "vr_fov"), "vr_distance": ("output", "vr_distance"),
    "deinterlace": ("input", "deinterlace"), "inpaint": ("fill", "method"), "inpaint_steps": ("fill", "steps"),
    "device": (None, "device"), "backend": ("synthesis", "backend"),
}


def _default(param: str):
    section, key = CONFIG_KEYS[param]
    holder = ConvertConfig() if section is None else getattr(ConvertConfig(), section)
    return getattr(holder, key)


def _apply_preset(ctx: click.Context, _param, value: str | None) -> str | None:
    """Eager: the preset's values become the defaults of the options that set them."""
    if value:
        try:
            table = load_preset(value)
        except M2SError as exc:
            raise click.BadParameter(str(exc)) from None
        reverse = {v: k for k, v in CONFIG_KEYS.items()}
        ctx.default_map = {reverse[(s, k)]: v for s, vals in table.items() if isinstance(vals, dict)
                           for k, v in vals.items() if (s, k) in reverse and not isinstance(v, dict)}
    return value


def _opt(*decls, param: str, **kw):
    kw.setdefault("show_default", True)
    return click.option(*decls, param, default=_default(param), **kw)


class _Convergence(click.ParamType):
    name = "auto|0..1"

    def convert(self, value, param, ctx):
        if value == "auto" or isinstance(value, float):
            return value
        try:
            number = float(value)
        except ValueError:
            self.fail(f"{value!r} is neither 'auto' nor a number in [0, 1]", param, ctx)
        if not 0 <= number <= 1:
            self.fail(f"{number} is not in [0, 1]", param, ctx)
        return number


CONVERGENCE = _Convergence()


def conversion_options(func):
    """Every option that shapes the conversion's settings (shared by ``m2s convert`` and ``m2s preview``)."""
    for option in reversed(_OPTIONS):
        func = option(func)
    return func


_OPTIONS = [
    _opt("--layout", param="layout", type=click.Choice(LAYOUTS), help="Output layout."),
    _opt("--anaglyph", param="anaglyph", type=click.Choice(ANAGLYPHS), help="Anaglyph method."),
    _opt("--codec", param="codec", type=click.Choice(CODECS), help="Video encoder."),
    _opt("--crf", param="crf", type=click.IntRange(0, 63), help="Constant rate factor / QP."),
    _opt("--encoder-preset", param="encoder_preset", type=click.Choice(X264_PRESETS), help="Encoder speed preset."),
    _opt("--depth-source", param="depth_source", type=click.Choice(DEPTH_SOURCES), help="Where depth comes from."),
    _opt("--depth", param="depth_path", type=click.Path(),
        help="Precomputed depth video/image/folder (implies --depth-source file)."),
    _opt("--depth-near", param="depth_near", type=click.Choice(["bright", "dark"]), help="In --depth maps, nearer is."),
    _opt("--pipeline", param="pipeline", help="StereoVGGT pipeline spec (see pipelines/), e.g. an ablation variant."),
    _opt("--weights", "--weights-dir", param="weights_dir", type=click.Path(), envvar="M2S_WEIGHTS_DIR",
        help="Folder with offline copies of the checkpoints (<file> or <repo_id>/<file>)."),
    _opt("--revision", param="revisions", multiple=True, metavar="KEY=REV", show_default=False,
        help="Use this revision (commit or branch) of checkpoint KEY instead of its pin; repeatable (see `m2s "
             "weights list`; a cluster's workers use it too) [env: M2S_REVISION_<KEY>]."),
    _opt("--stereo-mode", param="stereo_mode", type=click.Choice(["auto", "prior", "divergence"]),
        help="Stereo strength model."),
    _opt("--baseline", param="baseline", type=float,
        help="Prior mode: baseline B of d = f·B/z, in median scene depths [default: 0.03]."),
    _opt("--divergence", param="divergence", type=float,
        help="Divergence mode: disparity range in % of the width [default: 2.0]."),
    _opt("--convergence", param="convergence", type=CONVERGENCE,
        help="Zero-parallax (screen) plane: auto (per shot, from the depth distribution), or 0 (all in front) .. "
             "1 (all behind)."),
    _opt("--zero-parallax-percentile", param="zero_parallax_percentile", type=click.FloatRange(0, 100),
        help="With --convergence auto: percentile of the disparity put on the screen [default: the budget's "
             "behind share, 66.7]."),
    _opt("--parallax-front", param="parallax_front", type=click.FloatRange(0, 10),
        help="Comfort limit in front of the screen, % of the width."),
    _opt("--parallax-behind", param="parallax_behind", type=click.FloatRange(0, 10),
        help="Comfort limit behind the screen, % of the width."),
    _opt("--symmetric/--left-untouched", param="symmetric",
        help="Synthesise both eyes, or keep the input as the left eye."),
    _opt("--inpaint", param="inpaint", type=click.Choice(list(FILL_METHODS)),
        help="Hole filling: fast (from the row), temporal (from nearby frames of the shot, then fast), mono2stereo "
             "(diffusion)."),
    _opt("--inpaint-steps", param="inpaint_steps", type=click.IntRange(1, 1000), help="DDIM steps of mono2stereo."),
    _opt("--segment-frames", param="segment_frames", type=click.IntRange(1, 100000), help="Frames per resumable segment."),
    _opt("--name-style", param="name_style", type=click.Choice(NAME_STYLES),
        help="Layout tag in output names for players (iw3 = VR players, kodi, jellyfin) [default: iw3 for a "
             "folder output, none for a named file]."),
    _opt("--vr-fov", param="vr_fov", type=float, help="vr180: width of the virtual screen in degrees [default: 90]."),
    _opt("--vr-distance", param="vr_distance", type=float,
        help="vr180: distance of the virtual screen in metres [default: 1.5]."),
    _opt("--device", param="device", help="auto, cpu, cuda, cuda:N."),
    _opt("--deinterlace", param="deinterlace", type=click.Choice(["auto", "on", "off"]),
        help="Deinterlace the input: auto (when its frames are flagged interlaced), on, off."),
    _opt("--backend", param="backend", type=click.Choice(BACKENDS),
        help="Warp, fill, packing and colour conversion: numpy (CPU), torch (on --device), auto (torch on CUDA)."),
]


@click.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path())
@click.option("-o", "--output", "output", required=True, type=click.Path(),
              help="Output file (.mkv/.mp4/.mov/.webm); a folder when there are several inputs or a folder input.")
@click.option("--preset", is_eager=True, callback=_apply_preset,
              help="Preset name (see `m2s presets`) or path to a .toml file.")
@conversion_options
@click.option("--recursive", "-r", is_flag=True, help="Scan input folders recursively (the tree is mirrored in OUT).")
@click.option("--skip-existing", is_flag=True, help="Skip inputs whose output already exists.")
@click.option("--resume", is_flag=True, help="Continue interrupted conversions where they stopped.")
@click.option("--no-progress", is_flag=True, help="No progress bars.")
@click.option("--cluster", metavar="local[:N]|auto|HOST:PORT|ray://HOST:PORT",
              help="Run on Ray: files and the shot-aligned units of each film spread over workers (needs "
                   "mono2stereo-conv[cluster]; outputs on storage every node sees).")
@click.option("--unit-frames", type=click.IntRange(1, 10**7), default=1200, show_default=True,
              help="With --cluster: about this many frames per work unit (units start at shot cuts).")
@click.option("--cpus-per-unit", type=click.FloatRange(min=0, min_open=True), default=1, show_default=True,
              help="With --cluster: CPUs each unit asks for (synthesis and encoding; on GPU nodes, cores / GPUs).")
@click.pass_context
def convert(ctx: click.Context, inputs, output, preset, recursive, skip_existing, resume, no_progress, cluster,
            unit_frames, cpus_per_unit, **options):
    """Convert INPUTS (videos, images, folders) to stereo 3D video."""
    cfg = _config(ctx, preset, options)
    items, scanned = collect_inputs(inputs, recursive)
    out = Path(output)
    many = len(items) > 1 or scanned
    if many and out.suffix:
        raise click.UsageError(f"{out}: with several inputs or a folder, -o must be a folder (no extension)")
    # a batch mirrors the input tree below OUT, one .mkv per input (Matroska holds every audio/subtitle codec),
    # named so that players detect the layout; a file name the user typed is kept unless a style is asked for
    o = cfg.output
    style = o.name_style or (BATCH_STYLE if many else "none")
    jobs = [(src, styled_path(out / rel.parent / f"{rel.stem if rel.suffix else rel.name}.mkv" if many else out,
                              o.layout, style, o.anaglyph))
            for src, rel in items]
    if cluster:
        sys.exit(run_cluster(cfg, jobs, cluster, unit_frames=unit_frames, cpus_per_unit=cpus_per_unit,
                             skip_existing=skip_existing, resume=resume, progress=not no_progress))
    sys.exit(run_batch(cfg, jobs, skip_existing=skip_existing, resume=resume, progress=not no_progress))


def _config(ctx: click.Context, preset: str | None, options: dict) -> ConvertConfig:
    """Explicit flags (command line or environment) override the preset, which overrides the defaults."""
    explicit = {name: value for name, value in options.items()
                if ctx.get_parameter_source(name) in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)}
    if explicit.get("depth_path"):
        if explicit.get("depth_source", "file") != "file":
            raise click.BadParameter("--depth implies --depth-source file", param_hint="--depth")
        explicit["depth_source"] = "file"
    overrides: dict = {}
    for name, value in explicit.items():
        section, key = CONFIG_KEYS[name]
        if section is None:
            overrides[key] = value
        else:
            overrides.setdefault(section, {})[key] = value
    try:
        return build_config(preset, overrides)
    except M2SError as exc:
        raise click.UsageError(str(exc)) from None


def collect_inputs(inputs: tuple[str, ...], recursive: bool) -> tuple[list[tuple[Path, Path]], bool]:
    """(input, path relative to its root) for every input, and whether a folder of videos was scanned.

    A folder is scanned for videos (recursively with ``recursive``); a folder without videos is one input, an
    image sequence.
    """
    items: list[tuple[Path, Path]] = []
    scanned = False
    for raw in inputs:
        p = Path(raw)
        if not p.is_dir():
            items.append((p, Path(p.name)))
            continue
        pattern = "**/*" if recursive else "*"
        vids = sorted(f for f in p.glob(pattern) if f.is_file() and f.suffix.lower() in VIDEO_EXTENSIONS
                      and ".m2s-work" not in str(f))
        if not vids:
            items.append((p, Path(p.name)))
        scanned = scanned or bool(vids)
        items.extend((f, f.relative_to(p)) for f in vids)
    return items, scanned


def run_batch(cfg: ConvertConfig, jobs, *, skip_existing: bool, resume: bool, progress: bool) -> int:
    """Convert every (input, output) job with one loaded converter; returns the exit code.

    Inputs and outputs are checked first (a missing input is reported as such even when the weights are
    missing too), then the models are loaded once, then the files are converted in order.
    """
    from tqdm.auto import tqdm

    from ..converter import StereoConverter
    from ..engine import convert_file

    reports, todo = _precheck(cfg, jobs, skip_existing)
    if todo:
        converter = StereoConverter(cfg)
        try:
            converter.load()
        except M2SError as exc:
            click.echo(f"Error: {exc}", err=True)
            return USAGE_EXIT
    batch_bar = tqdm(total=len(todo), unit="file", desc="batch", disable=not progress or len(todo) < 2)
    try:
        for src, dst in todo:
            rep = convert_file(src, dst, cfg, resume=resume, converter=converter, progress=progress)
            reports.append(rep)
            _print_report(rep)
            batch_bar.update(1)
    except KeyboardInterrupt:
        batch_bar.close()
        click.echo("interrupted: run the same command with --resume to continue", err=True)
        return 130
    batch_bar.close()
    return _exit_code(reports)


def _precheck(cfg: ConvertConfig, jobs, skip_existing: bool) -> tuple[list, list]:
    """(reports of the jobs decided without converting: skipped or refused, the jobs left to convert)."""
    from ..engine import FileReport, validate_paths
    from ..io.join import read_status
    from ..planner import output_paths

    reports, todo = [], []
    for src, dst in jobs:
        # an output converted from a source that lost frames (PARTIAL) is converted again
        if skip_existing and all(p.exists() and read_status(p) == "ok" for p in output_paths(dst, cfg)):
            reports.append(FileReport(input=str(src), outputs=[str(dst)], status="skipped", message="output exists"))
        else:
            try:
                validate_paths(Path(src), Path(dst), cfg)
                todo.append((src, dst))
                continue
            except M2SError as exc:
                reports.append(FileReport(input=str(src), outputs=[], status="failed", message=str(exc)))
        _print_report(reports[-1])
    return reports, todo


def run_cluster(cfg: ConvertConfig, jobs, cluster: str, *, unit_frames: int, cpus_per_unit: float = 1,
                skip_existing: bool, resume: bool, progress: bool) -> int:
    """Convert every job on a Ray cluster (one progress bar for the whole job); returns the exit code."""
    from ..cluster import convert_on_cluster

    try:
        reports = convert_on_cluster(cfg, jobs, cluster, resume=resume, skip_existing=skip_existing,
                                     unit_frames=unit_frames, cpus_per_unit=cpus_per_unit, progress=progress,
                                     on_report=_print_report)
    except M2SError as exc:
        click.echo(f"Error: {exc}", err=True)
        return USAGE_EXIT
    except KeyboardInterrupt:
        click.echo("interrupted: run the same command with --resume to continue", err=True)
        return 130
    return _exit_code(reports)


def _print_report(rep) -> None:
    from tqdm.auto import tqdm

    tqdm.write(rep.summary(), file=sys.stderr if rep.status == "failed" else sys.stdout)
    for w in rep.warnings:
        tqdm.write(f"  warning: {w}", file=sys.stderr)


def _exit_code(reports) -> int:
    failed = [r for r in reports if not r.ok]
    if len(reports) > 1:
        click.echo(f"{len(reports) - len(failed)} of {len(reports)} file(s) converted"
                   + (f", {len(failed)} failed" if failed else ""))
    return 1 if failed else 0


__all__ = ["collect_inputs", "convert", "run_batch", "run_cluster"]
