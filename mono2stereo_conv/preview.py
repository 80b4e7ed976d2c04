"""One frame rendered with a conversion's settings, to tune them before a long run: ``m2s preview``.

The frame at ``at`` seconds goes through the same :class:`~mono2stereo_conv.converter.StereoConverter` as
``m2s convert``. Temporal statistics: the look-ahead window is filled with the frames *after* ``at`` (at most
``temporal.window`` of them, and the statistics stage never reaches past a cut), so the preview shows what the
conversion shows for that frame except for the EMA's memory of the frames before it (the EMA starts at ``at``,
as at the start of a shot). An image is previewed on its own (a one-frame window).

The PNG holds: the red-cyan anaglyph (Dubois), the side-by-side pair, the disparity map in % of the width with a
colour scale (red = in front of the screen, blue = behind), and the parallax histogram against the comfort
limits. matplotlib (Agg) is imported only here.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import ConvertConfig
from .errors import InputError
from .io.reader import Frame, ImageReader, open_input


@dataclass(frozen=True)
class PreviewFrame:
    """What a preview shows: the pair (uint8 (H, W, 3) each), the disparity (float32 (H, W), pixels) and limits."""

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    time: float | None
    front_px: float
    behind_px: float


def _frames_at(reader, at: float, window: int) -> tuple[list[Frame], int]:
    """The frame at ``at`` seconds and up to ``window - 1`` after it; returns (frames, display index of the first)."""
    info = reader.info
    if isinstance(reader, ImageReader):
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
    return PreviewFrame(out.left, out.right, out.disparity, frames[0].time, stereo.parallax_front_pct / 100 * width,
                        stereo.parallax_behind_pct / 100 * width)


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
