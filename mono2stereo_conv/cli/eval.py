"""``m2s eval``: the paper's measurements on a local dataset.

Commands (each prints a table of per-sample rows and the mean; ``--csv``/``--json`` write them, ``--plot`` draws a
bar chart, ``--figures DIR`` writes one side-by-side PNG per sample):

* ``m2s eval conversion DATASET [--predictions DIR]... [--method copy-left|warp-gt]... [--pipeline P]...``:
  Mono2Stereo RMSE/MAE/PSNR/SSIM/SIoU of predicted right views against the real ones.
* ``m2s eval disparity DATASET [--predictions DIR]... [--pipeline P]... [--scale global|per-image|none]``: EPE and
  > 7/9/15 px rates; by default after one global scale per method over the dataset (the paper's protocol).
* ``m2s eval structure DATASET (--tokens DIR | --pipeline P...)``: PCA-SSIM and Boundary F-score of patch-token
  maps (saved ones, or the model's encoder tokens).
* ``m2s eval fov DATASET (--points DIR | --fov-json FILE | --pipeline P...)``: FoV_x and FoV_y errors (median and
  mean, degrees), from saved point maps (MoGe's solver), a JSON table, or the model's own camera.

``--pipeline P`` (a spec of ``pipelines/`` or a ``.toml`` path; repeatable) runs the StereoVGGT depth source of that
spec on every left view; its weights are resolved like ``m2s convert`` (``--weights-dir``, the HF cache, a
download when allowed). Missing weights exit with code 2, other errors with 1.

Several methods (repeated ``--predictions``/``--method``/``--pipeline``) are evaluated one after the other and
compared: the table
ends with their means, the CSV has a ``method`` column, the JSON a ``methods`` list, the plot one bar per method,
and the figures go to ``FIGURES/<method>/``. JSON layout: ``{"task", "dataset", "format", "methods": [{"method",
"task", "settings", "summary", "samples"}]}``; inf/NaN are written as the strings "inf"/"nan".

``eval_group`` is registered in the main CLI.
"""

from __future__ import annotations

import math
from pathlib import Path

import click

from ..errors import M2SError
from .common import run_reporting_errors
from ..eval import report
from ..eval.datasets import FORMATS, open_dataset
from ..eval.metrics import DISPARITY_THRESHOLDS, FIT_METHODS, GRAY_MODES, SCALE_MODES
from ..eval.structural import BOUNDARY_PERCENTILE, BOUNDARY_RADIUS, COMPARE_AT

# --plot draws one bar per sample (and the mean) up to this many samples, only the mean beyond.
MAX_PLOTTED_SAMPLES = 12


def _dataset_options(func):
    func = click.option("--limit", type=click.IntRange(min=1), default=None,
                        help="Evaluate the first N samples only.")(func)
    func = click.option(
        "--format",
        "dataset_format",
        type=click.Choice(("auto", *FORMATS)),
        default="auto",
        show_default=True,
        help="Dataset layout; 'auto' detects it.",
    )(func)
    return click.argument("dataset", type=click.Path(exists=True, file_okay=False, path_type=Path))(func)


