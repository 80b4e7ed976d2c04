"""The validated configuration of a conversion, and presets layered on top of the defaults.

A :class:`ConvertConfig` is a tree of frozen dataclasses. It is built from, in increasing precedence:
the defaults below < a preset file (``presets/*.toml``) < explicit overrides (CLI flags or API keywords).
Unknown keys anywhere are errors. ``to_dict()`` round-trips through ``from_dict()``; the resume manifest of a
conversion records it.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from . import encoders, layouts
from .errors import ConfigError, M2SError
from .layouts.anaglyph import METHODS as ANAGLYPHS
from .naming import STYLES as NAME_STYLES

LAYOUTS = layouts.names()
IMAGE_FORMATS = ("png", "jpg", "webp", "tiff", "mpo")  # photo outputs (mono2stereo_conv.photo)
CODECS = tuple(encoders.ENCODERS)
DEPTH_SOURCES = ("stereovggt", "file")


DEFAULT_BASELINE = 0.03
DEFAULT_DIVERGENCE = 2.0
METRIC_SOURCES = ("stereovggt",)  # depth sources whose disparity is d = f·B/z (prior mode under "auto")


@dataclass(frozen=True)
class StereoConfig:
    """How a depth source's disparity becomes pixel disparity, and the comfort model that bounds it.

    See :mod:`mono2stereo_conv.synthesis.strength` for the formulas and the README ("What the viewer sees") for
    the reasoning behind the defaults.

    Attributes:
        mode: ``"prior"`` - the paper's ``d = f·B/z`` (metric sources); ``"divergence"`` - iw3-style disparity
            range in % of the frame width; ``"auto"`` - prior for metric sources, divergence for relative ones.
        baseline: B of the prior, in units of the median scene depth (prior mode only; None = 0.03).
        divergence: disparity range in percent of the frame width (divergence mode only; None = 2.0).
        convergence: the zero-parallax plane (screen plane). ``"auto"``: per shot, at the
            ``zero_parallax_percentile`` of the normalised disparity, smoothed like the other statistics; a
            number in [0, 1]: its place in the shot's robust disparity range, 0 = the far end (everything in
            front of the screen), 1 = the near end (everything behind it). Every mode.
        zero_parallax_percentile: percentile (0-100) of the normalised disparity put on the screen by
            ``convergence = "auto"``; None = ``100 · behind / (front + behind)``: the share of the picture behind
            the screen equals the behind share of the depth budget (66.7 with the defaults).
        parallax_front_pct: largest crossed parallax (in front of the screen), % of the frame width.
        parallax_behind_pct: largest uncrossed parallax (behind the screen), % of the frame width. Defaults:
            BSkyB's 3D guidelines, -1 % / +2 % of the screen width (a 3 % depth budget).
        symmetric: synthesise both eyes with half the disparity each instead of keeping the left untouched.
    """

    mode: str = "auto"
    baseline: float | None = None
    divergence: float | None = None
    convergence: float | str = "auto"
    zero_parallax_percentile: float | None = None
    parallax_front_pct: float = 1.0
    parallax_behind_pct: float = 2.0
    symmetric: bool = False

    def __post_init__(self) -> None:
        if self.mode not in ("auto", "prior", "divergence"):
            raise ConfigError(f"stereo.mode must be 'auto', 'prior' or 'divergence', got {self.mode!r}")
        if self.baseline is not None and not (_is_number(self.baseline) and self.baseline > 0):
            raise ConfigError(f"stereo.baseline must be > 0, got {self.baseline!r}")
        if self.divergence is not None and not (_is_number(self.divergence) and 0 < self.divergence <= 20):
            raise ConfigError(f"stereo.divergence must be in (0, 20] percent of the width, got {self.divergence!r}")
        if self.convergence != "auto" and not (_is_number(self.convergence) and 0 <= self.convergence <= 1):
            raise ConfigError(f"stereo.convergence must be 'auto' or a number in [0, 1], got {self.convergence!r}")
        if self.zero_parallax_percentile is not None:
            if self.convergence != "auto":
                raise ConfigError("stereo.zero_parallax_percentile applies only with convergence = 'auto' "
                                  f"(convergence is {self.convergence}); drop one of them")
            if not (_is_number(self.zero_parallax_percentile) and 0 <= self.zero_parallax_percentile <= 100):
                raise ConfigError(f"stereo.zero_parallax_percentile must be in [0, 100], "
                                  f"got {self.zero_parallax_percentile!r}")
        for key in ("parallax_front_pct", "parallax_behind_pct"):
            value = getattr(self, key)
            if not (_is_number(value) and 0 <= value <= 10):
                raise ConfigError(f"stereo.{key} must be in [0, 10] percent of the width, got {value!r}")
        if self.parallax_front_pct + self.parallax_behind_pct <= 0:
            raise ConfigError("stereo.parallax_front_pct + parallax_behind_pct must be > 0 (no depth budget at all)")

    @property
    def effective_baseline(self) -> float:
        return DEFAULT_BASELINE if self.baseline is None else float(self.baseline)

    @property
    def effective_divergence(self) -> float:
        return DEFAULT_DIVERGENCE if self.divergence is None else float(self.divergence)

    @property
    def zero_percentile(self) -> float:
        """The percentile the automatic zero-parallax plane sits at (see ``zero_parallax_percentile``)."""
        if self.zero_parallax_percentile is not None:
            return float(self.zero_parallax_percentile)
        return 100.0 * self.parallax_behind_pct / (self.parallax_front_pct + self.parallax_behind_pct)

    def mode_for(self, metric: bool, origin: str | None = None) -> str:
        """The effective mode for a metric or relative source; an option of the other mode is a ConfigError."""
        mode = ("prior" if metric else "divergence") if self.mode == "auto" else self.mode
        origin = origin or (f"stereo mode {self.mode!r}" + (f" with a {'metric' if metric else 'relative'} depth "
                                                             "source" if self.mode == "auto" else ""))
        if mode == "prior" and self.divergence is not None:
            raise ConfigError(f"stereo.divergence (--divergence) applies only in divergence mode, but {origin} "
                              "uses the prior d = f·B/z: set the strength with --baseline, or choose "
                              "--stereo-mode divergence")
        if mode == "divergence" and self.baseline is not None:
            raise ConfigError(f"stereo.baseline (--baseline) applies only in prior mode, but {origin} uses "
                              "divergence: set the strength with --divergence, or choose --stereo-mode prior")
        return mode


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class TemporalConfig:
    """Temporal stabilisation of the disparity scale (video only).

    Attributes:
        enabled: turn the stage off to use each frame's own statistics.
        window: look-ahead window in frames (small depth maps are held, never full frames on the GPU).
        ema_decay: exponential smoothing of the per-frame statistic (0 = none, close to 1 = strong).
        percentile_low / percentile_high: robust range of the disparity used for normalisation.
        cut_threshold: shot-cut detector threshold: total-variation distance of the 64-bin colour histograms
            of consecutive frames (see synthesis.cuts).
        scale_reference: how each frame's disparity scale is found. ``"frame"`` (default): the frame's own
            median, which cancels the per-frame scale jitter of a monocular depth model; ``"window"``: the median
            over the look-ahead window, EMA-smoothed, for sources whose scale is already stable over time
            (a video depth model, true metric depth), where it keeps the background steady when a large near
            object enters. The range percentiles and the focal length are always window-smoothed.
    """

    enabled: bool = True
    window: int = 24
    ema_decay: float = 0.9
    percentile_low: float = 2.0
    percentile_high: float = 98.0
    cut_threshold: float = 0.35
    scale_reference: str = "frame"

    def __post_init__(self) -> None:
        if not 1 <= self.window <= 600:
            raise ConfigError(f"temporal.window must be in [1, 600] frames, got {self.window}")
        if not 0 <= self.ema_decay < 1:
            raise ConfigError(f"temporal.ema_decay must be in [0, 1), got {self.ema_decay}")
        if not 0 <= self.percentile_low < self.percentile_high <= 100:
            raise ConfigError(
                f"temporal percentiles must satisfy 0 <= low < high <= 100, got "
                f"{self.percentile_low}, {self.percentile_high}"
            )
        if not 0 < self.cut_threshold <= 1:
            raise ConfigError(f"temporal.cut_threshold must be in (0, 1], got {self.cut_threshold}")
        if self.scale_reference not in ("frame", "window"):
            raise ConfigError(f"temporal.scale_reference must be 'frame' or 'window', got {self.scale_reference!r}")


FILL_METHODS = ("fast", "temporal", "mono2stereo")


@dataclass(frozen=True)
class FillConfig:
    """How disocclusion holes of the warped view are filled.

    Attributes:
        method: ``"fast"`` (background-aware classical fill, CPU real time), ``"temporal"`` (the background that
            nearby frames of the shot show, found by optical flow and depth tests, the rest by the fast fill:
            :mod:`mono2stereo_conv.synthesis.temporal_fill`; numpy backend, 8-bit frames) or ``"mono2stereo"``
            (the Mono2Stereo SD2 generator, holes only).
        steps: DDIM steps of the diffusion fill. The release uses 50; the default 10 is the DDIM count below which
            Marigold-style pipelines (the release's ``_check_inference_step``) warn, a 5x saving, and only hole
            pixels are kept, where the small differences of fewer steps are least visible. CLI ``--inpaint-steps``.
        seed: noise seed; the same noise is used for every frame of a shot.
        feather: width in pixels of the seam blend between generated and warped pixels.
        max_side: diffusion runs at most at this long side (pixels); larger frames are filled at reduced
            resolution and the result is upsampled inside the holes only (measured choice, see
            ``mono2stereo_conv/inpaint/mono2stereo.py`` and ``benchmarks/bench_inpaint.py``).
        reuse_context: temporal reuse: a hole region keeps the previous frame's fill when, within this many pixels
            of it, the hole mask and the warped content did not change.
        reuse_tolerance: largest per-channel change (0-255 levels) of a valid warped pixel still counted as
            "unchanged" (absorbs codec noise of decoded static shots).
        temporal_frames: the temporal fill looks at this many frames before and after each frame (same shot).
        temporal_flow_width: the temporal fill's optical flow runs at most at this width (pixels).
    """

    method: str = "fast"
    steps: int = 10
    seed: int = 0
    feather: int = 3
    max_side: int = 1024
    reuse_context: int = 8
    reuse_tolerance: int = 2
    temporal_frames: int = 8
    temporal_flow_width: int = 480

    def __post_init__(self) -> None:
        if self.method not in FILL_METHODS:
            raise ConfigError(f"fill.method must be 'fast', 'temporal' or 'mono2stereo', got {self.method!r}")
        if not 1 <= self.temporal_frames <= 16:
            raise ConfigError(f"fill.temporal_frames must be in [1, 16], got {self.temporal_frames}")
        if not 64 <= self.temporal_flow_width <= 3840:
            raise ConfigError(f"fill.temporal_flow_width must be in [64, 3840], got {self.temporal_flow_width}")
        if not 1 <= self.steps <= 1000:
            raise ConfigError(f"fill.steps must be in [1, 1000], got {self.steps}")
        if self.feather < 0:
            raise ConfigError(f"fill.feather must be >= 0, got {self.feather}")
        if self.max_side < 64:
            raise ConfigError(f"fill.max_side must be >= 64, got {self.max_side}")
        if self.reuse_context < 0:
            raise ConfigError(f"fill.reuse_context must be >= 0, got {self.reuse_context}")
        if not 0 <= self.reuse_tolerance <= 255:
            raise ConfigError(f"fill.reuse_tolerance must be in [0, 255], got {self.reuse_tolerance}")


BACKENDS = ("auto", "numpy", "torch")


@dataclass(frozen=True)
class SynthesisConfig:
    """Where the per-frame work after the depth model runs.

    Attributes:
        backend: ``"numpy"`` - disparity mapping, warp (numba), fill, packing on the CPU and colour conversion by
            the encoder (swscale); ``"torch"`` - the same steps as batched torch operations on ``device``, frames
            uploaded once and one device-to-host copy per packed ``yuv420p`` frame (also on ``device = "cpu"``,
            where it equals the numpy path within one level); ``"auto"`` - torch when ``device`` resolves to CUDA.
            On CUDA the torch path encodes with NVENC (``h264_nvenc``/``hevc_nvenc`` for ``libx264``/``libx265``)
            when an NVENC encoder opens, and says so when it falls back. See :mod:`mono2stereo_conv.torchpath`.
    """

    backend: str = "auto"

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(f"synthesis.backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")


def _revision_pairs(value) -> tuple[tuple[str, str], ...]:
    """A {key: revision} table, "KEY=REV" strings or (key, revision) pairs -> sorted ((key, revision), ...)."""
    if not value:
        return ()
    if isinstance(value, Mapping):
        items = [f"{k}={v}" for k, v in value.items()]
    else:
        items = [item if isinstance(item, str) else "=".join(map(str, item)) for item in value]
    from .weights import parse_revisions  # no torch: the registry only

    try:
        return tuple(sorted(parse_revisions(items).items()))
    except M2SError as exc:
        raise ConfigError(f"depth.revisions: {exc}") from None


@dataclass(frozen=True)
class DepthConfig:
    """Where per-frame disparity comes from.

    Attributes:
        source: ``"stereovggt"`` (the paper's backbone) or ``"file"`` (a precomputed depth/disparity video,
            image or image folder aligned with the input).
        path: the precomputed depth for the ``file`` source.
        near: ``"bright"`` when larger values are nearer (disparity-like, the usual depth-video
            convention), ``"dark"`` when larger values are farther (depth-like).
        pipeline: which spec of ``pipelines/`` builds the model source (the paper's variants).
        num_tokens: token budget of the model input (MoGe-2's rule picks the grid from the aspect ratio).
        batch_size: frames per model call.
        weights_dir: a folder holding offline copies of the checkpoints.
        revisions: checkpoint revisions used instead of the pins, as ((key, revision), ...) sorted by key; given as
            a table {key: revision} (a preset) or "KEY=REV" strings (``--revision``). They travel with the config
            to every cluster worker; ``$M2S_REVISION_<KEY>`` is the fallback for keys not named.
    """

    source: str = "stereovggt"
    path: str | None = None
    near: str = "bright"
    pipeline: str = "stereovggt"
    num_tokens: int = 1200
    batch_size: int = 4
    weights_dir: str | None = None
    revisions: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "revisions", _revision_pairs(self.revisions))
        if self.source not in DEPTH_SOURCES:
            raise ConfigError(f"depth.source must be one of {', '.join(DEPTH_SOURCES)}, got {self.source!r}")
        if self.source == "file" and not self.path:
            raise ConfigError("depth.source 'file' needs depth.path (CLI: --depth PATH)")
        if self.near not in ("bright", "dark"):
            raise ConfigError(f"depth.near must be 'bright' or 'dark', got {self.near!r}")
        if not 64 <= self.num_tokens <= 10000:
            raise ConfigError(f"depth.num_tokens must be in [64, 10000], got {self.num_tokens}")
        if not 1 <= self.batch_size <= 256:
            raise ConfigError(f"depth.batch_size must be in [1, 256], got {self.batch_size}")


@dataclass(frozen=True)
class OutputConfig:
    """How the stereo pair is packed and encoded.

    Attributes:
        layout: one of LAYOUTS. ``two-stream`` writes two video tracks into a .mkv, or ``_L``/``_R`` files
            for other containers.
        anaglyph: anaglyph method (layout ``anaglyph`` only).
        codec: video encoder. ``crf``/``preset`` are passed to it (NVENC maps crf to constant QP).
        pix_fmt: None = automatic (yuv420p, or yuv420p10le for 10-bit sources with libx265/libsvtav1).
        segment_frames: frames per resumable segment.
        stereo_metadata: write Matroska stereo_mode / MP4 st3d (and, for vr180, the spherical projection:
            Matroska Projection / MP4 sv3d) where the container has them.
        name_style: the layout tag added to output file names so that players detect the format (see
            :mod:`mono2stereo_conv.naming`): ``none``, ``iw3``, ``kodi``, ``jellyfin``; None = ``iw3`` for a
            batch (a folder output) and ``none`` for a single ``-o`` file name.
        vr_fov: vr180 only: horizontal angle in degrees the flat frame's virtual screen spans (None = 90, iw3's).
        vr_distance: vr180 only: distance of the virtual screen in metres (None = 1.5): the eyes converge on
            it, so zero parallax sits at this distance and the behind-the-screen limit must not pass infinity.
        image_format: photos in a batch: ``png``, ``jpg``, ``webp``, ``tiff`` or ``mpo`` (the two eyes as a stereo
            MP file); None = the input's format (PNG for a 16-bit photo). A single ``-o`` name's extension decides.
        image_quality: JPEG / WebP / MPO quality (1..100).
    """

    layout: str = "sbs-full"
    anaglyph: str = "dubois"
    codec: str = "libx264"
    crf: int = 18
    preset: str = "medium"
    pix_fmt: str | None = None
    segment_frames: int = 240
    stereo_metadata: bool = True
    name_style: str | None = None
    vr_fov: float | None = None
    vr_distance: float | None = None
    image_format: str | None = None
    image_quality: int = 95

    def __post_init__(self) -> None:
        if self.image_format is not None and self.image_format not in IMAGE_FORMATS:
            raise ConfigError(f"output.image_format must be one of {', '.join(IMAGE_FORMATS)}, got "
                              f"{self.image_format!r}")
        if not (isinstance(self.image_quality, int) and 1 <= self.image_quality <= 100):
            raise ConfigError(f"output.image_quality must be an integer in [1, 100], got {self.image_quality!r}")
        if self.name_style is not None and self.name_style not in NAME_STYLES:
            raise ConfigError(f"output.name_style must be one of {', '.join(NAME_STYLES)}, got {self.name_style!r}")
        for key, low, high in (("vr_fov", 10.0, 170.0), ("vr_distance", 0.3, 100.0)):
            value = getattr(self, key)
            if value is None:
                continue
            if self.layout != "vr180":
                raise ConfigError(f"output.{key} applies only to layout 'vr180' (layout is {self.layout!r})")
            if not (_is_number(value) and low <= value <= high):
                raise ConfigError(f"output.{key} must be in [{low:g}, {high:g}], got {value!r}")
        if self.layout not in LAYOUTS:
            raise ConfigError(f"output.layout must be one of {', '.join(LAYOUTS)}, got {self.layout!r}")
        if self.anaglyph not in ANAGLYPHS:
            raise ConfigError(f"output.anaglyph must be one of {', '.join(ANAGLYPHS)}, got {self.anaglyph!r}")
        if self.codec not in CODECS:
            raise ConfigError(f"output.codec must be one of {', '.join(CODECS)}, got {self.codec!r}")
        if not 0 <= self.crf <= 63:
            raise ConfigError(f"output.crf must be in [0, 63], got {self.crf}")
        if self.preset not in encoders.X264_PRESETS:
            raise ConfigError(f"output.preset must be one of {', '.join(encoders.X264_PRESETS)}, got {self.preset!r}")
        if not 1 <= self.segment_frames <= 100000:
            raise ConfigError(f"output.segment_frames must be in [1, 100000], got {self.segment_frames}")


@dataclass(frozen=True)
class InputConfig:
    """How the input is decoded.

    Attributes:
        deinterlace: ``"auto"`` deinterlaces sources whose frames are flagged interlaced (FFmpeg's bwdif, one
            frame out per frame in, with a notice); ``"on"`` always; ``"off"`` never.
    """

    deinterlace: str = "auto"

    def __post_init__(self) -> None:
        if self.deinterlace not in ("auto", "on", "off"):
            raise ConfigError(f"input.deinterlace must be 'auto', 'on' or 'off', got {self.deinterlace!r}")


SUBTITLE_MODES = ("auto", "3d", "copy", "none")


@dataclass(frozen=True)
class SubtitleConfig:
    """What becomes of the input's subtitles (see :mod:`mono2stereo_conv.subtitles` and the README).

    Attributes:
        mode: ``"3d"`` - every text track redrawn in each eye of a packed layout at a depth (Matroska outputs);
            ``"copy"`` - copied as they are; ``"none"`` - dropped; ``"auto"`` - 3d for sbs/tb layouts into
            Matroska, else copy.
        depth: ``"auto"`` (just in front of the content under each event), ``"screen"`` (0) or a fixed
            disparity in percent of the width (crossed > 0).
        margin_pct: auto: how far in front of the nearest covered content, % of the width.
        step_pct: auto: the largest depth change between events less than a second apart, % of the width.
    """

    mode: str = "auto"
    depth: str | float = "auto"
    margin_pct: float = 0.2
    step_pct: float = 0.25

    def __post_init__(self) -> None:
        if self.mode not in SUBTITLE_MODES:
            raise ConfigError(f"subtitles.mode must be one of {', '.join(SUBTITLE_MODES)}, got {self.mode!r}")
        if self.depth not in ("auto", "screen") and not (_is_number(self.depth) and -5 <= self.depth <= 10):
            raise ConfigError(f"subtitles.depth must be 'auto', 'screen' or a percentage of the width in [-5, 10], "
                              f"got {self.depth!r}")
        for key in ("margin_pct", "step_pct"):
            if not (_is_number(getattr(self, key)) and 0 <= getattr(self, key) <= 5):
                raise ConfigError(f"subtitles.{key} must be in [0, 5] percent of the width, got {getattr(self, key)!r}")


@dataclass(frozen=True)
class WindowConfig:
    """The floating window: black bands at the frame edges that keep content in front of the screen from being cut
    by the frame (see :mod:`mono2stereo_conv.stages.window` and docs/floating-window.md).

    Attributes:
        floating: ``"auto"`` - per shot and edge, as wide as the crossed content touching the edge needs;
            ``"off"`` - no bands.
        cap_pct: the widest band, % of the frame width (a notice names the frames that needed more).
        rate_pct: how fast a band may widen or narrow within a shot, % of the frame width per second.
    """

    floating: str = "auto"
    cap_pct: float = 3.0
    rate_pct: float = 1.0

    def __post_init__(self) -> None:
        if self.floating not in ("auto", "off"):
            raise ConfigError(f"window.floating must be 'auto' or 'off', got {self.floating!r}")
        if not (_is_number(self.cap_pct) and 0 < self.cap_pct <= 10):
            raise ConfigError(f"window.cap_pct must be in (0, 10] percent of the width, got {self.cap_pct!r}")
        if not (_is_number(self.rate_pct) and 0.1 <= self.rate_pct <= 100):
            raise ConfigError(f"window.rate_pct must be in [0.1, 100] percent of the width per second, "
                              f"got {self.rate_pct!r}")


@dataclass(frozen=True)
class ShotOverride:
    """One per-shot grading entry (``--shots FILE``): which frames, and the settings that replace the film's there.

    Attributes:
        shot: the shot number (1 = the first, as the depth script numbers them), or None for a time range.
        start / end: a time range in seconds, [start, end), when ``shot`` is None.
        convergence: ``"auto"`` or 0..1 (as ``stereo.convergence``); None keeps the film's.
        strength: a factor on the film's strength (``stereo.baseline`` or ``stereo.divergence``); None = 1.
        parallax_front / parallax_behind: comfort limits, % of the width; None keeps the film's.
        floating_window: ``"auto"`` or ``"off"``; None keeps the film's.
        two_d: both eyes the source picture (title cards, a shot the model gets wrong).
    """

    shot: int | None = None
    start: float | None = None
    end: float | None = None
    convergence: float | str | None = None
    strength: float | None = None
    parallax_front: float | None = None
    parallax_behind: float | None = None
    floating_window: str | None = None
    two_d: bool = False

    def __post_init__(self) -> None:
        where = f"shot {self.shot}" if self.shot is not None else f"time range {self.start}..{self.end} s"
        if self.shot is not None:
            if not (isinstance(self.shot, int) and not isinstance(self.shot, bool) and self.shot >= 1):
                raise ConfigError(f"shots: the shot number must be an integer >= 1, got {self.shot!r}")
            if self.start is not None or self.end is not None:
                raise ConfigError(f"shots: {where} has a time range too; give a shot number or start/end")
        elif not (_is_number(self.start) and _is_number(self.end) and 0 <= self.start < self.end):
            raise ConfigError(f"shots: an entry needs a shot number or start < end in seconds, got {where}")
        if self.strength is not None and not (_is_number(self.strength) and 0 < self.strength <= 10):
            raise ConfigError(f"shots: {where}: strength must be a factor in (0, 10] (2d = true for none), "
                              f"got {self.strength!r}")
        for key in ("parallax_front", "parallax_behind"):
            value = getattr(self, key)
            if value is not None and not (_is_number(value) and 0 <= value <= 10):
                raise ConfigError(f"shots: {where}: {key} must be in [0, 10] percent of the width, got {value!r}")
        if self.convergence not in (None, "auto") and not (_is_number(self.convergence) and 0 <= self.convergence <= 1):
            raise ConfigError(f"shots: {where}: convergence must be 'auto' or in [0, 1], got {self.convergence!r}")
        if self.floating_window not in (None, "auto", "off"):
            raise ConfigError(f"shots: {where}: floating_window must be 'auto' or 'off', got {self.floating_window!r}")
        if not isinstance(self.two_d, bool):
            raise ConfigError(f"shots: {where}: 2d must be true or false, got {self.two_d!r}")

    def stereo(self, film: StereoConfig, metric: bool) -> StereoConfig:
        """The film's stereo settings with this entry's replacements, for a metric or relative depth source."""
        changes: dict[str, Any] = {}
        if self.convergence is not None:
            changes["convergence"] = self.convergence
            if self.convergence != "auto":
                changes["zero_parallax_percentile"] = None
        for key, name in (("parallax_front", "parallax_front_pct"), ("parallax_behind", "parallax_behind_pct")):
            if getattr(self, key) is not None:
                changes[name] = getattr(self, key)
        if self.strength is not None:
            if film.mode_for(metric) == "prior":
                changes["baseline"] = film.effective_baseline * self.strength
            else:
                changes["divergence"] = film.effective_divergence * self.strength
        try:
            return dataclasses.replace(film, **changes)
        except ConfigError as exc:
            where = f"shot {self.shot}" if self.shot is not None else f"{self.start}..{self.end} s"
            raise ConfigError(f"shots: {where}: {exc}") from None


@dataclass(frozen=True)
class GradingConfig:
    """Per-shot overrides (``--shots FILE``, :mod:`mono2stereo_conv.grading`); entries later in the file win."""

    overrides: tuple[ShotOverride, ...] = ()

    def __post_init__(self) -> None:
        items = []
        for item in self.overrides:
            if isinstance(item, Mapping):
                try:
                    item = ShotOverride(**item)
                except TypeError as exc:
                    raise ConfigError(f"shots: {exc}") from None
            if not isinstance(item, ShotOverride):
                raise ConfigError(f"shots: an entry must be a table of settings, got {item!r}")
            items.append(item)
        object.__setattr__(self, "overrides", tuple(items))


@dataclass(frozen=True)
class ConvertConfig:
    """Everything a conversion needs, besides the input and output paths."""

    input: InputConfig = field(default_factory=InputConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    stereo: StereoConfig = field(default_factory=StereoConfig)
    temporal: TemporalConfig = field(default_factory=TemporalConfig)
    fill: FillConfig = field(default_factory=FillConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    synthesis: SynthesisConfig = field(default_factory=SynthesisConfig)
    subtitles: SubtitleConfig = field(default_factory=SubtitleConfig)
    window: WindowConfig = field(default_factory=WindowConfig)
    grading: GradingConfig = field(default_factory=GradingConfig)
    device: str = "auto"

    def __post_init__(self) -> None:
        if not (self.device in ("auto", "cpu") or self.device.startswith(("cuda", "mps"))):
            raise ConfigError(f"device must be 'auto', 'cpu', 'cuda[:N]' or 'mps', got {self.device!r}")
        if self.fill.method == "temporal" and self.synthesis.backend == "torch":
            raise ConfigError("fill.method 'temporal' runs on the numpy synthesis backend: use backend 'numpy' or "
                              "'auto' (which picks numpy for it)")
        metric = self.depth.source in METRIC_SOURCES
        self.stereo.mode_for(metric, origin=f"depth source {self.depth.source!r} with stereo mode {self.stereo.mode!r}")
        if self.output.layout == "vr180":
            from .layouts.vr180 import check_behind_limit

            check_behind_limit(self.stereo.parallax_behind_pct, self.output.vr_fov, self.output.vr_distance)

    # --- dict round trip -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ConvertConfig:
        return merge(cls(), data)


def merge(base, overrides: dict[str, Any], *, origin: str = "overrides", _prefix: str = ""):
    """Return ``base`` (a dataclass: a :class:`ConvertConfig`, or a pipeline spec's model config) with the values of
    ``overrides`` replaced: a nested table updates the nested dataclass, a list becomes a tuple. The one override
    function of presets, API/CLI overrides and pipeline specs.

    Raises:
        ConfigError: on an unknown key or a non-table for a section, naming it and where it came from.
    """
    if not isinstance(overrides, dict):
        raise ConfigError(f"{origin}: expected a table of settings, got {type(overrides).__name__}")
    known = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ConfigError(f"{origin}: unknown key(s) {', '.join(_prefix + k for k in unknown)} "
                          f"(known: {', '.join(sorted(known))})")
    changes: dict[str, Any] = {}
    for name, value in overrides.items():
        current = getattr(base, name)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ConfigError(f"{origin}: [{_prefix}{name}] must be a table, got {value!r}")
            value = merge(current, value, origin=origin, _prefix=f"{_prefix}{name}.")
        elif isinstance(value, list):
            value = tuple(value)
        changes[name] = value
    try:
        return dataclasses.replace(base, **changes)
    except TypeError as exc:  # wrong type of value caught by a dataclass check
        raise ConfigError(f"{origin}: {exc}") from None


# --- presets ---------------------------------------------------------------------------------------------
def data_dir(kind: str):
    """The shipped ``presets`` or ``pipelines`` folder: inside the installed package (setup.py copies it there),
    else the top-level folder of a source checkout."""
    installed = resources.files("mono2stereo_conv").joinpath(kind)
    if installed.is_dir():
        return installed
    return Path(__file__).resolve().parent.parent / kind


def preset_text(name: str) -> str:
    """The TOML text of a shipped preset."""
    return data_dir("presets").joinpath(f"{name}.toml").read_text(encoding="utf-8")


def list_presets() -> list[str]:
    """Names of the presets shipped inside the package."""
    return sorted(p.name[:-5] for p in data_dir("presets").iterdir() if p.name.endswith(".toml"))


def read_toml(kind: str, name_or_path: str | Path) -> tuple[dict[str, Any], str, str | None]:
    """The one reader of presets and pipeline specs: a shipped file of ``kind`` (``"presets"``, ``"pipelines"``)
    by name, or a ``.toml`` file by path. Returns the table, its origin for messages (``preset 'name'`` or the
    path) and the name it was asked by (None for a path).

    Raises:
        ConfigError: an unknown name (listing the shipped ones) or invalid TOML.
    """
    candidate, what = Path(name_or_path), kind[:-1]
    if str(name_or_path).endswith(".toml") and candidate.is_file():
        text, origin, expected = candidate.read_text(encoding="utf-8"), str(candidate), None
    else:
        res = data_dir(kind).joinpath(f"{name_or_path}.toml")
        if not res.is_file():
            shipped = sorted(p.name[:-5] for p in data_dir(kind).iterdir() if p.name.endswith(".toml"))
            raise ConfigError(f"unknown {what} {str(name_or_path)!r}; shipped {kind}: {', '.join(shipped)} "
                              "(or give the path of a .toml file)")
        text, origin, expected = res.read_text(encoding="utf-8"), f"{what} {str(name_or_path)!r}", str(name_or_path)
    try:
        return tomllib.loads(text), origin, expected
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: not valid TOML: {exc}") from None


def load_preset(name_or_path: str) -> dict[str, Any]:
    """Read a preset by name (shipped) or by path to a .toml file; returns its raw table."""
    data, _, _ = read_toml("presets", name_or_path)
    data.pop("description", None)
    return data


def build_config(preset: str | None = None, overrides: dict[str, Any] | None = None) -> ConvertConfig:
    """defaults < preset < overrides. ``overrides`` is {section: {key: value}}; None values are ignored."""
    cfg = ConvertConfig()
    if preset:
        cfg = merge(cfg, load_preset(preset), origin=f"preset {preset!r}")
    if overrides:
        cleaned = {
            s: {k: v for k, v in vals.items() if v is not None} if isinstance(vals, dict) else vals
            for s, vals in overrides.items()
            if vals is not None
        }
        cfg = merge(cfg, {s: v for s, v in cleaned.items() if v != {}}, origin="command-line options")
    return cfg
