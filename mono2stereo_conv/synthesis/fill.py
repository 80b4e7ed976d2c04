"""The ``fast`` hole fill on the CPU (numpy + OpenCV): a COPY, kept for speed, of the reference
:mod:`mono2stereo_conv.torchpath.fast_fill` (the algorithm is described there).

Why a copy: on the CPU the torch reference takes more CPU time than this copy on the 1080p frames of
``benchmarks/bench_warp.py`` (one thread: +57 % on the synthetic frame, +9 % on Middlebury motorcycle; about twice
with torch's default threads), mostly in torch's advanced indexing of small tensors. The layered test here reads
only the columns within the frame's disparity range before each run, where the reference runs one ``cummax``
over whole rows (a maximum is exact, so both find the same pixels).

Proof of equality: ``tests/test_fill_copy.py`` asserts every output pixel equal to the reference (synthetic scenes,
real pictures, Middlebury motorcycle, uint8 and uint16, every optional input and option set). A change to the fill
is made in the reference and copied here in the same commit; the test fails until both agree. Shared by both: the
constants, the per-run record :class:`HoleRuns`, :func:`check_options` and the last ``cv2.inpaint`` step
(:func:`inpaint_remainder`).

Views are uint8 or uint16 RGB (high bit depth: 0..65535); the fill keeps the dtype and rounds to it. The cost grows
with the hole area, not the frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

DEFAULT_BACKGROUND_MARGIN = 1
DEFAULT_WINDOW = 5
DEFAULT_EDGE_EROSION = 2
DEFAULT_VERTICAL_SMOOTH = 15
DEFAULT_SAME_SURFACE_PX = 3.0
DEFAULT_INPAINT_RADIUS = 3
SURFACE_RAMP_PX = 4.0  # width of the crack -> disocclusion ramp around same_surface_px
JOIN_PX = 2.0  # neighbouring warped pixels whose disparities differ by at most this are one surface
LAYERED_PX = 0.5  # a warped pixel whose source column is this far left of the row's running maximum is layered
BEHIND_SEARCH_PX = 4  # the background plateau behind an occluder is looked for this many columns past its silhouette
LEAK_PX = 3  # the widest crack of a steep surface through which far pixels that the warp let through are hidden
_MAX_VALUE = {np.dtype(np.uint8): 255, np.dtype(np.uint16): 65535}  # the view dtypes and their largest value


def _check_inputs(warped: np.ndarray, holes: np.ndarray, depth_order: np.ndarray) -> None:
    if (not isinstance(warped, np.ndarray) or warped.ndim != 3 or warped.shape[2] != 3
            or warped.dtype not in _MAX_VALUE):
        raise ValueError(f"warped must be a (H, W, 3) uint8 or uint16 numpy array, got {type(warped).__name__} "
                         f"{getattr(warped, 'shape', None)} {getattr(warped, 'dtype', None)}")
    if not isinstance(holes, np.ndarray) or holes.shape != warped.shape[:2] or holes.dtype != np.bool_:
        raise ValueError(f"holes must be a (H, W) bool numpy array matching warped {warped.shape[:2]}, got "
                         f"{getattr(holes, 'shape', None)} {getattr(holes, 'dtype', None)}")
    if (not isinstance(depth_order, np.ndarray) or depth_order.shape != warped.shape[:2]
            or not np.issubdtype(depth_order.dtype, np.floating)):
        raise ValueError(f"depth_order must be a (H, W) float array matching warped {warped.shape[:2]} (the warped "
                         f"disparity from forward_warp(..., return_depth_order=True)), got "
                         f"{getattr(depth_order, 'shape', None)} {getattr(depth_order, 'dtype', None)}")


def check_options(background_margin: int, window: int, edge_erosion: int, vertical_smooth: int) -> None:
    """The fill's option ranges (shared with the torch port); ValueError naming the option."""
    for name, value in (("background_margin", background_margin), ("edge_erosion", edge_erosion)):
        if not 0 <= value <= 8:
            raise ValueError(f"{name} must be in [0, 8] pixels, got {value}")
    if not 1 <= window <= 32:
        raise ValueError(f"window must be in [1, 32] columns, got {window}")
    if vertical_smooth < 1 or vertical_smooth % 2 == 0:
        raise ValueError(f"vertical_smooth must be a positive odd number of rows, got {vertical_smooth}")


