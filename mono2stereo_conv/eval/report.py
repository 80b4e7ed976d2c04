"""Tables, CSV/JSON files and PNG figures of evaluation results.

Charts (``m2s eval --plot``) are drawn with matplotlib on the Agg backend, imported only when a chart is drawn
(the ``eval`` extra). The per-sample figures are plain image grids (panels side by side, each with a caption) and
stay OpenCV drawings.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from ..errors import OutputError
from .metrics import check_rgb_uint8, ordered_keys

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _format_value(value) -> str:
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        if math.isnan(value):
            return "nan"
        return f"{value:.4f}" if abs(value) < 1e4 else f"{value:.1f}"
    return str(value)


def format_table(rows: Sequence[dict], columns: Sequence[str] | None = None) -> str:
    """A fixed-width text table of ``rows`` (dicts); columns default to the keys in first-seen order."""
    if columns is None:
        columns = ordered_keys(rows)
    cells = [[_format_value(row.get(c, "")) for c in columns] for row in rows]
    widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    for r in cells:
        lines.append("  ".join(v.rjust(w) if i else v.ljust(w) for i, (v, w) in enumerate(zip(r, widths, strict=True))))
    return "\n".join(lines)


def _parent_ready(path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path.parent}: cannot create the output folder ({exc})") from exc


def write_csv(path: str | Path, rows: Sequence[dict]) -> None:
    """Write ``rows`` as CSV with a header of every key (first-seen order)."""
    path = Path(path)
    _parent_ready(path)
    columns = ordered_keys(rows)
    try:
        with path.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=columns)
            writer.writeheader()
            for row in rows:
                writer.writerow({k: _format_csv(v) for k, v in row.items()})
    except OSError as exc:
        raise OutputError(f"{path}: cannot write CSV ({exc})") from exc


def _format_csv(value):
    if isinstance(value, float) and not math.isfinite(value):
        return _format_value(value)
    return value


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else _format_value(value)  # JSON has no inf/nan
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_json(path: str | Path, payload: dict) -> None:
    """Write ``payload`` as indented JSON; non-finite floats become the strings "inf", "-inf", "nan"."""
    path = Path(path)
    _parent_ready(path)
    try:
        path.write_text(json.dumps(_jsonable(payload), indent=2) + "\n")
    except OSError as exc:
        raise OutputError(f"{path}: cannot write JSON ({exc})") from exc


def _write_png(path: Path, rgb: np.ndarray) -> None:
    _parent_ready(path)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OutputError(f"{path}: cannot write PNG (does the name end in .png?)")


def bar_chart(
    path: str | Path,
    groups: dict[str, dict[str, float]],
    *,
    title: str = "",
    dpi: int = 100,
) -> np.ndarray:
    """One matplotlib panel per metric (up to 4 a row), one bar per group (e.g. per method or sample), with axes,
    ticks and each bar's value written on it.

    Args:
        path: output PNG.
        groups: ``{group label: {metric: value}}``; a non-finite value has no bar, its "inf"/"nan" is written
            at the axis instead.
        title: figure title.
        dpi: resolution of the PNG.

    Returns:
        The RGB uint8 image that was written.

    Raises:
        ImportError: matplotlib is not installed (``pip install 'mono2stereo-conv[eval]'``).
    """
    labels = list(groups)
    metrics = ordered_keys(groups.values())
    if not labels or not metrics:
        raise ValueError("`groups` must hold at least one group with at least one metric")
    plt = _pyplot()
    columns = min(len(metrics), 4)
    rows = math.ceil(len(metrics) / 4)
    ticks = [label if len(label) <= _TICK_CHARS else "…" + label[-(_TICK_CHARS - 1):] for label in labels]
    longest = max(len(tick) for tick in ticks)
    slanted = len(labels) > 3 or longest > 10
    width = max(3.2, 0.55 * len(labels) + 1.6)
    label_height = 0.06 * longest if slanted else 0.3  # inches under each panel for the tick labels
    figure, axes = plt.subplots(rows, columns, figsize=(width * columns, (3.4 + label_height) * rows + 0.6),
                                squeeze=False, layout="constrained")
    colours = [plt.get_cmap("tab10")(i % 10) for i in range(len(labels))]
    positions = np.arange(len(labels))
    for index, metric in enumerate(metrics):
        ax = axes[index // 4][index % 4]
        values = [groups[label].get(metric, math.nan) for label in labels]
        numbers = [float(v) if isinstance(v, (int, float)) else math.nan for v in values]
        heights = [v if math.isfinite(v) else 0.0 for v in numbers]
        bars = ax.bar(positions, heights, color=colours, antialiased=False)
        ax.bar_label(bars, labels=[_format_value(v) for v in numbers], fontsize=7, padding=2)
        ax.set_title(metric, fontsize=9)
        ax.set_xticks(positions, ticks, rotation=30 if slanted else 0, ha="right" if slanted else "center",
                      fontsize=7)
        ax.tick_params(axis="y", labelsize=7)
        ax.grid(axis="y", alpha=0.3)
        ax.margins(y=0.15)
    for index in range(len(metrics), rows * columns):
        axes[index // 4][index % 4].set_visible(False)
    if title:
        figure.suptitle(title, fontsize=10)
    path = Path(path)
    _parent_ready(path)
    figure.canvas.draw()
    image = np.asarray(figure.canvas.buffer_rgba())[..., :3].copy()
    try:
        figure.savefig(path, dpi=dpi)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write the chart ({exc})") from None
    finally:
        plt.close(figure)
    return image


#: Tick labels longer than this (e.g. prediction folders labelled by their path) keep their end only.
_TICK_CHARS = 24


def _pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend (imported only when a chart is drawn)."""
    try:
        import matplotlib  # noqa: PLC0415
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("--plot needs matplotlib; install it with `pip install matplotlib` "
                          "(or the extra: `pip install 'mono2stereo-conv[eval]'`)") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def colorize_disparity(disparity: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """Disparity (H, W) → RGB uint8 with the turbo colour map; invalid (non-finite) pixels are black.

    Args:
        disparity: (H, W) float disparity.
        vmax: value mapped to the top of the colour map (default: 99th percentile of the finite values).
    """
    disparity = np.asarray(disparity, dtype=np.float64)
    valid = np.isfinite(disparity)
    if vmax is None:
        vmax = float(np.percentile(disparity[valid], 99)) if valid.any() else 1.0
    scaled = np.clip(np.where(valid, disparity, 0.0) / max(vmax, 1e-9), 0, 1)
    coloured = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    rgb = cv2.cvtColor(coloured, cv2.COLOR_BGR2RGB)
    rgb[~valid] = 0
    return rgb


def side_by_side(path: str | Path, panels: Sequence[tuple[str, np.ndarray]], *, max_width: int = 480) -> np.ndarray:
    """Write images side by side with a caption above each; a panel wider than ``max_width`` is shrunk to it.

    Args:
        path: output PNG.
        panels: ``(caption, RGB uint8 (H, W, 3) image)`` pairs; shorter tiles are padded with white at the bottom.
        max_width: widest panel in pixels (aspect ratio kept).

    Returns:
        The RGB uint8 image that was written.
    """
    if not panels:
        raise ValueError("`panels` must not be empty")
    tiles = []
    for caption, image in panels:
        check_rgb_uint8(f"panel {caption!r}", image)
        scale = min(1.0, max_width / image.shape[1])
        if scale < 1.0:
            image = cv2.resize(image, (max_width, int(round(image.shape[0] * scale))), interpolation=cv2.INTER_AREA)
        header = np.full((28, image.shape[1], 3), 255, np.uint8)
        cv2.putText(header, caption, (6, 20), _FONT, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.vstack([header, image]))
    height = max(t.shape[0] for t in tiles)
    tiles = [np.vstack([t, np.full((height - t.shape[0], t.shape[1], 3), 255, np.uint8)]) for t in tiles]
    gap = np.full((height, 6, 3), 255, np.uint8)
    row = tiles[0]
    for tile in tiles[1:]:
        row = np.hstack([row, gap, tile])
    _write_png(Path(path), row)
    return row


def abs_difference_image(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Grey |a − b| of two RGB uint8 images, as RGB uint8 (signed arithmetic)."""
    diff = np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=2).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(diff, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
