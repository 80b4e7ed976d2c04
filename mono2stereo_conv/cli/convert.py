"""``m2s convert INPUT... -o OUT``: options -> a validated config -> :func:`~mono2stereo_conv.engine.convert_file`.

Settings are layered: defaults < ``--preset`` < explicit flags. The preset is read first (an eager option) and
becomes click's ``default_map``, so ``m2s convert --preset NAME --help`` shows what that preset sets.
"""

from __future__ import annotations

import sys

import click
from click.core import ParameterSource

from ..config import (
    ANAGLYPHS,
    BACKENDS,
    CODECS,
    DEPTH_SOURCES,
    FILL_METHODS,
    IMAGE_FORMATS,
    LAYOUTS,
    SUBTITLE_MODES,
    ConvertConfig,
    build_config,
    load_preset,
)
from ..encoders import X264_PRESETS
from ..errors import M2SError
from ..naming import STYLES as NAME_STYLES
from .common import print_report, run_jobs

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
    "image_format": ("output", "image_format"), "image_quality": ("output", "image_quality"),
    # subtitles (mono2stereo_conv.subtitles)
    "subtitles": ("subtitles", "mode"), "subtitle_depth": ("subtitles", "depth"),
    "floating_window": ("window", "floating"),
}


def _default(param: str):
    section, key = CONFIG_KEYS[param]
    holder = ConvertConfig() if section is None else getattr(ConvertConfig(), section)
    return getattr(holder, key)


def apply_preset(ctx: click.Context, _param, value: str | None) -> str | None:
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


class _SubtitleDepth(click.ParamType):
    name = "auto|screen|PCT"

    def convert(self, value, param, ctx):
        if value in ("auto", "screen") or isinstance(value, float):
            return value
        try:
            return float(value)
        except ValueError:
            self.fail(f"{value!r} is neither 'auto', 'screen' nor a percentage of the width", param, ctx)


SUBTITLE_DEPTH = _SubtitleDepth()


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
    # subtitles
    _opt("--subtitles", param="subtitles", type=click.Choice(SUBTITLE_MODES),
        help="3d: each text subtitle drawn in both eyes at a depth (sbs/tb into .mkv); copy: as they are; none: "
             "dropped; auto: 3d where it applies, else copy."),
    _opt("--subtitle-depth", param="subtitle_depth", type=SUBTITLE_DEPTH,
        help="3d subtitles: auto (just in front of what each covers), screen, or a disparity in % of the width."),
    _opt("--floating-window", param="floating_window", type=click.Choice(["auto", "off"]),
        help="Black bands at the left/right edge (one eye each) where content in front of the screen touches the "
             "frame edge, so that the frame stands in front of it."),
    click.option("--shots", "shots", type=click.Path(), default=None,
                 help="Per-shot grading (.toml or .csv; `m2s analyze` writes a template): convergence, strength, "
                      "parallax limits, floating window or 2d per shot number or time range."),
]


@click.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path())
@click.option("-o", "--output", "output", required=True, type=click.Path(),
              help="Output file (.mkv/.mp4/.mov/.webm; for a photo .png/.jpg/.webp/.tif/.mpo); a folder when there "
                   "are several inputs or a folder input.")
@click.option("--preset", is_eager=True, callback=apply_preset,
              help="Preset name (see `m2s presets`) or path to a .toml file.")
@conversion_options
@_opt("--image-format", param="image_format", type=click.Choice(IMAGE_FORMATS),
      help="Photos into a folder: the output format (mpo = the two eyes as a 3D camera's MP file) [default: the "
           "input's format; png for 16-bit photos]. A single -o name's extension decides.")
@_opt("--image-quality", param="image_quality", type=click.IntRange(1, 100), help="JPEG / WebP / MPO quality.")
@click.option("--recursive", "-r", is_flag=True, help="Scan input folders recursively (the tree is mirrored in OUT).")
@click.option("--skip-existing", is_flag=True, help="Skip inputs whose output already exists.")
@click.option("--resume", is_flag=True, help="Continue interrupted conversions where they stopped.")
@click.option("--no-progress", is_flag=True, help="No progress bars.")
@click.option("--report", is_flag=True,
              help="Also write each film's depth script (chart, CSV, JSON, summary) into OUTPUT-NAME.script/.")
@click.option("--cluster", metavar="local[:N]|auto|HOST:PORT|ray://HOST:PORT",
              help="Run on Ray: files and the shot-aligned units of each film spread over workers (needs "
                   "mono2stereo-conv[cluster]; outputs on storage every node sees).")
@click.option("--unit-frames", type=click.IntRange(1, 10**7), default=1200, show_default=True,
              help="With --cluster: about this many frames per work unit (units start at shot cuts).")