def _hole_runs(holes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal runs of hole pixels: (row, start column, end column exclusive) per run, row-major order."""
    height, width = holes.shape
    padded = np.zeros((height, width + 2), dtype=bool)
    padded[:, 1:-1] = holes
    changes = np.flatnonzero(padded[:, 1:] != padded[:, :-1])  # flat indices into (height, width + 1)
    rows, cols = np.divmod(changes, width + 1)
    return rows[0::2], cols[0::2], cols[1::2]


def _crack_leaks(holes: np.ndarray, warped_disparity: np.ndarray, same_surface_px: float) -> np.ndarray:
    """(H, W) bool: far pixels the warp let through a crack of a steep near surface, to be filled as holes.

    A surface whose disparity steps by more than the warp's join threshold between neighbours (a leaf seen almost
    edge-on) is warped with 1-3 px cracks, and pixels of a far surface that it was carried past can land in them:
    pale specks on the leaf, which come and go as the depth changes. A valid pixel p is such a leak when a valid
    pixel k <= ``LEAK_PX`` columns to its left has a disparity greater by more than k + ``LAYERED_PX`` (so its
    source column is greater: it passed over p) and by more than ``JOIN_PX``, and the nearest valid pixels on
    either side that are not themselves passed over, at most ``LEAK_PX`` + 1 columns apart, lie on one surface
    (disparities within ``same_surface_px + SURFACE_RAMP_PX / 2``) nearer than p by more than ``JOIN_PX``. A real
    slit in a near surface is kept (its background comes from between the two sides in the left view: not passed
    over), and so is a thin near object's background (its two sides are not one surface)."""
    height, width = holes.shape
    valid = ~holes
    passed = np.zeros((height, width), dtype=bool)
    for k in range(1, LEAK_PX + 1):
        step = np.float32(max(k + LAYERED_PX, JOIN_PX))
        passed[:, k:] |= (warped_disparity[:, :-k] - warped_disparity[:, k:] > step) & valid[:, :-k]
    passed &= valid
    ys, xs = np.nonzero(passed)
    leaks = np.zeros((height, width), dtype=bool)
    if not len(ys):
        return leaks
    offsets = np.arange(1, LEAK_PX + 2)[None, :]
    sides = []
    for sign in (-1, 1):  # the nearest valid pixel not passed over, to the left and to the right
        cols = xs[:, None] + sign * offsets
        safe = np.clip(cols, 0, width - 1)
        solid = (cols >= 0) & (cols < width) & valid[ys[:, None], safe] & ~passed[ys[:, None], safe]
        sides.append((solid.any(axis=1), safe[np.arange(len(xs)), np.argmax(solid, axis=1)]))
    (has_left, left), (has_right, right) = sides
    d_left, d_right = warped_disparity[ys, left], warped_disparity[ys, right]
    leak = (has_left & has_right & (right - left - 1 <= LEAK_PX)
            & (np.abs(d_left - d_right) <= same_surface_px + SURFACE_RAMP_PX / 2)
            & (warped_disparity[ys, xs] < np.minimum(d_left, d_right) - np.float32(JOIN_PX)))
    leaks[ys[leak], xs[leak]] = True
    return leaks


def _layered(holes: np.ndarray, warped_disparity: np.ndarray) -> np.ndarray:
    """(R, W) bool for the rows given: valid warped pixels whose left-view source column (column + warped
    disparity) lies more than ``LAYERED_PX`` left of the largest source column already placed to their left in
    the row. Such a pixel came from behind a surface that the warp carried past it, e.g. far background that a wide
    slanted leaf jumped over; it shows only because the z-buffer knows nothing of what hides it."""
    width = holes.shape[1]
    source = warped_disparity + np.arange(width, dtype=np.float32)[None, :]
    source[holes] = -np.inf
    before = np.full_like(source, -np.inf)
    before[:, 1:] = np.maximum.accumulate(source, axis=1)[:, :-1]
    return ~holes & (source < before - np.float32(LAYERED_PX))


