"""The depth script of a film: per frame and per shot, the parallax before and after the comfort model, the screen
plane, frame-edge violations and the floating window, as a chart (PNG), CSV, JSON and a short text summary.

Rows are read from the records of :meth:`StereoConverter.analyse` (or the outputs of ``process``): the robust
range before the fit from ``state["mapping"]["last"]`` (``s_low``/``s_high`` minus the screen plane
``shift_px / gain``; its place in that range is the ``convergence`` column), the output's robust percentiles (2nd/98th, on every ``SAMPLE``-th row and column of the
output disparity) and its edge columns, the window widths from ``state["window"]``. Percentages are of the output
width; positive = crossed (in front of the screen).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .config import ConvertConfig
from .stages.window import window_widths

SAMPLE = 4  # the output percentiles are taken on every 4th row and column
VIOLATION_PX = 2.0  # content with at least this crossed disparity touching an edge
LOW_BUDGET_PCT = 50.0  # a shot that uses less of the depth budget than this gets a suggestion


@dataclass(frozen=True)
class FrameRow:
    index: int
    time_s: float
    shot: int
    near_before_pct: float  # the robust near end (98th percentile) before the comfort fit, screen plane placed
    far_before_pct: float
    near_after_pct: float  # the output's 98th / 2nd percentile
    far_after_pct: float
    convergence: float  # where the screen plane sits in the robust range: 0 = its far end, 1 = its near end
    gain: float
    edge_left_px: float  # the largest crossed disparity on the outermost column (0 when none)
    edge_right_px: float
    window_left_pct: float
    window_right_pct: float
    violations_without_window: int  # edges (0-2) where content >= 2 px in front touches the frame
    violations: int  # the same with the floating window


def frame_row(item, fps: float | None) -> FrameRow:
    """The row of one record (DisparityRecord or StereoFrame; numpy or torch disparity)."""
    disparity = item.disparity
    width = int(disparity.shape[1])
    sample, first, last = disparity[::SAMPLE, ::SAMPLE], disparity[:, 0], disparity[:, -1]
    if hasattr(disparity, "detach"):  # only the sample and the edge columns leave the device
        sample, first, last = (a.detach().cpu().numpy() for a in (sample, first, last))
    pct = 100.0 / width
    mapping = item.state["mapping"]["last"]
    plane = mapping["shift_px"] / mapping["gain"] if mapping["gain"] > 0 else 0.0
    far, near = np.percentile(sample, [2.0, 98.0])
    edges = [max(0.0, float(first.max())), max(0.0, float(last.max()))]
    widths = window_widths(item.state)
    frame = item.frame
    time = float(frame.exact_time) if getattr(frame, "exact_time", None) is not None else frame.index / (fps or 24.0)
    return FrameRow(
        index=frame.index, time_s=round(time, 6), shot=int(item.state["shots"]["shot"]),
        near_before_pct=(mapping["s_high"] - plane) * pct, far_before_pct=(mapping["s_low"] - plane) * pct,
        near_after_pct=float(near) * pct, far_after_pct=float(far) * pct,
        convergence=(plane - mapping["s_low"]) / max(mapping["s_high"] - mapping["s_low"], 1e-9),
        gain=mapping["gain"], edge_left_px=edges[0], edge_right_px=edges[1],
        window_left_pct=widths[0] * pct, window_right_pct=widths[1] * pct,
        violations_without_window=sum(d >= VIOLATION_PX for d in edges),
        violations=sum(d >= VIOLATION_PX and w < d for d, w in zip(edges, widths, strict=True)))


def shot_table(rows: list[FrameRow], cfg: ConvertConfig) -> list[dict]:
    """Per shot: its frames and start, the extremes of the per-frame percentiles, the share of the depth budget
    its output uses, the smallest gain, violations and the widest window."""
    budget = cfg.stereo.parallax_front_pct + cfg.stereo.parallax_behind_pct
    shots = []
    for shot in sorted({r.shot for r in rows}):
        part = [r for r in rows if r.shot == shot]
        near_after, far_after = max(r.near_after_pct for r in part), min(r.far_after_pct for r in part)
        shots.append({
            "shot": shot + 1, "first_frame": part[0].index, "frames": len(part), "start_s": part[0].time_s,
            "near_before_pct": max(r.near_before_pct for r in part), "far_before_pct": min(r.far_before_pct for r in part),
            "near_after_pct": near_after, "far_after_pct": far_after,
            "budget_used_pct": 100.0 * (near_after - far_after) / budget, "min_gain": min(r.gain for r in part),
            "convergence": float(np.median([r.convergence for r in part])),
            "frames_with_violations_without_window": sum(r.violations_without_window > 0 for r in part),
            "frames_with_violations": sum(r.violations > 0 for r in part),
            "window_max_pct": max(max(r.window_left_pct, r.window_right_pct) for r in part)})
    return shots


def suggestions(shots: list[dict], cfg: ConvertConfig) -> list[str]:
    """Plain-language advice drawn from the shot table."""
    s, lines = cfg.stereo, []
    for shot in shots:
        name = f"shot {shot['shot']} ({shot['start_s']:.2f} s)"
        if shot["min_gain"] < 0.95:
            wanted = max(shot["near_before_pct"], 0.0)
            lines.append(f"{name}: the limits flatten it to {shot['min_gain']:.2f}x of its depth (its range is "
                         f"{shot['far_before_pct']:+.2f} .. {shot['near_before_pct']:+.2f} % of the width); "
                         f"--parallax-front {wanted:.2f} (or this shot's parallax_front in --shots) keeps its "
                         "foreground uncut" if wanted > s.parallax_front_pct else
                         f"{name}: the limits flatten it to {shot['min_gain']:.2f}x; a --parallax-behind above "
                         f"{-shot['far_before_pct']:.2f} keeps its background depth")
        elif shot["budget_used_pct"] < LOW_BUDGET_PCT:
            lines.append(f"{name}: uses {shot['budget_used_pct']:.0f} % of the depth budget; a stronger --divergence "
                         "or --baseline (or this shot's strength in --shots) would deepen it")
        if shot["frames_with_violations"]:
            lines.append(f"{name}: {shot['frames_with_violations']} frame(s) with content in front of the screen cut "
                         "by the frame edge; --floating-window auto, or a convergence nearer 1 for this shot, fixes it")
    return lines or ["every shot fits the comfort limits and uses the depth budget; nothing to grade"]


def summary_text(shots: list[dict], cfg: ConvertConfig) -> str:
    s = cfg.stereo
    head = [f"depth script: {len(shots)} shot(s); limits +{s.parallax_front_pct:g} % (in front) / "
            f"-{s.parallax_behind_pct:g} % (behind) of the width; floating window {cfg.window.floating}"]
    for shot in shots:
        head.append(f"  shot {shot['shot']:3d} at {shot['start_s']:8.2f} s, {shot['frames']:5d} frames: "
                    f"{shot['far_after_pct']:+.2f} .. {shot['near_after_pct']:+.2f} % after "
                    f"({shot['far_before_pct']:+.2f} .. {shot['near_before_pct']:+.2f} % before), budget "
                    f"{shot['budget_used_pct']:.0f} %, window up to {shot['window_max_pct']:.2f} %, edge violations "
                    f"{shot['frames_with_violations_without_window']} -> {shot['frames_with_violations']}")
    return "\n".join(head + ["suggestions:"] + [f"  - {line}" for line in suggestions(shots, cfg)]) + "\n"


def collect(items: Iterable, fps: float | None, progress=None, thumbs: Path | None = None) -> list[FrameRow]:
    """The rows of ``items``; with ``thumbs``, the first frame of every shot as ``thumbs/shot_NNNN.jpg``."""
    rows = []
    for item in items:
        rows.append(frame_row(item, fps))
        if thumbs is not None and (len(rows) == 1 or rows[-1].shot != rows[-2].shot):
            save_thumbnail(item.frame.rgb, thumbs / f"shot_{rows[-1].shot + 1:04d}.jpg")
        if progress is not None:
            progress.update(1)
    return rows


def save_thumbnail(rgb: np.ndarray, path: Path, width: int = 240) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    picture = Image.fromarray((rgb >> 8).astype(np.uint8) if rgb.dtype == np.uint16 else rgb)
    picture.thumbnail((width, width))
    picture.save(path, quality=85)


def write_template(shots: list[dict], cfg: ConvertConfig, path: Path) -> None:
    """A ``--shots`` file listing every shot with its start, thumbnail and today's values (a no-op as it is)."""
    from .grading import Grading

    s, grading = cfg.stereo, Grading(cfg.grading)
    lines = ["# Per-shot grading for `m2s convert --shots shots.toml` (written by `m2s analyze`).",
             "# Every shot with today's values: edit a value to grade that shot, delete the entries you leave alone.",
             "# convergence: \"auto\" or 0..1 (0 = the shot's far end on the screen, 1 = its near end); strength: a",
             "# factor on the depth; parallax_front/behind: limits in % of the width; floating_window: \"auto\" or",
             "# \"off\"; 2d = true: both eyes the source. A time range instead of a shot: start = 12.5, end = 14.0.", ""]
    for shot in shots:
        entry = grading.entry(shot["shot"] - 1, shot["start_s"])

        def today(key, film):
            value = getattr(entry, key) if entry is not None else None
            return film if value is None else value

        convergence = today("convergence", s.convergence)
        lines += ["[[shot]]", f"shot = {shot['shot']}  # from {shot['start_s']:.3f} s (frame {shot['first_frame']}), "
                  f"{shot['frames']} frames; thumbs/shot_{shot['shot']:04d}.jpg",
                  f"convergence = {json.dumps(convergence)}  # measured {shot['convergence']:.2f}",
                  f"strength = {float(today('strength', 1.0))}  # uses {shot['budget_used_pct']:.0f} % of the "
                  "depth budget",
                  f"parallax_front = {float(today('parallax_front', s.parallax_front_pct))}",
                  f"parallax_behind = {float(today('parallax_behind', s.parallax_behind_pct))}",
                  f"floating_window = \"{today('floating_window', cfg.window.floating)}\"",
                  f"2d = {'true' if entry is not None and entry.two_d else 'false'}", ""]
    path.write_text("\n".join(lines), encoding="utf-8")


