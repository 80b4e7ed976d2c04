"""Where each subtitle event sits in the eye, what disparity lies under it, and the one depth it gets.

Boxes are estimated from the style and the text (no renderer): the anchor from the alignment and the margins,
or ``\\pos``/``\\move``; the height from the font size (``\\fs``), the line count (``\\N`` and the wrapping a
line of ``0.65 em`` per character implies) and the outline; the width from the longest line at ``0.65 em`` per
character (wider than most fonts' average), never beyond the margins. A conservative box (a little too big)
only puts the text in front of a little more content.

Depth (pixels of disparity, crossed > 0, in the eye's width): ``auto`` is the largest disparity in the box over
every frame the event is shown, plus a margin, in [0, front limit]; ``screen`` is 0; a number is that percentage
of the width. Events less than ``NEAR_S`` apart differ by at most a bounded step (the lower one is raised, so
no event goes behind what it covers).
"""

from __future__ import annotations

import bisect
import itertools
import re
from collections.abc import Iterable
from dataclasses import dataclass

import pysubs2

NEAR_S = 1.0  # events closer than this (s) change depth by at most the step
EM_PER_CHAR = 0.65  # estimated advance per character, in font sizes
LINE_HEIGHT = 1.25  # line height, in font sizes
BLOCK = re.compile(r"\{[^}]*\}")  # an override block
_POS = re.compile(r"\\pos\(\s*([-\d.]+)\s*,\s*([-\d.]+)\s*\)")
_MOVE = re.compile(r"\\move\(\s*([-\d.]+)\s*,\s*([-\d.]+)\s*,\s*([-\d.]+)\s*,\s*([-\d.]+)")
_AN = re.compile(r"\\an([1-9])")
_FS = re.compile(r"\\fs([\d.]+)")


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in eye pixels: columns [x0, x1), rows [y0, y1)."""

    x0: int
    y0: int
    x1: int
    y1: int


def play_res(doc: pysubs2.SSAFile) -> tuple[float, float]:
    """The script's resolution, with libass's defaults for a missing one (384 x 288; 4:3; 1280 <-> 1024)."""
    x, y = (float(doc.info.get(k) or 0) for k in ("PlayResX", "PlayResY"))
    if not x and not y:
        return 384.0, 288.0
    if not y:
        return x, 1024.0 if x == 1280 else x * 3 / 4
    if not x:
        return 1280.0 if y == 1024 else y * 4 / 3, y
    return x, y


def overrides(text: str) -> str:
    """The override tags of an event's text (every ``{...}`` block, joined)."""
    return "".join(BLOCK.findall(text))


def alignment(event: pysubs2.SSAEvent, style: pysubs2.SSAStyle) -> int:
    found = _AN.findall(overrides(event.text))
    return int(found[0]) if found else int(style.alignment)


def position(event: pysubs2.SSAEvent) -> list[tuple[float, float]]:
    """The event's ``\\pos`` point, or both ``\\move`` points (script units); [] when it has neither."""
    tags = overrides(event.text)
    if m := _POS.search(tags):
        return [(float(m[1]), float(m[2]))]
    if m := _MOVE.search(tags):
        return [(float(m[1]), float(m[2])), (float(m[3]), float(m[4]))]
    return []


def margins(event: pysubs2.SSAEvent, style: pysubs2.SSAStyle) -> tuple[float, float, float]:
    """(left, right, vertical) margins in script units: the event's where it sets them, else the style's."""
    return (float(event.marginl or style.marginl), float(event.marginr or style.marginr),
            float(event.marginv or style.marginv))