def _output_options(func):
    func = click.option("--figures", type=click.Path(file_okay=False, path_type=Path), default=None,
                        help="Write one side-by-side PNG per sample into this folder.")(func)
    func = click.option("--plot", type=click.Path(dir_okay=False, path_type=Path), default=None,
                        help="Write a bar chart (PNG) of the mean metrics.")(func)
    func = click.option("--json", "json_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                        help="Write settings, summary and per-sample rows as JSON.")(func)
    return click.option("--csv", "csv_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                        help="Write per-sample rows and the mean row as CSV.")(func)


def _open(path: Path, dataset_format: str):
    try:
        return open_dataset(path, dataset_format)
    except M2SError as exc:
        raise click.UsageError(str(exc)) from None


def _labels(paths) -> list[str]:
    """Method labels of prediction folders: their names, or the paths as given where two names collide."""
    names = [path.name for path in paths]
    return [name if names.count(name) == 1 else str(path) for name, path in zip(names, paths, strict=True)]


def _finish(task: str, dataset, results, csv_path, json_path, plot, plot_keys) -> None:
    """Print, and write as asked, the results of one or several methods.

    Args:
        task: the command's name.
        dataset: the opened dataset (its root and format are recorded).
        results: ``[(method label, EvalResult)]``.
    """
    several = len(results) > 1
    csv_rows: list[dict] = []
    for label, result in results:
        rows = [*result.rows, result.summary]
        if several:
            click.echo(f"== {label}")
        click.echo(report.format_table(rows))
        csv_rows.extend({"method": label, **row} for row in rows)
    if several:
        click.echo("== comparison (means)")
        click.echo(report.format_table([{"method": label, **result.summary} for label, result in results]))
    if csv_path is not None:
        report.write_csv(csv_path, csv_rows)
        click.echo(f"wrote {csv_path}")
    if json_path is not None:
        payload = {
            "task": task,
            "dataset": str(dataset.root),
            "format": dataset.format,
            "methods": [{"method": label, **result.as_dict()} for label, result in results],
        }
        report.write_json(json_path, payload)
        click.echo(f"wrote {json_path}")
    if plot is not None:
        if several:
            groups = {label: {k: r.summary[k] for k in plot_keys if k in r.summary} for label, r in results}
            title = f"m2s eval {task}: means of {len(results)} methods"
        else:
            label, result = results[0]
            shown = result.rows if len(result.rows) <= MAX_PLOTTED_SAMPLES else []
            groups = {row["name"]: {k: row[k] for k in plot_keys if k in row} for row in shown}
            groups["mean"] = {k: result.summary[k] for k in plot_keys if k in result.summary}
            title = f"m2s eval {task}: {label} ({result.summary['samples']} samples)"
        report.bar_chart(plot, groups, title=title)
        click.echo(f"wrote {plot}")


def _figures_for(figures: Path | None, label: str, several: bool) -> Path | None:
    if figures is None or not several:
        return figures
    return figures / label.replace("/", "_")


def _run_methods(task, dataset, dataset_format, make_sources, evaluate, plot_keys, outputs) -> None:
    """The loop every command shares: open the dataset, evaluate each method, print and write the results.

    Args:
        make_sources: ``() -> [(label, settings, build)]``, called after the dataset opened; ``build()`` returns
            the method's predictor and ``settings`` are recorded in its result.
        evaluate: ``(samples, predictor, figures_dir) -> EvalResult``.
        outputs: ``(csv_path, json_path, plot, figures)`` as given on the command line.
    """
    csv_path, json_path, plot, figures = outputs

    def work():
        samples = _open(dataset, dataset_format)
        sources = make_sources()
        several = len(sources) > 1
        results = []
        for label, settings, build in sources:
            result = evaluate(samples, build(), _figures_for(figures, label, several))
            result.settings.update(settings)
            results.append((label, result))
        _finish(task, samples, results, csv_path, json_path, plot, plot_keys)

    run_reporting_errors(work)


def _model_options(func):
    func = click.option("--device", default="cpu", show_default=True, help="Torch device of the model.")(func)
    func = click.option("--num-tokens", type=click.IntRange(64, 10000), default=1200, show_default=True,
                        help="Token budget of the model input (pipelines with input_rule = tokens).")(func)
    func = click.option("--weights-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                        envvar="M2S_WEIGHTS_DIR",
                        help="Folder with offline copies of the checkpoints [env: M2S_WEIGHTS_DIR].")(func)
    return click.option("--pipeline", "pipelines", multiple=True, metavar="NAME|SPEC.toml",
                        help="Run the StereoVGGT depth source of this pipeline spec (pipelines/, `m2s convert "
                             "--pipeline`); repeat to compare variants.")(func)


def _model_sources(pipelines, weights_dir, num_tokens, device):
    """``[(label, build)]``: one lazily built StereoVGGT source per pipeline spec, labelled by the spec's name."""
    from ..pipeline_spec import load_pipeline  # noqa: PLC0415

    def build(pipeline):
        from ..depth.stereovggt_source import StereoVGGTSource  # noqa: PLC0415 - imports torch

        return StereoVGGTSource(pipeline, num_tokens=num_tokens, batch_size=1, weights_dir=weights_dir,
                                device=device)

    specs = [load_pipeline(p) for p in pipelines]
    labels = _unique([spec.name for spec in specs], list(pipelines))
    return [(label, lambda p=p: build(p)) for label, p in zip(labels, pipelines, strict=True)]


def _unique(names: list[str], fallbacks: list) -> list[str]:
    return [name if names.count(name) == 1 else str(fallback) for name, fallback in zip(names, fallbacks, strict=True)]


@click.group("eval")
def eval_group() -> None:
    """Measure conversions, disparity, token structure and FoV on stereo datasets."""


@eval_group.command("conversion")
@_dataset_options
@click.option("--predictions", type=click.Path(exists=True, file_okay=False, path_type=Path), multiple=True,
              help="Folder of predicted right views PRED/<sample name>.png at the dataset's resolution; "
                   "repeat to compare methods.")
@click.option("--method", "methods", type=click.Choice(("copy-left", "warp-gt")), multiple=True,
              help="A baseline: copy-left (right = left) or warp-gt (left warped by the GT disparity with the "
                   "project's view synthesis, fast fill); repeatable, combinable with --predictions.")
@click.option("--gray", type=click.Choice(GRAY_MODES), default="mono2stereo", show_default=True,
              help="Grey conversion of SIoU: upstream's BGR2GRAY on RGB data, or true RGB luma.")
@_model_options
@click.option("--baseline", type=click.FloatRange(min=0, min_open=True), default=0.03, show_default=True,
              help="Relative baseline B of --pipeline views: d = B * f * z_median / z (the convert default).")
@_output_options
def conversion_command(dataset, dataset_format, limit, predictions, methods, gray, pipelines, weights_dir,
                       num_tokens, device, baseline, csv_path, json_path, plot, figures):
    """Mono2Stereo metrics (RMSE, MAE, PSNR, SSIM, SIoU) of generated right views."""
    from ..eval import conversion  # noqa: PLC0415

    if not predictions and not methods and not pipelines:
        raise click.UsageError("give --predictions DIR, --method copy-left|warp-gt and/or --pipeline NAME")

    def sources():
        found = [(label, lambda p=path: conversion.right_view_folder_predictor(p))
                 for label, path in zip(_labels(predictions), predictions, strict=True)]
        baselines = {"copy-left": conversion.copy_left_predictor, "warp-gt": conversion.warp_gt_predictor}
        found += [(name, baselines[name]) for name in dict.fromkeys(methods)]
        found += [(label, lambda b=build: conversion.model_right_view_predictor(b(), baseline=baseline))
                  for label, build in _model_sources(pipelines, weights_dir, num_tokens, device)]
        return [(label, {"predictions": label}, build) for label, build in found]

    def evaluate(samples, predict, figures_dir):
        return conversion.evaluate_conversion(samples, predict, gray=gray, limit=limit, figures_dir=figures_dir)

    _run_methods("conversion", dataset, dataset_format, sources, evaluate, ("rmse", "mae", "psnr", "ssim", "siou"),
                 (csv_path, json_path, plot, figures))


def _parse_thresholds(ctx, param, value: str) -> tuple[float, ...]:
    try:
        thresholds = tuple(float(v) for v in value.split(",") if v.strip())
    except ValueError:
        raise click.BadParameter(f"expected comma-separated pixel thresholds such as 7,9,15, got {value!r}") from None
    if not thresholds or any(not math.isfinite(t) or t < 0 for t in thresholds):
        raise click.BadParameter(f"thresholds must be non-negative numbers, got {value!r}")
    return thresholds


@eval_group.command("disparity")
@_dataset_options
@click.option("--predictions", type=click.Path(exists=True, file_okay=False, path_type=Path), multiple=True,
              help="Folder of predictions PRED/<sample name>.pfm|.npy|.png (16-bit PNG = value/256); "
                   "repeat to compare methods.")
@_model_options
@click.option("--kind", type=click.Choice(("disparity", "depth")), default="disparity", show_default=True,
              help="What the prediction files hold; depth becomes disparity as 1/z (or f*B/z with --scale none).")
@click.option("--scale", type=click.Choice(SCALE_MODES), default="global", show_default=True,
              help="global = one scale per method over the whole dataset (the paper); per-image = one per image "
                   "(cancels focal and baseline errors); none = unscaled, d = f_model * B / z with the dataset's "
                   "baseline.")
@click.option("--fit", type=click.Choice(FIT_METHODS), default="l1", show_default=True,
              help="How the scale is fitted: l1 = the exact EPE minimiser (weighted median of gt/pred), "
                   "l2 = least squares.")
@click.option("--thresholds", default=",".join(f"{t:g}" for t in DISPARITY_THRESHOLDS), show_default=True,
              callback=_parse_thresholds, help="Comma-separated error thresholds in pixels.")
@click.option("--no-mask", is_flag=True, help="Ignore the dataset's evaluation mask (e.g. ETH3D non-occluded).")
@_output_options
def disparity_command(dataset, dataset_format, limit, predictions, pipelines, weights_dir, num_tokens, device, kind,
                      scale, fit, thresholds, no_mask, csv_path, json_path, plot, figures):
    """EPE and > t px error rates of monocular disparity (one global optimal scale per method by default)."""
    from ..eval import disparity  # noqa: PLC0415

    if not predictions and not pipelines:
        raise click.UsageError("give --predictions DIR and/or --pipeline NAME")

    def sources():
        found = [(label, {"predictions": str(path), "kind": kind},
                  lambda p=path: disparity.disparity_folder_predictor(p, kind=kind))
                 for label, path in zip(_labels(predictions), predictions, strict=True)]
        return found + [(label, {"predictions": label, "kind": "model"},
                         lambda b=build: disparity.depth_source_predictor(b()))
                        for label, build in _model_sources(pipelines, weights_dir, num_tokens, device)]

    def evaluate(samples, predict, figures_dir):
        return disparity.evaluate_disparity(samples, predict, scale=scale, fit=fit, thresholds=thresholds,
                                            use_mask=not no_mask, limit=limit, figures_dir=figures_dir)

    keys = ("epe", *(f"bad_{t:g}" for t in thresholds))
    _run_methods("disparity", dataset, dataset_format, sources, evaluate, keys, (csv_path, json_path, plot, figures))


@eval_group.command("structure")
@_dataset_options
@click.option("--tokens", type=click.Path(exists=True, file_okay=False, path_type=Path), default=None,
              help="Folder of patch-token maps TOKENS/<sample name>.npy, (h, w, C).")
@_model_options
@click.option("--channels-first", is_flag=True, help="Token maps are (C, h, w).")
@click.option("--compare-at", type=click.Choice(COMPARE_AT), default="grid", show_default=True,
              help="PCA-SSIM resolution: image resized to the token grid, or PCA resized to the image.")
@click.option("--sign-invariant", is_flag=True, help="Per PCA channel, keep the sign with the higher SSIM.")
@click.option("--radius", type=click.FloatRange(min=0, min_open=True), default=BOUNDARY_RADIUS, show_default=True,
              help="Boundary match tolerance in grid cells (a match is closer than this).")
@click.option("--percentile", type=click.FloatRange(0, 100), default=BOUNDARY_PERCENTILE, show_default=True,
              help="Boundary threshold percentile for features and disparity.")
@_output_options
def structure_command(dataset, dataset_format, limit, tokens, pipelines, weights_dir, num_tokens, device,
                      channels_first, compare_at, sign_invariant, radius, percentile, csv_path, json_path, plot,
                      figures):
    """Structural degradation of token maps: PCA-SSIM and the Boundary F-score against GT disparity.

    With --pipeline the tokens are the model's merged-encoder patch tokens (final DINO block through its final
    norm) of each left view.
    """
    from ..eval import structure  # noqa: PLC0415

    if tokens is None and not pipelines:
        raise click.UsageError("give --tokens DIR and/or --pipeline NAME")

    def sources():
        found = []
        if tokens is not None:
            found.append((tokens.name, {"tokens": str(tokens)},
                          lambda: structure.token_folder_loader(tokens, channels_first=channels_first)))
        return found + [(label, {"tokens": label}, lambda b=build: structure.model_token_loader(b()))
                        for label, build in _model_sources(pipelines, weights_dir, num_tokens, device)]

    def evaluate(samples, load_tokens, figures_dir):
        return structure.evaluate_structure(samples, load_tokens, compare_at=compare_at, sign_invariant=sign_invariant,
                                            radius=radius, percentile=percentile, limit=limit,
                                            figures_dir=figures_dir)

    _run_methods("structure", dataset, dataset_format, sources, evaluate,
                 ("pca_ssim", "boundary_precision", "boundary_recall", "boundary_f", "boundary_f_chance"),
                 (csv_path, json_path, plot, figures))


@eval_group.command("fov")
@_dataset_options
@click.option("--points", type=click.Path(exists=True, file_okay=False, path_type=Path), default=None,
              help="Folder of predicted point maps POINTS/<sample name>.npy, (H, W, 3); FoV from the MoGe solver.")
@click.option("--fov-json", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help='JSON object {"<sample name>": [FoV_x, FoV_y] in degrees}.')
@_model_options
@_output_options
def fov_command(dataset, dataset_format, limit, points, fov_json, pipelines, weights_dir, num_tokens, device,
                csv_path, json_path, plot, figures):
    """Field-of-view errors, horizontal and vertical (degrees), against the dataset's calibration.

    With --pipeline the FoV is the model's own camera (the VGGT camera head of the spec, or its fixed FoV).
    """
    from ..eval import fov  # noqa: PLC0415

    if points is None and fov_json is None and not pipelines:
        raise click.UsageError("give --points DIR, --fov-json FILE and/or --pipeline NAME")
    if figures is not None:
        raise click.UsageError("--figures is not available for `eval fov` (there is no per-sample image)")

    def sources():
        found = []
        if points is not None:
            found.append((points.name, lambda: fov.point_map_fov_predictor(points)))
        if fov_json is not None:
            found.append((fov_json.stem, lambda: fov.fov_json_predictor(fov_json)))
        found += [(label, lambda b=build: fov.model_fov_predictor(b()))
                  for label, build in _model_sources(pipelines, weights_dir, num_tokens, device)]
        return [(label, {"predictions": label}, build) for label, build in found]

    def evaluate(samples, predict_fov_deg, _figures_dir):
        return fov.evaluate_fov(samples, predict_fov_deg, limit=limit)

    _run_methods("fov", dataset, dataset_format, sources, evaluate,
                 ("fov_x_error_median_deg", "fov_x_error_mean_deg", "fov_y_error_median_deg", "fov_y_error_mean_deg"),
                 (csv_path, json_path, plot, None))