@click.option("--cpus-per-unit", type=click.FloatRange(min=0, min_open=True), default=1, show_default=True,
              help="With --cluster: CPUs each worker asks for (synthesis and encoding; a worker per GPU when a "
                   "model runs: on GPU nodes, cores / GPUs).")
@click.pass_context
def convert(ctx: click.Context, inputs, output, preset, recursive, skip_existing, resume, no_progress, report,
            cluster, unit_frames, cpus_per_unit, **options):
    """Convert INPUTS (videos, photos, folders) to stereo 3D video, and photos to stereo photos."""
    from .. import batch

    cfg = config_from_options(ctx, preset, options)
    try:
        plan = batch.plan_batch(inputs, output, cfg, recursive=recursive)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    if plan.skipped:
        click.echo(f"note: skipped {len(plan.skipped)} file(s) that are not inputs: this tool's outputs (by their "
                   f"layout tag), depth files beside their video, MPO photos (e.g. {plan.skipped[0]}); name a file "
                   "to convert it", err=True)
    if not plan.jobs:
        raise click.UsageError("no input videos or photos left to convert")
    jobs, configs, refused = per_file_depth(cfg, plan)
    if cluster:
        photos = [src for src, dst in jobs if batch.is_photo_job(dst)]
        if photos:
            raise click.UsageError(f"{photos[0]}: --cluster converts videos; convert photos without --cluster")
        if report:
            raise click.UsageError("--report is not available with --cluster; run `m2s analyze` on the input")
        sys.exit(run_cluster(cfg, jobs, cluster, unit_frames=unit_frames, cpus_per_unit=cpus_per_unit,
                             skip_existing=skip_existing, resume=resume, progress=not no_progress,
                             job_configs=configs, refused=refused))
    sys.exit(run_batch(cfg, jobs, skip_existing=skip_existing, resume=resume, progress=not no_progress,
                       report=report, job_configs=configs, refused=refused))


def per_file_depth(cfg: ConvertConfig, plan) -> tuple[list, dict | None, list]:
    """With ``--depth DIR`` (a folder of per-input depth files): (the jobs whose depth was found, each one's
    settings by job, the failed reports of the others, printed now); else (every job, None, [])."""
    from ..batch import depth_configs, is_depth_library

    if not is_depth_library(cfg):
        return plan.jobs, None, []
    configs, missing = depth_configs(cfg, plan)
    for report in missing.values():
        print_report(report)
    jobs = [job for i, job in enumerate(plan.jobs) if i in configs]
    return jobs, {plan.jobs[i]: c for i, c in configs.items()}, list(missing.values())


def config_from_options(ctx: click.Context, preset: str | None, options: dict) -> ConvertConfig:
    """Explicit flags (command line or environment) override the preset, which overrides the defaults."""
    explicit = {name: value for name, value in options.items()
                if ctx.get_parameter_source(name) in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)}
    if explicit.get("depth_path"):
        if explicit.get("depth_source", "file") != "file":
            raise click.BadParameter("--depth implies --depth-source file", param_hint="--depth")
        explicit["depth_source"] = "file"
    overrides: dict = {}
    shots = explicit.pop("shots", None)
    if shots:
        from ..grading import load_shots

        try:
            overrides["grading"] = {"overrides": load_shots(shots).overrides}
        except M2SError as exc:
            raise click.BadParameter(str(exc), param_hint="--shots") from None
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


def run_batch(cfg: ConvertConfig, jobs, *, skip_existing: bool, resume: bool, progress: bool,
              report: bool = False, job_configs: dict | None = None, refused: list | None = None) -> int:
    """Convert every (input, output) job here (:func:`mono2stereo_conv.batch.run_batch`); returns the exit code.
    ``report``: also write each film's depth script; ``job_configs``: a job's own settings (its depth file);
    ``refused``: reports of jobs decided already."""
    from ..batch import run_batch as run

    return run_jobs(lambda: list(refused or []) + run(cfg, jobs, skip_existing=skip_existing, resume=resume,
                                                      progress=progress, on_report=print_report,
                                                      report_script=report, job_configs=job_configs))


def run_cluster(cfg: ConvertConfig, jobs, cluster: str, *, unit_frames: int, cpus_per_unit: float = 1,
                skip_existing: bool, resume: bool, progress: bool, job_configs: dict | None = None,
                refused: list | None = None) -> int:
    """Convert every job on a Ray cluster (one progress bar for the whole job); returns the exit code."""
    from ..cluster import convert_on_cluster

    return run_jobs(lambda: list(refused or []) + convert_on_cluster(
        cfg, jobs, cluster, resume=resume, skip_existing=skip_existing, unit_frames=unit_frames,
        cpus_per_unit=cpus_per_unit, progress=progress, on_report=print_report, job_configs=job_configs))


__all__ = ["convert", "run_batch", "run_cluster"]
