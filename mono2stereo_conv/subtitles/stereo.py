"""One ASS event per eye: a text track redrawn for a packed side-by-side or top-bottom picture.

The output script's resolution is the packed picture's size in pixels, so no renderer rescales or stretches it.
Each eye's copy keeps the source's place in the eye: a plain event through its margins (so it wraps at the eye's
width, as in the source), a positioned one through its transformed ``\\pos``/``\\move``/``\\org``; half layouts
squeeze it with ScaleX (SBS) or ScaleY (TB) to its normal shape once the eye is stretched back. The copies are
shifted by the event's disparity ``d`` (eye pixels) as the picture is: left at x (symmetric: x + d/2), right
at x - d (symmetric: x - d/2), and clipped (``\\clip``) to their eye, so nothing crosses the seam. Source
rectangle clips are moved with the text and intersected with the eye; vector clips are replaced by the eye's.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass

import pysubs2

from .placement import BLOCK, alignment, margins, overrides, play_res

_SCALED = re.compile(r"\\(fs|bord|xbord|ybord|shad|xshad|yshad|blur|be)([-\d.]+)")
_FSC = re.compile(r"\\fsc([xy])([\d.]+)")
_FSP = re.compile(r"\\fsp([-\d.]+)")
_POINTS = re.compile(r"\\(pos|org|move)\(([^)]*)\)")
_RECT_CLIP = re.compile(r"\\(i?clip)\(\s*([-\d.]+)\s*,\s*([-\d.]+)\s*,\s*([-\d.]+)\s*,\s*([-\d.]+)\s*\)")
_ANY_CLIP = re.compile(r"\\i?clip\([^)]*\)")


@dataclass(frozen=True)
class EyeFrame:
    """Where one eye lies in the packed picture (packed pixels) and how it is squeezed."""

    x0: float
    y0: float
    sx: float  # packed pixels per eye pixel, horizontally (0.5 for sbs-half)
    sy: float  # vertically (0.5 for tb-half)
    width: int  # the eye, in eye pixels
    height: int

    def rect(self) -> tuple[int, int, int, int]:
        return (round(self.x0), round(self.y0), round(self.x0 + self.width * self.sx),
                round(self.y0 + self.height * self.sy))


def eye_frames(layout: str, eye: tuple[int, int], packed: tuple[int, int]) -> list[EyeFrame]:
    """The left and right eyes' places for a packed layout (``sbs-full``, ``sbs-half``, ``tb-full``, ``tb-half``)."""
    w, h = eye
    pw, ph = packed
    if layout.startswith("sbs"):
        sx = pw / 2 / w
        return [EyeFrame(k * pw / 2, 0.0, sx, ph / h, w, h) for k in (0, 1)]
    if layout.startswith("tb"):
        sy = ph / 2 / h
        return [EyeFrame(0.0, k * ph / 2, pw / w, sy, w, h) for k in (0, 1)]
    raise ValueError(f"layout {layout!r} does not pack two eyes into one picture")


def eye_shifts(d: float, symmetric: bool) -> tuple[float, float]:
    """Horizontal shifts (eye pixels) of the left and right copies for disparity ``d`` (crossed > 0)."""
    return (d / 2, -d / 2) if symmetric else (0.0, -d)


def stereo_document(doc: pysubs2.SSAFile, depths: list[float], eyes: list[EyeFrame], packed: tuple[int, int],
                    symmetric: bool = False) -> pysubs2.SSAFile:
    """The two-eye version of ``doc``: its styles rescaled to packed pixels, two events per event."""
    px, py = play_res(doc)
    ax, ay = eyes[0].width / px, eyes[0].height / py  # eye pixels per script unit
    sx, sy = eyes[0].sx, eyes[0].sy
    out = pysubs2.SSAFile()
    out.info = {**doc.info, "PlayResX": str(packed[0]), "PlayResY": str(packed[1]), "ScaledBorderAndShadow": "yes"}
    out.info.pop("LayoutResX", None)
    out.info.pop("LayoutResY", None)
    out.fonts_opaque = dict(doc.fonts_opaque)
    scaled_borders = doc.info.get("ScaledBorderAndShadow", "yes").lower() != "no"
    for name, style in doc.styles.items():
        out.styles[name] = _style(style, ax, ay, sx, sy, scaled_borders)
    for event, d in zip(doc.events, depths, strict=True):
        if event.is_comment:
            out.events.append(event.copy())
            continue
        style = doc.styles.get(event.style) or pysubs2.SSAStyle()
        for frame, dx in zip(eyes, eye_shifts(d, symmetric), strict=True):
            out.events.append(_eye_event(event, style, frame, dx, (ax, ay), packed, py))
    return out


