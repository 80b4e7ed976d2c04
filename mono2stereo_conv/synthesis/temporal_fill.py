"""Temporal hole fill: a disocclusion takes the background that nearby frames of the same shot show.

Per hole run of the warped right view, the far side (the valid neighbour of smaller warped disparity ``d_far``) is a
background pixel whose left-view column is exact; a hole pixel at right column x hides the background at left
column ``q = x + d_far``. Its motion t -> s is the DIS optical flow (at ``temporal_flow_width`` columns) of the far
surface a few columns past the silhouette (where it follows the background, not the occluder), refined by
block-matching the visible background strip and averaged over neighbouring rows. The candidate ``left_s`` at
``(q, y) + motion`` is accepted when it is farther than the occluder and not nearer than the far side (depth test)
and the flow s -> t brings the motion back (forward-backward test). Accepted candidates are averaged with weight
1 / |s - t|; the rest goes to :func:`~mono2stereo_conv.synthesis.fill.fast_fill` with the found pixels as valid at
their disparity. Frames (H, W, 3) uint8 RGB, disparities (H, W) float32 pixels (``left[y, x] ~ right[y, x - d]``).
The caller (:class:`~mono2stereo_conv.stages.temporal.TemporalViewSynthesis`) holds the window, one shot only.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .fill import fast_fill
from .warp import forward_warp

MIN_STEP_PX = 1.0  # a run whose two sides differ by less than this is a crack, not a disocclusion: fast fill
DEPTH_MARGIN = 0.3  # a candidate must be farther than the occluder by this share of the step (at least 0.5 px)
FAR_TOLERANCE = 0.3  # ... and not nearer than the far side by more than this share of the step (at least 1 px)
FLOW_OFFSETS = (4, 6, 9, 13, 18)  # the background's flow is read at these flow-grid columns past the silhouette
REFINE_PX = 3  # block-matching search around the flow's horizontal motion (full-resolution pixels)
STRIP_PX = 8  # columns of visible background matched
REMAP_COLUMNS = 4096
SMOOTH_ROWS = 2  # the block-matched shifts are averaged over this many flow-grid rows either way
FB_TOLERANCE_PX = 1.5  # forward-backward tolerance (full-resolution pixels), plus 10 % of the motion


@dataclass(frozen=True)
class Neighbour:
    """A frame s of the same shot seen from frame t: its left view (H, W, 3) uint8 and disparity (H, W) float32,
    and the flows t -> s and s -> t on the flow grid ((h, w, 2) float32, grid pixels; ``I_t(p) ~ I_s(p + F)``)."""

    offset: int  # s - t
    left: np.ndarray
    disparity: np.ndarray
    flow_to: np.ndarray
    flow_back: np.ndarray

    def mirrored(self) -> Neighbour:
        """The same neighbour for the mirrored frame (the left eye of symmetric stereo)."""
        def flip(flow):
            out = np.ascontiguousarray(flow[:, ::-1])
            out[..., 0] *= -1
            return out
        return Neighbour(self.offset, np.ascontiguousarray(self.left[:, ::-1]),
                         np.ascontiguousarray(self.disparity[:, ::-1]), flip(self.flow_to), flip(self.flow_back))


def flow_image(rgb: np.ndarray, flow_width: int) -> np.ndarray:
    """The grey picture the flow is computed on: ``rgb`` area-reduced to at most ``flow_width`` columns."""
    height, width = rgb.shape[:2]
    if width > flow_width:
        rgb = cv2.resize(rgb, (flow_width, max(8, round(height * flow_width / width))), interpolation=cv2.INTER_AREA)
    if rgb.dtype != np.uint8:
        rgb = (rgb >> 8).astype(np.uint8)
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def dense_flow(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """DIS optical flow (ultrafast preset) from one :func:`flow_image` to another: (h, w, 2) float32."""
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
    return dis.calc(first, second, None)


@dataclass(frozen=True)
class _Runs:
    """The disocclusion runs of a warped view: per run its row, far-side column, far-side (background) and
    near-side (occluder) warped disparity and direction (+1: far side on the right); per hole pixel its run and
    column."""

    row: np.ndarray
    far_col: np.ndarray
    far_d: np.ndarray
    near_d: np.ndarray
    direction: np.ndarray
    run: np.ndarray
    xs: np.ndarray


def _far_sides(holes: np.ndarray, order: np.ndarray) -> _Runs:
    height, width = holes.shape
    padded = np.zeros((height, width + 2), dtype=bool)
    padded[:, 1:-1] = holes
    rows, cols = np.divmod(np.flatnonzero(padded[:, 1:] != padded[:, :-1]), width + 1)
    run_row, start, end = rows[0::2], cols[0::2], cols[1::2]
    has_left, has_right = start > 0, end < width
    left_d = np.where(has_left, order[run_row, np.maximum(start - 1, 0)], np.inf)
    right_d = np.where(has_right, order[run_row, np.minimum(end, width - 1)], np.inf)
    far_right = right_d <= left_d
    far_d = np.minimum(left_d, right_d)
    near_d = np.where(has_left & has_right, np.maximum(left_d, right_d), far_d)
    keep = (has_left | has_right) & (near_d - far_d >= MIN_STEP_PX)
    lengths = (end - start)[keep]
    run = np.repeat(np.arange(int(keep.sum())), lengths)
    first = np.repeat(np.cumsum(lengths) - lengths, lengths)
    xs = np.repeat(start[keep], lengths) + (np.arange(run.size) - first)
    return _Runs(run_row[keep], np.where(far_right, end, start - 1)[keep], far_d[keep].astype(np.float32),
                 near_d[keep].astype(np.float32), np.where(far_right, 1, -1)[keep], run, xs)


def _sample_flow(flow: np.ndarray, xs: np.ndarray, ys: np.ndarray, scale: float) -> np.ndarray:
    """(N, 2) full-resolution flow at full-resolution points (nearest grid pixel)."""
    h, w = flow.shape[:2]
    gx = np.clip(np.rint(xs / scale).astype(np.int64), 0, w - 1)
    gy = np.clip(np.rint(ys / scale).astype(np.int64), 0, h - 1)
    return flow[gy, gx] * np.float32(scale)


def _flow_points(runs: _Runs, disparity: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Where each run's background motion is read: (runs, P) full-resolution columns of the left view of frame t
    on the far side, ``FLOW_OFFSETS`` flow-grid columns past the silhouette, and whether each lies on the far
    surface (disparity within ``MIN_STEP_PX`` of the far side's)."""
    width = disparity.shape[1]
    silhouette = runs.far_col + runs.far_d  # the far-side pixel's left-view column
    cols = silhouette[:, None] + runs.direction[:, None] * np.asarray(FLOW_OFFSETS, np.float32)[None] * scale
    inside = (cols >= 0) & (cols <= width - 1)
    ci = np.clip(np.rint(cols).astype(np.int64), 0, width - 1)
    surface = inside & (np.abs(disparity[runs.row[:, None], ci] - runs.far_d[:, None]) < MIN_STEP_PX)
    surface[~surface.any(axis=1), 0] = True  # no sample on the far surface: the nearest one
    return cols, surface