def _layered_at(holes: np.ndarray, warped_disparity: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """:func:`_layered` at the pixels (rows, cols) only. A pixel x' can lie right of x in the left view only when
    x - x' < d' - d, so the columns within the frame's disparity range before each pixel are all that is read."""
    width = holes.shape[1]
    reach = min(int(np.ceil(float(warped_disparity.max()) - float(warped_disparity.min()))) + 1, width)
    before = cols[:, None] - np.arange(1, reach + 1)[None, :]
    safe = np.clip(before, 0, width - 1)
    y = rows[:, None]
    source = np.where(holes[y, safe] | (before < 0), -np.inf, safe.astype(np.float32) + warped_disparity[y, safe])
    own = cols.astype(np.float32) + warped_disparity[rows, cols]
    return ~holes[rows, cols] & (own < source.max(axis=1, initial=-np.inf) - np.float32(LAYERED_PX))


def _occluders(holes: np.ndarray, warped_disparity: np.ndarray, rows: np.ndarray, left: np.ndarray,
               right_disparity: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """Per run, the column of the surface that hides its background: the left neighbour or, for a ``candidate``
    (two-sided) run whose left neighbour is layered, the nearest non-layered valid pixel left of it when that one
    is nearer than the run's right side."""
    occluder = left.copy()
    check = np.flatnonzero(candidate)
    need = check[_layered_at(holes, warped_disparity, rows[check], left[check])]
    if len(need):  # few runs: the layered pixels of their rows only
        unique_rows, row_of = np.unique(rows[need], return_inverse=True)
        solid = ~holes[unique_rows] & ~_layered(holes[unique_rows], warped_disparity[unique_rows])
        cols = np.arange(holes.shape[1])[None, :]
        solid_left = np.maximum.accumulate(np.where(solid, cols, -1), axis=1)[row_of, left[need]]
        past = (solid_left >= 0) & (warped_disparity[rows[need], np.maximum(solid_left, 0)] > right_disparity[need])
        occluder[need[past]] = solid_left[past]
    return occluder


@dataclass(frozen=True)
class HoleRuns:
    """The hole runs of a frame, one entry per run in each array (numpy arrays here, torch tensors on the torch
    path): ``rows``, ``start``, ``end`` (exclusive), the columns of the ``left`` and ``right`` sides (clipped into
    the frame), ``both`` (a valid pixel on either side), the far side's edge column ``far_col`` (-1: neither side)
    and its direction ``step`` (-1 / +1 away from the hole), ``far_weight`` and ``occluder`` (see
    :func:`_classify_runs`)."""

    rows: Any
    start: Any
    end: Any
    left: Any
    right: Any
    both: Any
    far_col: Any
    step: Any
    far_weight: Any
    occluder: Any


def _classify_runs(holes: np.ndarray, warped_disparity: np.ndarray, same_surface_px: float) -> HoleRuns:
    """Per hole run: row, start, end (exclusive), the far side's edge column and direction (-1 / +1 away from the
    hole; column -1 when neither side qualifies), ``far_weight`` in [0, 1]: how much of the far-side colour the run
    takes instead of the blend of both sides (``both``: the run has a valid pixel on either side), and
    ``occluder``: the column of the left-side surface that hides the hole's background in the left view.

    The weight is a ramp in the two sides' disparity difference, 0 up to ``same_surface_px - SURFACE_RAMP_PX / 2``
    (one surface: a crack, blended) and 1 from ``same_surface_px + SURFACE_RAMP_PX / 2`` on (a disocclusion). A hard
    switch would flip the colour of a whole run when the difference crosses the threshold from one frame to the
    next; the ramp makes the colour continuous in the disparity. Single-sided runs (the border) take weight 1.

    A layered left neighbour (:func:`_layered`) is looked past: the occluder is then the nearest non-layered pixel
    to its left, when that one is nearer than the right side. A layered pixel is a surface that a nearer one was
    carried past; it appears and vanishes from one frame to the next as the depth changes, and taken as the run's
    side it changes the whole run's colour with it (to the far background, when it is farther than the right).
    The layered pixel itself is kept: a thin object in front really is seen through."""
    width = holes.shape[1]
    rows, start, end = _hole_runs(holes)
    left_col, right_col = start - 1, end
    have_left, have_right = left_col >= 0, right_col < width
    left_safe, right_safe = np.clip(left_col, 0, width - 1), np.clip(right_col, 0, width - 1)
    left_disparity, right_disparity = warped_disparity[rows, left_safe], warped_disparity[rows, right_safe]
    both = have_left & have_right
    occluder = _occluders(holes, warped_disparity, rows, left_safe, right_disparity, both)
    left_disparity = warped_disparity[rows, occluder]
    ramp = np.clip((np.abs(left_disparity - right_disparity) - same_surface_px) / SURFACE_RAMP_PX + 0.5, 0.0, 1.0)
    far_weight = np.where(both, ramp, np.where(have_left | have_right, 1.0, 0.0)).astype(np.float32)
    take_left = (have_left & ~have_right) | (both & (left_disparity < right_disparity))
    take_right = (have_right & ~have_left) | (both & (right_disparity <= left_disparity))
    return HoleRuns(rows=rows, start=start, end=end, left=left_safe, right=right_safe, both=both,
                    far_col=np.where(take_left, left_safe, np.where(take_right, right_safe, -1)),
                    step=np.where(take_left, -1, 1), far_weight=far_weight, occluder=occluder)


def _far_side_colours(image: np.ndarray, holes: np.ndarray, warped_disparity: np.ndarray, rows: np.ndarray,
                      far_col: np.ndarray, step: np.ndarray, margin: int, window: int,
                      left: np.ndarray | None) -> np.ndarray:
    """(N, 3) float32 colour per run: the median of the far surface at left-view columns margin .. margin +
    window - 1 beyond its silhouette pixel: the left view's own pixels when ``left`` is given, else read by
    interpolation between the warped samples.

    Warped pixel t of a surface shows left-view column s(t) = t + depth[t] (exact, the warp's z-buffer key). The
    edge pixel's s rounds to the silhouette pixel's column. Walking away from the hole while the surface goes on
    (valid pixels, disparity steps <= JOIN_PX), distances u = |s - silhouette| grow; a target distance is on the
    surface when two samples bracket it. Targets past the end of the surface are left out; a run with none keeps
    its edge pixel's colour. The warped samples are themselves interpolated at a sub-pixel phase that changes
    with the depth, so reading the left view's pixels at the exact columns is steadier.
    """
    width = holes.shape[1]
    n_samples = margin + window + 2
    cols = far_col[:, None] + step[:, None] * np.arange(n_samples)[None, :]
    inside = (cols >= 0) & (cols < width)
    safe = np.clip(cols, 0, width - 1)
    y = rows[:, None]
    sample_disparity = warped_disparity[y, safe]
    joined = np.ones_like(inside)
    joined[:, 1:] = np.abs(sample_disparity[:, 1:] - sample_disparity[:, :-1]) <= JOIN_PX
    ok = np.logical_and.accumulate(inside & ~holes[y, safe] & joined, axis=1)
    source = safe + sample_disparity
    silhouette = np.floor(source[:, :1] + 0.5)
    distance = (source - silhouette) * step[:, None]
    colours = image[y, safe].astype(np.float32)  # (N, n_samples, 3)
    targets = margin + np.arange(window, dtype=np.float32)
    known = np.zeros((len(rows), window), dtype=bool)
    values = np.zeros((len(rows), window, 3), dtype=np.float32)
    for j in range(n_samples - 1):
        lo, hi = distance[:, j:j + 1], distance[:, j + 1:j + 2]
        bracket = ok[:, j + 1:j + 2] & (lo <= targets[None, :]) & (hi >= targets[None, :])
        known |= bracket
        if left is None:
            weight = np.clip((targets[None, :] - lo) / np.maximum(hi - lo, 1e-6), 0.0, 1.0)[..., None]
            between = colours[:, j:j + 1] * (1.0 - weight) + colours[:, j + 1:j + 2] * weight
            values = np.where(bracket[..., None], between, values)
    if left is not None:
        columns = np.clip(silhouette + step[:, None] * targets[None, :], 0, width - 1).astype(np.int64)
        values = left[y, columns].astype(np.float32)
    result = colours[:, 0].copy()
    some = known.any(axis=1)
    if some.any():
        result[some] = np.nanmedian(np.where(known[some][..., None], values[some], np.nan), axis=1)
    return result


def _colours_behind(left: np.ndarray, disparity: np.ndarray, warped_disparity: np.ndarray, rows: np.ndarray,
                    occluder: np.ndarray, margin: int, window: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float32 colour and (N,) bool ``found`` per disocclusion run: the median of the left view's background
    just past its occluder's silhouette, on the surface that starts there.

    The occluder's pixel shows left-view column s = column + warped disparity, its silhouette. The hidden
    background is the surface the left view shows right of it: the first column within ``BEHIND_SEARCH_PX`` past
    s whose disparity is ``JOIN_PX`` below the occluder's and joined to the next column (a plateau, past any ramp
    of mixed edge pixels). From there ``margin`` columns are skipped and up to ``window`` read while the surface
    goes on (steps <= ``JOIN_PX``); a strip narrower than the margin gives its first column. Read here, the colour
    does not depend on how much of that surface survives the warp: a background strip between the occluder and a
    nearer surface still gives the hole its colour in the frames where the nearer surface covers it entirely.
    """
    width = left.shape[1]
    y = rows[:, None]
    d_occ = warped_disparity[rows, occluder]
    first = np.floor(occluder + d_occ.astype(np.float64)).astype(np.int64)[:, None]
    candidates = first + np.arange(1, BEHIND_SEARCH_PX + 1)[None, :]
    here = disparity[y, np.clip(candidates, 0, width - 1)]
    after = disparity[y, np.clip(candidates + 1, 0, width - 1)]
    plateau = ((candidates >= 0) & (candidates < width) & (here <= d_occ[:, None] - JOIN_PX)
               & (np.abs(after - here) <= JOIN_PX))
    found = plateau.any(axis=1)
    base = candidates[np.arange(len(rows)), np.argmax(plateau, axis=1)]
    cols = base[:, None] + np.arange(margin + window)[None, :]
    safe = np.clip(cols, 0, width - 1)
    surface = disparity[y, safe]
    joined = np.ones(cols.shape, dtype=bool)
    joined[:, 1:] = np.abs(surface[:, 1:] - surface[:, :-1]) <= JOIN_PX
    use = np.logical_and.accumulate((cols < width) & joined, axis=1)
    use[:, :margin] = False
    use[~use.any(axis=1), 0] = True
    values = np.where(use[..., None], left[y, safe].astype(np.float32), np.nan)
    return np.nanmedian(values, axis=1).astype(np.float32), found


def _run_pixels(start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per hole pixel (row-major order): the index of its run and its column."""
    lengths = end - start
    run_of = np.repeat(np.arange(len(lengths)), lengths)
    offset = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    return run_of, start[run_of] + offset


def _fill_runs(image: np.ndarray, holes: np.ndarray, warped_disparity: np.ndarray, left: np.ndarray | None,
               disparity: np.ndarray | None, margin: int, window: int, erosion: int,
               same_surface_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Row-wise fill of every hole run. Returns per filled pixel ``ys``, ``xs``, ``colours`` (K, 3) float32, and
    the (row, column) pairs of hole pixels no row could fill (stacked, (2, M))."""
    width = holes.shape[1]
    runs = _classify_runs(holes, warped_disparity, same_surface_px)
    run_of, xs = _run_pixels(runs.start, runs.end)
    ys = runs.rows[run_of]
    weight = runs.far_weight
    far = weight > 0
    run_colour = np.zeros((len(weight), 3), dtype=np.float32)
    if far.any():
        run_colour[far] = _far_side_colours(image, holes, warped_disparity, runs.rows[far], runs.far_col[far],
                                            runs.step[far], margin, window, left)
    if disparity is not None:  # a disocclusion behind a nearer left side: the background past its silhouette
        rows, occluder = runs.rows, runs.occluder
        behind = np.flatnonzero(far & runs.both
                                & (warped_disparity[rows, occluder] > warped_disparity[rows, runs.right]))
        if len(behind):
            colour, found = _colours_behind(left, disparity, warped_disparity, rows[behind], occluder[behind],
                                            margin, window)
            run_colour[behind[found]] = colour[found]
    pixel_weight = weight[run_of][:, None]
    colours = run_colour[run_of] * pixel_weight
    blend = runs.both[run_of] & (pixel_weight[:, 0] < 1)
    if blend.any():  # the linear blend of the two sides, for the share the far side does not take
        r = run_of[blend]
        left, right = runs.left[r], runs.right[r]
        u = ((xs[blend] - left) / (right - left).astype(np.float32))[:, None]
        linear = image[ys[blend], left] * (1.0 - u) + image[ys[blend], right] * u
        colours[blend] += linear * (1.0 - pixel_weight[blend])
    filled = (weight > 0)[run_of] | runs.both[run_of]
    extra_y, extra_x, extra_c = [], [], []
    eroded = np.flatnonzero(runs.both & far)
    for k in range(erosion):  # background pixels beside the disocclusion take the run's colour
        col = runs.far_col[eroded] + runs.step[eroded] * k
        row = runs.rows[eroded]
        keep = (col >= 0) & (col < width)
        keep[keep] &= ~holes[row[keep], col[keep]]
        eroded, col, row = eroded[keep], col[keep], row[keep]
        w = weight[eroded][:, None]
        extra_y.append(row), extra_x.append(col)
        extra_c.append(run_colour[eroded] * w + image[row, col].astype(np.float32) * (1.0 - w))
    ys_all = np.concatenate([ys[filled], *extra_y])
    xs_all = np.concatenate([xs[filled], *extra_x])
    colours_all = np.concatenate([colours[filled], *extra_c]) if extra_c else colours[filled]
    return ys_all, xs_all, colours_all, np.stack([ys[~filled], xs[~filled]])


def _smooth_vertically(result: np.ndarray, fy: np.ndarray, fx: np.ndarray, size: int) -> None:
    """Average each filled pixel with the filled pixels of the same column within size // 2 rows (in place)."""
    height, width = result.shape[:2]
    done = np.zeros((height, width), dtype=bool)
    done[fy, fx] = True
    total = np.zeros((len(fy), 3), dtype=np.float32)
    count = np.zeros(len(fy), dtype=np.float32)
    for shift in range(-(size // 2), size // 2 + 1):
        y = fy + shift
        inside = (y >= 0) & (y < height)
        y = np.clip(y, 0, height - 1)
        weight = (done[y, fx] & inside).astype(np.float32)
        total += result[y, fx] * weight[:, None]
        count += weight
    result[fy, fx] = _to_dtype(total / count[:, None], result.dtype)


def inpaint_remainder(result: np.ndarray, remainder: np.ndarray, radius: int) -> None:
    """``cv2.inpaint`` (Telea) of the (2, M) (rows, columns) of hole pixels no row could fill in the (H, W, 3)
    uint8 or uint16 picture ``result``, on their bounding box only (in place). The last step of both fills."""
    height, width = result.shape[:2]
    ry, rx = remainder
    mask_full = np.zeros((height, width), dtype=bool)
    mask_full[ry, rx] = True
    pad = radius + 2
    y0, y1 = max(int(ry.min()) - pad, 0), min(int(ry.max()) + pad + 1, height)
    x0, x1 = max(int(rx.min()) - pad, 0), min(int(rx.max()) + pad + 1, width)
    crop = np.ascontiguousarray(result[y0:y1, x0:x1])
    mask = mask_full[y0:y1, x0:x1].astype(np.uint8) * 255
    if crop.dtype == np.uint8:
        result[y0:y1, x0:x1] = cv2.inpaint(crop, mask, radius, cv2.INPAINT_TELEA)
    else:  # OpenCV inpaints 16-bit pictures one channel at a time
        for c in range(crop.shape[2]):
            result[y0:y1, x0:x1, c] = cv2.inpaint(np.ascontiguousarray(crop[..., c]), mask, radius,
                                                  cv2.INPAINT_TELEA)


def _to_dtype(values: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Float colours rounded (half to even) and clamped to the view dtype's range."""
    return np.clip(np.round(values), 0, _MAX_VALUE[np.dtype(dtype)]).astype(dtype)


def fast_fill(warped: np.ndarray, holes: np.ndarray, depth_order: np.ndarray, *, left: np.ndarray | None = None,
              disparity: np.ndarray | None = None, background_margin: int = DEFAULT_BACKGROUND_MARGIN,
              window: int = DEFAULT_WINDOW,
              edge_erosion: int = DEFAULT_EDGE_EROSION, vertical_smooth: int = DEFAULT_VERTICAL_SMOOTH,
              same_surface_px: float = DEFAULT_SAME_SURFACE_PX,
              inpaint_radius: int = DEFAULT_INPAINT_RADIUS) -> np.ndarray:
    """Fill the holes of a warped view with background colour.

    Args:
        warped: (H, W, 3) uint8 or uint16 RGB warped view (values at holes are ignored).
        holes: (H, W) bool, True where the warp left the pixel empty.
        depth_order: (H, W) float warped disparity (larger = nearer) from
            ``forward_warp(..., return_depth_order=True)``; values at holes are ignored.
        left: the (H, W, 3) view the warp was made from (optional; ``warped``'s dtype). Given, the background colours are
            read from its pixels at the exact source columns (steadier from frame to frame); without it they are
            interpolated between the warped samples.
        disparity: the (H, W) float pixel disparity of ``left`` that the warp was given (optional; needs ``left``).
            Given, a disocclusion behind a nearer surface takes the colour of the background the left view shows
            just past that surface's silhouette, however much of it the warp kept (steadier again).
        background_margin: the first background column read, counted in the left view from the silhouette pixel
            (0 reads the silhouette pixel itself, 1 skips it).
        window: how many background columns (from ``background_margin`` on) the run's median colour is taken over.
        edge_erosion: background pixels (0 to 8) beside a disocclusion that take the fill colour too (the mixed
            silhouette pixel; 0 keeps every valid pixel unchanged).
        vertical_smooth: odd window (rows) of the vertical smoothing of filled pixels; 1 turns it off.
        same_surface_px: two sides whose disparities differ by at most this are one surface (linear blend).
        inpaint_radius: radius of the ``cv2.inpaint`` (Telea) pass on pixels no row can fill.

    Returns:
        (H, W, 3) filled view of ``warped``'s dtype; pixels outside the holes are unchanged except the ``edge_erosion`` rim.
    """
    _check_inputs(warped, holes, depth_order)
    if left is not None and (not isinstance(left, np.ndarray) or left.shape != warped.shape
                             or left.dtype != warped.dtype):
        raise ValueError(f"left must be the (H, W, 3) view the warp was made from, matching warped "
                         f"{warped.shape} {warped.dtype}, got {getattr(left, 'shape', None)} {getattr(left, 'dtype', None)}")
    if disparity is not None and (left is None or not isinstance(disparity, np.ndarray)
                                  or disparity.shape != warped.shape[:2]
                                  or not np.issubdtype(disparity.dtype, np.floating)):
        raise ValueError(f"disparity must be the (H, W) float disparity of left (which must be given too), matching "
                         f"warped {warped.shape[:2]}, got {getattr(disparity, 'shape', None)} "
                         f"{getattr(disparity, 'dtype', None)}{' without left' if left is None else ''}")
    check_options(background_margin, window, edge_erosion, vertical_smooth)
    result = warped.copy()
    warped_disparity = depth_order.astype(np.float32, copy=False)
    holes = holes | _crack_leaks(holes, warped_disparity, same_surface_px)
    if not holes.any():
        return result
    surface = None if disparity is None else disparity.astype(np.float32, copy=False)
    fy, fx, colours, remainder = _fill_runs(warped, holes, warped_disparity, left, surface, background_margin, window,
                                            edge_erosion, same_surface_px)
    result[fy, fx] = _to_dtype(colours, result.dtype)
    if vertical_smooth > 1 and len(fy):
        _smooth_vertically(result, fy, fx, vertical_smooth)
    if remainder.shape[1]:
        inpaint_remainder(result, remainder, inpaint_radius)
    return result
