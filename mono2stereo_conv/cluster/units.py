"""Work units of one film: the decode-only planning pass and the split of the film at shot cuts.

A unit converts the frames ``[first, end)`` (display indices) into segments of its own. What a unit decodes is
wider than what it outputs, so that every output frame sees exactly the inputs it sees in a single run:

    decode_from <= warm_from <= first < end <= decode_to

* ``[decode_from, warm_from)``: depth only. ``decode_from`` is ``warm_from`` rounded down to a multiple of the
  depth batch, so the depth source sees the same batches as in a run from frame 0 (a batched GPU model need not
  give bit-identical maps for a different batch composition).
* ``[warm_from, first)``: warm-up of the shot detector and the statistics (no synthesis, no output). Empty when
  ``first`` is a shot cut: the stages reset at every cut, so a fresh state is the single run's state there.
  For a unit that starts inside a shot it starts at the shot's first frame when that is at most ``warmup``
  frames back (exact), else ``warmup`` frames back (the statistics' EMA then converges to the single run's
  value; the driver checks the seam and re-runs the unit from its predecessor's state when it differs).
* ``[end, decode_to)``: look-ahead. The statistics window and the floating window's look-ahead of the last output
  frames (when ``end`` is inside a shot) and the rest of the last depth batch.

Units are whole shots packed up to ``unit_frames``; a shot longer than twice that is split into pieces of about
``unit_frames`` (unless ``split_shots`` is off: a stateful hole filler, whose state is not in the records).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass

from ..config import ConvertConfig, TemporalConfig
from ..stages.shots import ShotDetector, frame_probe, probe_histogram

MAX_WARMUP = 2000
EMA_CONVERGED = 2.0**-60  # decay^warmup below this: the EMA forgets its start below float64 resolution


@dataclass(frozen=True)
class Unit:
    """One work unit (see the module docstring); ``decode_pts``: pts of frame ``decode_from`` (None: unknown)."""

    number: int
    first: int
    end: int
    warm_from: int
    decode_from: int
    decode_to: int
    shot_start: int  # first frame of the shot that holds ``first``
    decode_pts: int | None = None
    shot_index: int = 0  # the film's number (0-based) of the shot that holds ``first``

    @property
    def frames(self) -> int:
        return self.end - self.first

    @property
    def exact(self) -> bool:
        """Starts with the complete history of its shot (a cut, or a warm-up from the shot's first frame)."""
        return self.warm_from == self.shot_start

    def to_dict(self) -> dict:
        return asdict(self)


def warmup_frames(temporal: TemporalConfig) -> int:
    """Warm-up length for a unit starting inside a shot: the EMA's memory, ``decay^n <= EMA_CONVERGED``."""
    if not temporal.enabled or temporal.ema_decay == 0:
        return 0
    return min(MAX_WARMUP, math.ceil(math.log(EMA_CONVERGED) / math.log(temporal.ema_decay)))


def shot_starts(histograms: Sequence, threshold: float) -> list[int]:
    """First frame of every shot (0 included), by the conversion's own :class:`ShotDetector`."""
    detector = ShotDetector(threshold)
    return [i for i, h in enumerate(histograms) if detector.detect(h)[1]]


def scan(frames: Iterator, end_pts: int | None = None) -> tuple[list, list[int | None]]:
    """The decode-only pass: the cut-probe histogram and the pts of every frame, in display order (up to the first
    frame at ``end_pts`` or later, when given)."""
    histograms, pts = [], []
    for frame in frames:
        if end_pts is not None and frame.pts is not None and frame.pts >= end_pts:
            break
        histograms.append(probe_histogram(frame_probe(frame.rgb)))
        pts.append(frame.pts)
    return histograms, pts


def scan_ranges(info, parts: int) -> list[tuple[int | None, int | None]]:
    """``parts`` consecutive pts ranges [start, end) covering the stream (None: its first / last frame), of equal
    duration: the planning pass in pieces. One range when the source has no duration or time base."""
    if parts <= 1 or not info.duration or not info.time_base:
        return [(None, None)]
    first = info.start_time or 0.0
    edges = [round((first + k * info.duration / parts) / info.time_base) for k in range(1, parts)]
    return list(zip([None, *edges], [*edges, None], strict=True))


def _spans(total: int, starts: Sequence[int], unit_frames: int) -> list[tuple[int, int]]:
    """Whole shots packed greedily into spans of at most ``unit_frames`` (a longer shot is a span of its own)."""
    bounds = list(starts) + [total]
    spans, begin = [], 0
    for s, e in zip(bounds[:-1], bounds[1:], strict=True):
        if s > begin and e - begin > unit_frames:
            spans.append((begin, s))
            begin = s
    spans.append((begin, total))
    return spans


def _pieces(begin: int, end: int, unit_frames: int, split: bool) -> list[tuple[int, int]]:
    if not split or end - begin <= 2 * unit_frames:
        return [(begin, end)]
    count = math.ceil((end - begin) / unit_frames)
    edges = [begin + round(k * (end - begin) / count) for k in range(count + 1)]
    return list(zip(edges[:-1], edges[1:], strict=True))


def split_units(total: int, starts: Sequence[int], *, unit_frames: int, batch: int, window: int, warmup: int,
                split_shots: bool = True, pts: Sequence[int | None] | None = None) -> list[Unit]:
    """The units of a film of ``total`` frames whose shots start at ``starts`` (sorted, 0 first)."""
    if total <= 0:
        return []
    if unit_frames < 1 or batch < 1 or window < 1:
        raise ValueError(f"unit_frames, batch and window must be >= 1, got {unit_frames}, {batch}, {window}")
    cuts = set(starts)
    units: list[Unit] = []
    for span in _spans(total, starts, unit_frames):
        for first, end in _pieces(*span, unit_frames, split_shots):
            shot_index = bisect.bisect_right(starts, first) - 1
            shot_start = starts[shot_index]
            warm_from = first if first == shot_start else max(shot_start, first - warmup)
            decode_from = warm_from // batch * batch
            ahead = end if end == total or end in cuts else end + window - 1
            decode_to = min(total, max(ahead, -(-end // batch) * batch))
            units.append(Unit(len(units), first, end, warm_from, decode_from, decode_to, shot_start,
                              pts[decode_from] if pts is not None else None, shot_index))
    return units


def plan_units(frames: Iterator, cfg: ConvertConfig, unit_frames: int) -> tuple[int, list[Unit]]:
    """Scan ``frames`` (the whole film, decoded) and split it: (frame total, units)."""
    return units_of_scan(*scan(frames), cfg, unit_frames)


def units_of_scan(histograms: Sequence, pts: Sequence[int | None], cfg: ConvertConfig,
                  unit_frames: int, fps: float | None = None) -> tuple[int, list[Unit]]:
    """The units of a scanned film (every frame's cut-probe histogram and pts, in display order; ``fps``: its
    frame rate, which sets the floating window's look-ahead)."""
    from ..stages.window import lookahead_frames

    starts = shot_starts(histograms, cfg.temporal.cut_threshold)
    ahead = (cfg.temporal.window if cfg.temporal.enabled else 1) + lookahead_frames(cfg.window, cfg.stereo, fps,
                                                                                    cfg.grading)
    units = split_units(len(histograms), starts, unit_frames=unit_frames, batch=max(1, cfg.depth.batch_size),
                        window=ahead,
                        warmup=warmup_frames(cfg.temporal), split_shots=cfg.fill.method == "fast", pts=pts)
    return len(histograms), units