def _background_motion(flow: np.ndarray, runs: _Runs, cols: np.ndarray, surface: np.ndarray,
                       scale: float) -> np.ndarray:
    """(runs, 2): the mean flow over each run's far-surface points."""
    rows = np.broadcast_to(runs.row[:, None], cols.shape)
    samples = _sample_flow(flow, cols.ravel(), rows.ravel(), scale).reshape(*cols.shape, 2)
    weight = surface.astype(np.float32)
    return (samples * weight[..., None]).sum(axis=1) / weight.sum(axis=1)[:, None]


def _refine(left: np.ndarray, other: np.ndarray, runs: _Runs, motion: np.ndarray) -> np.ndarray:
    """(runs,) horizontal motion refined by block matching: the shift within ``REFINE_PX`` of the flow's that best
    matches the far side's visible background strip (``STRIP_PX`` columns past the silhouette) of frame t's left
    view in frame s's (sum of absolute differences, the flow's own shift preferred on ties)."""
    width = left.shape[1]
    silhouette = runs.far_col + runs.far_d
    strip = silhouette[:, None] + runs.direction[:, None] * np.arange(1, STRIP_PX + 1, dtype=np.float32)[None]
    rows = np.broadcast_to(runs.row[:, None], strip.shape).astype(np.float32)
    reference = _bilinear(left, np.clip(strip, 0, width - 1).ravel(), rows.ravel()).reshape(*strip.shape, 3)
    shifts = np.arange(-REFINE_PX, REFINE_PX + 1, dtype=np.float32)
    costs = []
    for u in shifts:
        xs = np.clip(strip + motion[:, :1] + u, 0, width - 1)
        ys = np.clip(rows + motion[:, 1:], 0, other.shape[0] - 1)
        moved = _bilinear(other, xs.ravel(), ys.ravel()).reshape(*strip.shape, 3)
        costs.append(np.abs(moved - reference).mean(axis=(1, 2)) + 0.5 * abs(u))
    return motion[:, 0] + shifts[np.argmin(np.stack(costs, axis=1), axis=1)]


