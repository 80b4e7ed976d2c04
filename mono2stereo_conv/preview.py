"""One frame rendered with a conversion's settings, to tune them before a long run: ``m2s preview``.

The frame at ``at`` seconds goes through the same :class:`~mono2stereo_conv.converter.StereoConverter` as
``m2s convert``. Temporal statistics: the look-ahead window is filled with the frames *after* ``at`` (at most
``temporal.window`` of them, and the statistics stage never reaches past a cut), so the preview shows what the
conversion shows for that frame except for the EMA's memory of the frames before it (the EMA starts at ``at``,
as at the start of a shot). An image is previewed on its own (a one-frame window).

The PNG holds: the red-cyan anaglyph (Dubois), the side-by-side pair (with the subtitle shown at that time: its
estimated box and text in each eye, at its depth), the disparity map in % of the width with a colour scale (red =
in front of the screen, blue = behind), and the parallax histogram against the comfort limits. matplotlib (Agg)
is imported only here.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import ConvertConfig
from .errors import InputError
from .io.reader import open_input
from .io.types import Frame, Reader


@dataclass(frozen=True)
class PreviewFrame:
    """What a preview shows: the pair (uint8 (H, W, 3) each), the disparity (float32 (H, W), pixels) and limits."""

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    time: float | None
    front_px: float
    behind_px: float
    subtitles: tuple = ()  # (plain text, box in the left eye, disparity px) of the subtitles shown at ``time``


def _frames_at(reader: Reader, at: float, window: int) -> tuple[list[Frame], int]:
    """The frame at ``at`` seconds and up to ``window - 1`` after it; returns (frames, display index of the first)."""
    info = reader.info
    if not reader.is_video:
        if at:
            raise InputError(f"{info.path}: --at applies to videos (this input is an image)")
        return list(itertools.islice(reader.frames(), 1)), 0
    if info.duration is not None and at > info.duration:
        raise InputError(f"{info.path}: --at {at:g} s is past the end of the video ({info.duration:.2f} s)")
    # the display index matters to sources aligned by index (a --depth video); it is exact for constant rates
    index = round(at * info.fps) if info.fps else 0
    start_pts = int(at / info.time_base) if info.time_base and at > 0 else None
    return list(itertools.islice(reader.frames(start_pts=start_pts, start_index=index), window)), index


def render_frame(src: str | Path, config: ConvertConfig, at: float = 0.0, *, converter=None) -> PreviewFrame:
    """Convert the frame of ``src`` at ``at`` seconds with ``config`` (see the module docstring)."""
    from .converter import StereoConverter

    from .photo import is_photo

    if is_photo(src) and Path(src).is_file():
        from .io.images import read_meta

        read_meta(src)  # refuses a photo that is already stereo (MPO, a player tag in its name)
    reader = open_input(Path(src))
    try:
        frames, index = _frames_at(reader, at, config.temporal.window if config.temporal.enabled else 1)
        if not frames:
            raise InputError(f"{src}: no frame decodes at {at:g} s")
        conv = converter or StereoConverter(config)
        conv.start(reader.info, resume_index=index, resume_time=frames[0].exact_time)
        out = next(iter(conv.process(iter(frames))))
    finally:
        reader.close()
    width = out.left.shape[1]
    stereo = config.stereo
    subtitles = ()
    if reader.is_video and config.subtitles.mode != "none":
        from .io.reader import open_container
        from .io.source_meta import timeline_start
        from .subtitles.tracks import shown_at

        with open_container(str(src)) as c:
            offset = float(timeline_start(c))
        subtitles = tuple(shown_at(str(src), (frames[0].time or 0.0) - offset, out.disparity, config))
    return PreviewFrame(out.left, out.right, out.disparity, frames[0].time, stereo.parallax_front_pct / 100 * width,
                        stereo.parallax_behind_pct / 100 * width, subtitles)


def _draw_subtitles(pair_ax, map_ax, frame: PreviewFrame) -> None:
    """The subtitles shown: their estimated box and plain text in each eye of the pair (the right copy shifted by
    -d, as ``--subtitles 3d`` places it), and the box with its depth on the disparity map. Text is drawn by
    matplotlib, not by a subtitle renderer: it shows place and depth, not the styled look."""
    from matplotlib import patheffects
    from matplotlib.patches import Rectangle

    width = frame.disparity.shape[1]
    outline = [patheffects.withStroke(linewidth=3, foreground="black")]
    for text, box, d in frame.subtitles:
        size = max(6.0, (box.y1 - box.y0) / max(1, text.count("\n") + 1) * 0.5)
        for x0 in (box.x0, width + box.x0 - d):
            pair_ax.add_patch(Rectangle((x0, box.y0), box.x1 - box.x0, box.y1 - box.y0, fill=False, ec="yellow",
                                        lw=0.8, ls="--"))
            pair_ax.text(x0 + (box.x1 - box.x0) / 2, (box.y0 + box.y1) / 2, text, color="white", ha="center",
                         va="center", fontsize=size, path_effects=outline)
        map_ax.add_patch(Rectangle((box.x0, box.y0), box.x1 - box.x0, box.y1 - box.y0, fill=False, ec="k", lw=1))
        map_ax.text(box.x0, box.y0, f"subtitle {d / width * 100:+.2f} %", fontsize=8, va="bottom",
                    path_effects=[patheffects.withStroke(linewidth=2, foreground="white")])


def save_png(frame: PreviewFrame, path: str | Path, title: str = "") -> Path:
    """Draw the preview figure (see the module docstring) into a PNG file."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    from .layouts.anaglyph import anaglyph

    height, width = frame.disparity.shape
    percent = frame.disparity / width * 100
    front, behind = frame.front_px / width * 100, frame.behind_px / width * 100
    fig, axes = plt.subplots(2, 2, figsize=(12, 12 * height / width * 0.9 + 2.5), constrained_layout=True)
    axes[0, 0].imshow(anaglyph(frame.left, frame.right, "dubois"))
    axes[0, 0].set_title("anaglyph (red left, cyan right)")
    axes[0, 1].imshow(np.concatenate([frame.left, frame.right], axis=1))
    axes[0, 1].set_title("side by side: left | right")
    scale = max(front, behind, 1e-3)
    shown = axes[1, 0].imshow(percent, cmap="RdBu_r", vmin=-scale, vmax=scale)
    axes[1, 0].set_title("parallax, % of width (+ in front of the screen, - behind)")
    fig.colorbar(shown, ax=axes[1, 0], shrink=0.8, label="% of the frame width")
    _draw_subtitles(axes[0, 1], axes[1, 0], frame)
    for ax in (axes[0, 0], axes[0, 1], axes[1, 0]):
        ax.set_axis_off()
    hist = axes[1, 1]
    hist.hist(percent.ravel(), bins=80, range=(-1.2 * max(behind, scale), 1.2 * max(front, scale)), color="0.4")
    hist.axvline(front, color="tab:red", linestyle="--", label=f"front limit {front:g} %")
    hist.axvline(-behind, color="tab:blue", linestyle="--", label=f"behind limit {behind:g} %")
    hist.axvline(0.0, color="k", linewidth=0.8, label="screen plane")
    share = float((frame.disparity < 0).mean()) * 100
    hist.set_title(f"parallax histogram ({share:.0f} % of the picture behind the screen)")
    hist.set_xlabel("parallax, % of the frame width")
    hist.set_ylabel("pixels")
    hist.legend(loc="upper left", fontsize=8)
    if title:
        fig.suptitle(title)
    path = Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