def event_box(doc: pysubs2.SSAFile, event: pysubs2.SSAEvent, eye: tuple[int, int]) -> Box:
    """The estimated box of ``event`` in an eye of ``eye`` = (width, height) pixels (see the module docstring)."""
    style = doc.styles.get(event.style) or pysubs2.SSAStyle()
    px, py = play_res(doc)
    fs_tags = _FS.findall(overrides(event.text))
    size = float(fs_tags[0]) if fs_tags else float(style.fontsize)
    left, right, vert = margins(event, style)
    room = max(1.0, px - left - right)
    lines = [line for line in BLOCK.sub("", event.text).replace("\\n", "\\N").split("\\N")]
    advance = EM_PER_CHAR * size * float(style.scalex) / 100
    rows = sum(max(1, -(-len(line) * advance // room)) for line in lines)
    pad = 2 * (float(style.outline) + float(style.shadow))
    width = min(room, max(len(line) for line in lines) * advance) + pad
    height = rows * LINE_HEIGHT * size * float(style.scaley) / 100 + pad
    a = alignment(event, style)
    col, row = (a - 1) % 3, (a - 1) // 3  # col 0 left, 1 centre, 2 right; row 0 bottom, 1 middle, 2 top
    points = position(event) or [((left, (left + px - right) / 2, px - right)[col],
                                  (py - vert, py / 2, vert)[row])]
    xs = [x - (0, width / 2, width)[col] for x, _ in points]
    ys = [y - (height, height / 2, 0)[row] for _, y in points]
    sx, sy = eye[0] / px, eye[1] / py
    return Box(max(0, int(min(xs) * sx)), max(0, int(min(ys) * sy)),
               min(eye[0], int(-(-(max(xs) + width) * sx // 1))), min(eye[1], int(-(-(max(ys) + height) * sy // 1))))


def event_key(track: int, event: int) -> str:
    return f"{track}:{event}"


class SubtitleProbe:
    """Per frame: the largest disparity under each event shown (what a segment records, see the README).

    Args:
        docs: the tracks' documents (event times in ms of the output timeline).
        offset: seconds between the source's timeline and the output's (frame times minus this).

    The boxes are made for the eye size of the first disparity map.
    """

    def __init__(self, docs: Iterable[pysubs2.SSAFile], offset: float):
        self._docs = list(docs)
        self._offset = offset
        self._events: list[tuple[float, float, str, Box]] = []
        self._starts: list[float] = []
        self._longest = 0.0
        self._eye: tuple[int, int] | None = None

    def _boxes(self, eye: tuple[int, int]) -> None:
        events = [(e.start / 1000, e.end / 1000, event_key(t, k), event_box(doc, e, eye))
                  for t, doc in enumerate(self._docs) for k, e in enumerate(doc.events) if not e.is_comment]
        self._events = sorted(events, key=lambda ev: ev[0])
        self._starts = [ev[0] for ev in self._events]
        self._longest = max((ev[1] - ev[0] for ev in self._events), default=0.0)
        self._eye = eye

    def record(self, item) -> dict[str, float] | None:
        """{event key: max disparity (px)} for the events shown at the frame of ``item`` (a ``StereoFrame``, or
        the device path's twin: ``disparity`` (H, W) numpy or torch); None when none is shown."""
        t = item.frame.time
        if t is None:
            return None
        eye = (int(item.disparity.shape[1]), int(item.disparity.shape[0]))
        if eye != self._eye:
            self._boxes(eye)
        t -= self._offset
        shown = {}
        hi = bisect.bisect_right(self._starts, t)
        lo = bisect.bisect_left(self._starts, t - self._longest)
        for start, end, key, box in self._events[lo:hi]:
            if start <= t < end and box.x1 > box.x0 and box.y1 > box.y0:
                shown[key] = round(float(item.disparity[box.y0:box.y1, box.x0:box.x1].max()), 3)
        return shown or None


def event_depths(doc: pysubs2.SSAFile, track: int, seen: dict[str, float], width: int, *, mode: str | float,
                 margin_pct: float, front_pct: float, step_pct: float) -> list[float]:
    """One disparity (eye pixels) per event of ``doc`` (see the module docstring).

    ``seen``: the largest disparity recorded under each event over every frame it is shown (events no frame
    showed get the screen, 0)."""
    depths = [depth_over(seen.get(event_key(track, k)), width, mode=mode, margin_pct=margin_pct, front_pct=front_pct)
              for k in range(len(doc.events))]
    return bounded_steps(doc.events, depths, step_pct / 100 * width) if mode == "auto" else depths


def depth_over(under: float | None, width: int, *, mode: str | float, margin_pct: float, front_pct: float) -> float:
    """One event's disparity from the largest disparity under it (None: never shown), before the step bound."""
    front = front_pct / 100 * width
    if mode == "screen":
        return 0.0
    if mode != "auto":
        return min(float(mode) / 100 * width, front)
    return 0.0 if under is None else min(max(0.0, under + margin_pct / 100 * width), front)


def bounded_steps(events: list[pysubs2.SSAEvent], depths: list[float], step: float) -> list[float]:
    """Raise depths so that events less than :data:`NEAR_S` apart (in time order) differ by at most ``step``."""
    order = sorted(range(len(events)), key=lambda k: (events[k].start, k))
    out = list(depths)
    pairs = [(a, b) for a, b in itertools.pairwise(order) if events[b].start - events[a].end < NEAR_S * 1000]
    for a, b in pairs:  # forward, then backward: both directions of every pair hold after the two passes
        out[b] = max(out[b], out[a] - step)
    for a, b in reversed(pairs):
        out[a] = max(out[a], out[b] - step)
    return out