def _bilinear(image: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """(N, 3) float32 bilinear samples of ``image`` at the points (border replicated)."""
    n = xs.size
    if not n:
        return np.zeros((0, image.shape[2]), np.float32)
    side = -(-n // REMAP_COLUMNS) * REMAP_COLUMNS  # cv2.remap maps are limited to 32767 columns
    mx, my = np.zeros(side, np.float32), np.zeros(side, np.float32)
    mx[:n], my[:n] = xs, ys
    shape = (side // REMAP_COLUMNS, REMAP_COLUMNS)
    out = cv2.remap(image, mx.reshape(shape), my.reshape(shape), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(side, -1)[:n].astype(np.float32)


def _footprint_disparity(disparity: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """The nearest (largest) disparity over the bilinear footprint of each point, widened by one column on either
    side (an anti-aliased silhouette pixel of a nearer surface is not background)."""
    height, width = disparity.shape
    x0, y0 = np.floor(xs).astype(np.int64), np.floor(ys).astype(np.int64)
    out = np.full(xs.shape, -np.inf, np.float32)
    for dy in (0, 1):
        row = np.clip(y0 + dy, 0, height - 1)
        for dx in (0, 1):
            out = np.maximum(out, disparity[row, np.clip(x0 + dx, 0, width - 1)])
    return out


def _subset(runs: _Runs, sel: np.ndarray) -> _Runs:
    """The runs ``sel`` (their per-run fields only)."""
    return _Runs(runs.row[sel], runs.far_col[sel], runs.far_d[sel], runs.near_d[sel], runs.direction[sel],
                 np.zeros(0, np.int64), np.zeros(0, np.int64))


def _motion(nb: Neighbour, left: np.ndarray, runs: _Runs, cols: np.ndarray, surface: np.ndarray,
            scale: float) -> tuple[np.ndarray, np.ndarray]:
    """(runs, 2) background motion t -> s of each run (flow, refined by block matching) and whether it passes the
    forward-backward test."""
    motion = _background_motion(nb.flow_to, runs, cols, surface, scale)
    back = _background_motion(nb.flow_back, runs, cols + motion[:, :1], surface, scale)
    consistent = np.hypot(*(motion + back).T) <= FB_TOLERANCE_PX + 0.1 * np.hypot(*motion.T)
    refined = _refine(left, nb.left, runs, motion)
    motion[:, 0] += _smooth_over_rows(runs, refined - motion[:, 0], left.shape[:2], scale)
    return motion, consistent


def _smooth_over_rows(runs: _Runs, values: np.ndarray, size: tuple[int, int], scale: float) -> np.ndarray:
    """(runs,) ``values`` averaged over the runs of the same silhouette side within ``SMOOTH_ROWS`` flow-grid rows
    and one grid column (one row's block match alone is noisy: neighbouring rows would tear apart)."""
    height, width = (max(1, round(v / scale)) + 1 for v in size)
    gy = np.clip(np.rint(runs.row / scale).astype(np.int64), 0, height - 1)
    gx = np.clip(np.rint((runs.far_col + runs.far_d) / scale).astype(np.int64), 0, width - 1)
    out = np.empty_like(values)
    for side in (-1, 1):
        pick = runs.direction == side
        total = np.zeros((height, width), np.float32)
        count = np.zeros((height, width), np.float32)
        np.add.at(total, (gy[pick], gx[pick]), values[pick])
        np.add.at(count, (gy[pick], gx[pick]), 1.0)
        box = (3, 2 * SMOOTH_ROWS + 1)
        total = cv2.boxFilter(total, -1, box, normalize=False, borderType=cv2.BORDER_CONSTANT)
        count = cv2.boxFilter(count, -1, box, normalize=False, borderType=cv2.BORDER_CONSTANT)
        out[pick] = total[gy[pick], gx[pick]] / np.maximum(count[gy[pick], gx[pick]], 1.0)
    return out


def find_background(left: np.ndarray, disparity: np.ndarray, holes: np.ndarray, order: np.ndarray,
                    neighbours: list[Neighbour]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The hole pixels a neighbour shows: (ys, xs, colours (N, 3) float32, disparities (N,)) of the found ones."""
    height, width = holes.shape
    runs = _far_sides(holes, order)
    if not runs.run.size or not neighbours:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3), np.float32), np.zeros(0, np.float32)
    scale = width / neighbours[0].flow_to.shape[1]
    ys, far_d, step = runs.row[runs.run], runs.far_d[runs.run], (runs.near_d - runs.far_d)[runs.run]
    q = runs.xs + far_d  # the hidden background point's left-view column
    occluder = disparity[ys, np.clip(np.rint(q).astype(np.int64), 0, width - 1)]
    cols, surface = _flow_points(runs, disparity, scale)
    found = np.zeros(ys.size, dtype=bool)
    colour = np.zeros((ys.size, 3), np.float32)
    found_d = np.zeros(ys.size, np.float32)
    total = np.zeros(ys.size, np.float32)
    open_runs = np.arange(runs.row.size)
    for nb in neighbours:
        motion = np.full((runs.row.size, 2), np.nan, np.float32)
        motion[open_runs], consistent = _motion(nb, left, _subset(runs, open_runs), cols[open_runs],
                                                surface[open_runs], scale)
        motion[open_runs[~consistent]] = np.nan
        todo = np.flatnonzero(np.isfinite(motion[runs.run, 0]))
        v = motion[runs.run[todo]]
        px, py = q[todo] + v[:, 0], ys[todo] + v[:, 1]
        inside = (px >= 0) & (px <= width - 1) & (py >= 0) & (py <= height - 1)
        d_s = _footprint_disparity(nb.disparity, px, py)
        farther = d_s < occluder[todo] - np.maximum(0.5, DEPTH_MARGIN * step[todo])
        not_nearer = d_s <= far_d[todo] + np.maximum(1.0, FAR_TOLERANCE * step[todo])
        ok = inside & farther & not_nearer
        hit = todo[ok]
        weight = np.float32(1.0 / abs(nb.offset))
        colour[hit] += weight * _bilinear(nb.left, px[ok], py[ok])
        found_d[hit] += weight * d_s[ok]
        total[hit] += weight
        found[hit] = True
    colour[found] /= total[found, None]
    found_d[found] /= total[found]
    return ys[found], runs.xs[found], colour[found], found_d[found]


def temporal_fill(left: np.ndarray, disparity: np.ndarray, neighbours: list[Neighbour]
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The right view of ``left`` for ``disparity``, its holes filled from ``neighbours`` first, then by the fast fill.

    Returns ``(right, holes, found)``: the (H, W, 3) uint8 view, the (H, W) bool mask the warp left empty and the
    (H, W) bool mask of the hole pixels a neighbouring frame filled.
    """
    if left.dtype != np.uint8:
        raise ValueError(f"the temporal fill takes uint8 views, got {left.dtype}")
    warped, holes, order = forward_warp(left, disparity, return_depth_order=True, check_finite=False)
    ys, xs, colours, found_d = find_background(left, disparity, holes, order, neighbours)
    image = warped.copy()
    image[ys, xs] = np.clip(np.rint(colours), 0, 255).astype(np.uint8)
    order = order.astype(np.float32, copy=True)
    order[ys, xs] = found_d
    found = np.zeros(holes.shape, dtype=bool)
    found[ys, xs] = True
    right = fast_fill(image, holes & ~found, order, left=left, disparity=disparity)
    return right, holes, found