def write_script(rows: list[FrameRow], cfg: ConvertConfig, folder: Path, title: str) -> dict[str, Path]:
    """Write script.png, script.csv, script.json, summary.txt and the ``--shots`` template shots.toml into
    ``folder``; returns their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    shots = shot_table(rows, cfg)
    paths = {kind: folder / f"script.{kind}" for kind in ("png", "csv", "json")}
    paths["txt"] = folder / "summary.txt"
    with open(paths["csv"], "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(asdict(rows[0])))
        writer.writeheader()
        writer.writerows(asdict(r) for r in rows)
    paths["json"].write_text(json.dumps({
        "units": "parallax in % of the output width, positive = in front of the screen; times in seconds",
        "limits": {"front_pct": cfg.stereo.parallax_front_pct, "behind_pct": cfg.stereo.parallax_behind_pct},
        "shots": shots, "frames": [asdict(r) for r in rows]}, indent=1), encoding="utf-8")
    paths["txt"].write_text(summary_text(shots, cfg), encoding="utf-8")
    paths["toml"] = folder / "shots.toml"
    write_template(shots, cfg, paths["toml"])
    plot(rows, cfg, paths["png"], title)
    return paths


def plot(rows: list[FrameRow], cfg: ConvertConfig, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([r.time_s for r in rows])
    col = {k: np.array([getattr(r, k) for r in rows]) for k in asdict(rows[0])}
    fig, (ax, low) = plt.subplots(2, 1, figsize=(12, 6.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.fill_between(t, col["far_before_pct"], col["near_before_pct"], color="tab:blue", alpha=0.15,
                    label="before mapping (2nd-98th percentile)")
    ax.plot(t, col["near_after_pct"], color="tab:red", label="near (98th percentile), output")
    ax.plot(t, col["far_after_pct"], color="tab:blue", label="far (2nd percentile), output")
    ax.axhline(0, color="black", lw=0.8)
    ax.axhline(cfg.stereo.parallax_front_pct, color="tab:red", ls="--", lw=1, label="comfort limit in front")
    ax.axhline(-cfg.stereo.parallax_behind_pct, color="tab:blue", ls="--", lw=1, label="comfort limit behind")
    bad = col["violations"] > 0
    raw_bad = col["violations_without_window"] > 0
    ax.plot(t[raw_bad], np.full(raw_bad.sum(), cfg.stereo.parallax_front_pct * 1.15), "|", color="orange",
            label="edge violation without the window")
    ax.plot(t[bad], np.full(bad.sum(), cfg.stereo.parallax_front_pct * 1.3), "x", color="black",
            label="edge violation with the window")
    low.fill_between(t, 0, col["window_left_pct"], color="tab:purple", alpha=0.5, label="left edge (left eye)")
    low.fill_between(t, 0, -col["window_right_pct"], color="tab:olive", alpha=0.5, label="right edge (right eye)")
    for shot_start in [r.time_s for i, r in enumerate(rows) if i and r.shot != rows[i - 1].shot]:
        for axis in (ax, low):
            axis.axvline(shot_start, color="grey", lw=0.8, alpha=0.7)
    ax.set_ylabel("parallax, % of width\n(+ in front of the screen)")
    plane = ax.twinx()
    plane.plot(t, col["convergence"], color="tab:green", ls=":", label="screen plane (convergence, right axis)")
    plane.set_ylim(-0.05, 1.6)
    plane.set_ylabel("screen plane in the shot's range\n(0 = far end, 1 = near end)", color="tab:green")
    plane.legend(loc="upper right", fontsize=7)
    low.set_ylabel("floating window\n% of width")
    low.set_xlabel("time, s (grey lines: cuts)")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=7, ncol=3)
    low.legend(loc="upper left", fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    low.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def analyze_file(src: Path, folder: Path, cfg: ConvertConfig, *, progress: bool = True,
                 converter=None) -> tuple[list[FrameRow], dict[str, Path]]:
    """Depth, shots, statistics, mapping and the floating window of ``src`` (no warp, fill or encode); writes
    the depth script into ``folder``."""
    from tqdm.auto import tqdm

    from .converter import StereoConverter
    from .depth.file_source import validate_depth_input
    from .errors import InputError
    from .io.reader import open_input

    if not src.exists():
        raise InputError(f"{src}: no such file or folder")
    reader = open_input(src, deinterlace=cfg.input.deinterlace)
    try:
        if cfg.depth.source == "file":
            validate_depth_input(cfg.depth.path, reader.info, [])
        conv = converter or StereoConverter(cfg)
        conv.start(reader.info)
        bar = tqdm(total=reader.info.frame_count, unit="frame", desc=f"analyze {src.name}", dynamic_ncols=True,
                   leave=False, disable=not progress)
        try:
            rows = collect(conv.analyse(reader.frames()), reader.info.fps, bar, thumbs=folder / "thumbs")
        finally:
            bar.close()
    finally:
        reader.close()
    if not rows:
        raise InputError(f"{src}: no frame could be decoded")
    return rows, write_script(rows, cfg, folder, script_title(src, cfg))


def script_title(src: Path, cfg: ConvertConfig) -> str:
    s = cfg.stereo
    return (f"{src.name}: depth script (mode {s.mode}, convergence {s.convergence}, limits "
            f"+{s.parallax_front_pct:g} % / -{s.parallax_behind_pct:g} %)")


def report_folder(dst: Path) -> Path:
    """Where ``m2s convert --report`` writes the depth script of ``dst``: ``<dst stem>.script`` beside it."""
    return dst.with_name(f"{dst.stem}.script")