def _style(style: pysubs2.SSAStyle, ax: float, ay: float, sx: float, sy: float, scaled: bool) -> pysubs2.SSAStyle:
    s = style.copy()
    s.fontsize = style.fontsize * ay
    k = ay if scaled else 1.0
    s.outline, s.shadow = style.outline * k, style.shadow * k
    s.spacing = style.spacing * ax * sx
    s.scalex, s.scaley = style.scalex * sx, style.scaley * sy  # the half layouts' squeeze (full: 1)
    s.marginl, s.marginr = round(style.marginl * ax * sx), round(style.marginr * ax * sx)
    s.marginv = round(style.marginv * ay * sy)
    return s


def _eye_event(event: pysubs2.SSAEvent, style: pysubs2.SSAStyle, frame: EyeFrame, dx: float,
               scale: tuple[float, float], packed: tuple[int, int], py: float) -> pysubs2.SSAEvent:
    ax, ay = scale
    e = copy.copy(event)
    x = lambda v: frame.x0 + (float(v) * ax + dx) * frame.sx  # noqa: E731 - script x -> packed x
    y = lambda v: frame.y0 + float(v) * ay * frame.sy  # noqa: E731
    text = BLOCK.sub(lambda m: _block(m.group(0), x, y, ay, ax * frame.sx, frame), event.text)
    clip = _clip(event.text, x, y, frame)
    a = alignment(event, style)
    left, right, vert = margins(event, style)
    pw, ph = packed
    e.marginl = max(0, round(x(left)))
    e.marginr = max(0, round(pw - x(frame.width / ax - right)))
    row = (a - 1) // 3
    positioned = "\\pos(" in text or "\\move(" in text
    if row == 1 and not positioned and frame.height * frame.sy < ph:  # middle of a top-bottom eye: ASS centres
        col = (a - 1) % 3  # in the whole picture, so the eye's centre is given as a position
        anchor = (left, (left + frame.width / ax - right) / 2, frame.width / ax - right)[col]
        clip += f"\\pos({x(anchor):.2f},{y(py / 2):.2f})"
    elif row == 0:
        e.marginv = max(0, round(ph - y(frame.height / ay - vert)))
    else:
        e.marginv = max(0, round(y(vert)))
    e.text = "{" + clip + "}" + text
    return e


def _block(block: str, x, y, ay: float, axs: float, frame: EyeFrame) -> str:
    """One override block in packed pixels: points moved, sizes scaled, squeeze applied, clips dropped (the eye's
    clip, at the front, replaces them)."""
    def points(m: re.Match) -> str:
        values = [v.strip() for v in m.group(2).split(",")]
        for i in range(0, min(len(values), 4), 2):
            if i + 1 < len(values):
                values[i], values[i + 1] = f"{x(values[i]):.2f}", f"{y(values[i + 1]):.2f}"
        return f"\\{m.group(1)}({','.join(values)})"

    block = _ANY_CLIP.sub("", block)
    block = _POINTS.sub(points, block)
    block = _SCALED.sub(lambda m: f"\\{m.group(1)}{float(m.group(2)) * ay:.3g}", block)
    block = _FSP.sub(lambda m: f"\\fsp{float(m.group(1)) * axs:.3g}", block)
    squeeze = {"x": frame.sx, "y": frame.sy}
    return _FSC.sub(lambda m: f"\\fsc{m.group(1)}{float(m.group(2)) * squeeze[m.group(1)]:.4g}", block)


def _clip(text: str, x, y, frame: EyeFrame) -> str:
    """``\\clip`` to the eye, intersected with the event's own rectangle clip (moved with it)."""
    x0, y0, x1, y1 = frame.rect()
    m = _RECT_CLIP.search(overrides(text))
    if m and m.group(1) == "clip":
        x0, x1 = max(x0, round(x(m.group(2)))), min(x1, round(x(m.group(4))))
        y0, y1 = max(y0, round(y(m.group(3)))), min(y1, round(y(m.group(5))))
    return f"\\clip({x0},{y0},{max(x0, x1)},{max(y0, y1)})"
