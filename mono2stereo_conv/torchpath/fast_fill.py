"""The ``fast`` hole fill, the reference implementation (torch, CPU and any device): background-aware filling of
forward-warped views, a batch at a time. :mod:`mono2stereo_conv.synthesis.fill` is its CPU copy for speed (numpy),
proved equal pixel for pixel by ``tests/test_fill_copy.py``: change the fill here and copy the change there.

The holes a forward warp leaves are disocclusions: background that the nearer surface hid in the left view.
So a hole must take its colour from the FAR side of the row, never from the foreground beside it. The fill is
built to stay put when the depth changes a little from frame to frame (``benchmarks/bench_steadiness.py``):
every choice is either stable (which side is farther) or a continuous function of the geometry.

0. Far pixels that the warp let through a 1-3 px crack of a steep near surface (specks on a leaf seen almost
   edge-on) are filled as holes (``_crack_leaks``).
1. The holes are cut into horizontal runs; each run's neighbours are the valid pixels just left and right of it,
   except that a *layered* left neighbour (a pixel whose source column lies left of one already placed before
   it: a surface a nearer one was carried past, which comes and goes as the depth changes) is looked past to the
   surface that hides the hole's background (``_classify_runs``).
2. The side whose warped disparity is smaller (farther) wins; when both sides lie on the same surface (a crack,
   not a disocclusion) the two are blended linearly. Between the two the run mixes both colours with a weight
   that ramps with the sides' disparity difference over ``SURFACE_RAMP_PX`` around ``same_surface_px``, so the
   colour does not flip when the difference crosses a threshold from one frame to the next.
3. A far-side run takes ONE colour: the median of the background at ``window`` left-view columns just beyond the
   silhouette, from ``background_margin`` columns on (which skips the anti-aliased silhouette pixel). The
   columns are counted in the LEFT view from the silhouette pixel, whose column the warp encodes exactly
   (source column = right column + warped disparity), and read from the left view itself when it is given
   (else by linear interpolation between the warped samples of that surface). So the colour does not depend
   on where the warp's pixel grid happens to cut the background (a copy of the edge pixel does: it moves by up
   to half a pixel of texture when the depth changes), a row-constant colour does not move when the hole shifts
   sideways, and a median ignores a thin structure beside the silhouette instead of copying it into the hole.
   Given the left view's disparity too, a disocclusion behind a nearer left side reads the background the left
   view shows just past that occluder's silhouette (``_colours_behind``): the surface the hole really hides,
   even in the frames where a nearer surface on the right covers all of it in the warped view.
4. ``edge_erosion`` background pixels bordering a disocclusion are given the run's colour too (in the share of
   the ramp's weight): the silhouette pixel is a mix of foreground and background, and left alone it draws a
   dark (or light) seam along the fill.
5. Filled pixels are smoothed vertically over ``vertical_smooth`` rows (hole pixels only, normalised), which
   breaks the row-to-row streaks of per-row colours.
6. What no row can fill (a row that is all hole) goes to ``cv2.inpaint`` (Telea) on its bounding box only.

Views are uint8 or uint16 RGB (high bit depth: 0..65535); the fill keeps the dtype and rounds to it. Float64
where the copy's numpy promotes to it (MPS, which has no float64: float32). A batch is one stack of B·H rows: hole
runs never cross a row and the vertical smoothing stays inside each frame. The layered pixels are found with one
``cummax`` over whole rows. Step 6 (``cv2.inpaint``) is the copy's :func:`~..synthesis.fill.inpaint_remainder`, on
the CPU, for the frames that need it (a whole row of the warped view empty).
"""

from __future__ import annotations

import numpy as np
import torch

from ..synthesis.fill import (
    DEFAULT_BACKGROUND_MARGIN,
    DEFAULT_EDGE_EROSION,
    DEFAULT_INPAINT_RADIUS,
    DEFAULT_SAME_SURFACE_PX,
    DEFAULT_VERTICAL_SMOOTH,
    DEFAULT_WINDOW,
    BEHIND_SEARCH_PX,
    HoleRuns,
    JOIN_PX,
    LAYERED_PX,
    LEAK_PX,
    SURFACE_RAMP_PX,
    check_options,
    inpaint_remainder,
)

_MAX_VALUE = {torch.uint8: 255, torch.uint16: 65535}  # the view dtypes and their largest value
_NUMPY_DTYPE = {torch.uint8: np.uint8, torch.uint16: np.uint16}


def _wide(device: torch.device) -> torch.dtype:
    """float64 where numpy promotes to it (int64 with float32); MPS has no float64."""
    return torch.float32 if device.type == "mps" else torch.float64


def _hole_runs(holes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Horizontal runs of a (R, W) mask: (row, start column, end column exclusive) per run, row-major order."""
    rows_n, width = holes.shape
    padded = torch.zeros((rows_n, width + 2), dtype=torch.bool, device=holes.device)
    padded[:, 1:-1] = holes
    changes = torch.nonzero((padded[:, 1:] != padded[:, :-1]).reshape(-1)).squeeze(1)
    rows, cols = changes // (width + 1), changes % (width + 1)
    return rows[0::2], cols[0::2], cols[1::2]


def _crack_leaks(holes: torch.Tensor, warped_disparity: torch.Tensor, same_surface_px: float) -> torch.Tensor:
    """(R, W) bool: far pixels let through a crack of a steep near surface (``synthesis.fill._crack_leaks``)."""
    rows_n, width = holes.shape
    device = holes.device
    valid = ~holes
    passed = torch.zeros((rows_n, width), dtype=torch.bool, device=device)
    for k in range(1, LEAK_PX + 1):
        step = max(k + LAYERED_PX, JOIN_PX)
        passed[:, k:] |= (warped_disparity[:, :-k] - warped_disparity[:, k:] > step) & valid[:, :-k]
    passed &= valid
    ys, xs = torch.nonzero(passed, as_tuple=True)
    leaks = torch.zeros((rows_n, width), dtype=torch.bool, device=device)
    if not len(ys):
        return leaks
    offsets = torch.arange(1, LEAK_PX + 2, device=device)[None, :]
    sides = []
    for sign in (-1, 1):
        cols = xs[:, None] + sign * offsets
        safe = cols.clamp(0, width - 1)
        solid = (cols >= 0) & (cols < width) & valid[ys[:, None], safe] & ~passed[ys[:, None], safe]
        first = solid.to(torch.int32).argmax(dim=1, keepdim=True)
        sides.append((solid.any(dim=1), safe.gather(1, first)[:, 0]))
    (has_left, left), (has_right, right) = sides
    d_left, d_right = warped_disparity[ys, left], warped_disparity[ys, right]
    leak = (has_left & has_right & (right - left - 1 <= LEAK_PX)
            & ((d_left - d_right).abs() <= same_surface_px + SURFACE_RAMP_PX / 2)
            & (warped_disparity[ys, xs] < torch.minimum(d_left, d_right) - JOIN_PX))
    leaks[ys[leak], xs[leak]] = True
    return leaks


def _layered(holes: torch.Tensor, warped_disparity: torch.Tensor) -> torch.Tensor:
    """(R, W) bool: valid pixels whose source column lies left of the running maximum (``synthesis.fill._layered``)."""
    width = holes.shape[1]
    cols = torch.arange(width, dtype=torch.float32, device=holes.device)[None, :]
    source = torch.where(holes, torch.full_like(warped_disparity, float("-inf")), cols + warped_disparity)
    before = torch.full_like(source, float("-inf"))
    before[:, 1:] = torch.cummax(source, dim=1).values[:, :-1]
    return ~holes & (source < before - LAYERED_PX)


def _classify_runs(holes: torch.Tensor, warped_disparity: torch.Tensor,
                   same_surface_px: float) -> HoleRuns:
    """Per hole run of (R, W) rows: row, start, end, both sides' columns, far side, ramp weight and occluder
    (see ``synthesis.fill._classify_runs``)."""
    width = holes.shape[1]
    rows, start, end = _hole_runs(holes)
    left_col, right_col = start - 1, end
    have_left, have_right = left_col >= 0, right_col < width
    left_safe, right_safe = left_col.clamp(0, width - 1), right_col.clamp(0, width - 1)
    left_disparity, right_disparity = warped_disparity[rows, left_safe], warped_disparity[rows, right_safe]
    both = have_left & have_right
    cols = torch.arange(width, device=holes.device)[None, :].expand(holes.shape[0], -1)
    layered = _layered(holes, warped_disparity)
    solid = torch.where(~holes & ~layered, cols, torch.full_like(cols, -1))
    solid_left = torch.cummax(solid, dim=1).values[rows, left_safe]
    occluder = solid_left.clamp(0, width - 1)
    look_past = (both & layered[rows, left_safe] & (solid_left >= 0)
                 & (warped_disparity[rows, occluder] > right_disparity))
    occluder = torch.where(look_past, occluder, left_safe)
    left_disparity = torch.where(look_past, warped_disparity[rows, occluder], left_disparity)
    ramp = (((left_disparity - right_disparity).abs() - same_surface_px) / SURFACE_RAMP_PX + 0.5).clamp(0.0, 1.0)
    one_side = (have_left | have_right).to(torch.float32)
    far_weight = torch.where(both, ramp, one_side)
    take_left = (have_left & ~have_right) | (both & (left_disparity < right_disparity))
    take_right = (have_right & ~have_left) | (both & (right_disparity <= left_disparity))
    far_col = torch.where(take_left, left_safe, torch.where(take_right, right_safe, torch.full_like(left_safe, -1)))
    step = torch.where(take_left, -1, 1)
    return HoleRuns(rows=rows, start=start, end=end, left=left_safe, right=right_safe, both=both, far_col=far_col,
                    step=step, far_weight=far_weight, occluder=occluder)


def _median_known(values: torch.Tensor, known: torch.Tensor) -> torch.Tensor:
    """(N, window, 3) values, (N, window) mask with at least one True per row -> (N, 3) median of the known values
    (the mean of the two middle ones for an even count, as ``np.nanmedian``)."""
    filled = torch.where(known[..., None], values, torch.full_like(values, float("inf")))
    ordered = filled.sort(dim=1).values
    count = known.sum(dim=1, keepdim=True)  # (N, 1)
    low = ((count - 1) // 2)[..., None].expand(-1, 1, 3)
    high = (count // 2)[..., None].expand(-1, 1, 3)
    return ((ordered.gather(1, low) + ordered.gather(1, high)) / 2.0)[:, 0]


def _far_side_colours(image: torch.Tensor, holes: torch.Tensor, warped_disparity: torch.Tensor, rows: torch.Tensor,
                      far_col: torch.Tensor, step: torch.Tensor, margin: int, window: int,
                      left: torch.Tensor | None) -> torch.Tensor:
    """(N, 3) float32 colour per run: the median of the far surface at left-view columns margin .. margin +
    window - 1 beyond its silhouette pixel (see ``synthesis.fill._far_side_colours``)."""
    width = holes.shape[1]
    device = holes.device
    wide = _wide(device)
    n_samples = margin + window + 2
    cols = far_col[:, None] + step[:, None] * torch.arange(n_samples, device=device)[None, :]
    inside = (cols >= 0) & (cols < width)
    safe = cols.clamp(0, width - 1)
    y = rows[:, None]
    sample_disparity = warped_disparity[y, safe]
    joined = torch.ones_like(inside)
    joined[:, 1:] = (sample_disparity[:, 1:] - sample_disparity[:, :-1]).abs() <= JOIN_PX
    ok = (inside & ~holes[y, safe] & joined).to(torch.int32).cumprod(dim=1).bool()  # logical_and.accumulate
    source = safe.to(wide) + sample_disparity.to(wide)
    silhouette = torch.floor(source[:, :1] + 0.5)
    distance = (source - silhouette) * step[:, None].to(wide)
    colours = image[y, safe].to(torch.float32)  # (N, n_samples, 3)
    targets = margin + torch.arange(window, dtype=torch.float32, device=device)
    targets_wide = targets.to(wide)[None, :]
    known = torch.zeros((len(rows), window), dtype=torch.bool, device=device)
    values = torch.zeros((len(rows), window, 3), dtype=wide, device=device)
    for j in range(n_samples - 1):  # a handful of sample pairs, each a tensor op over all runs
        lo, hi = distance[:, j:j + 1], distance[:, j + 1:j + 2]
        bracket = ok[:, j + 1:j + 2] & (lo <= targets_wide) & (hi >= targets_wide)
        known |= bracket
        if left is None:
            weight = ((targets_wide - lo) / (hi - lo).clamp_min(1e-6)).clamp(0.0, 1.0)[..., None]
            between = colours[:, j:j + 1].to(wide) * (1.0 - weight) + colours[:, j + 1:j + 2].to(wide) * weight
            values = torch.where(bracket[..., None], between, values)
    if left is not None:
        columns = (silhouette + step[:, None].to(wide) * targets_wide).clamp(0, width - 1).to(torch.int64)
        values = left[y, columns].to(torch.float32)
    result = colours[:, 0].clone()
    some = known.any(dim=1)
    if bool(some.any()):
        result[some] = _median_known(values[some], known[some]).to(torch.float32)
    return result


def _colours_behind(left: torch.Tensor, disparity: torch.Tensor, warped_disparity: torch.Tensor, rows: torch.Tensor,
                    occluder: torch.Tensor, margin: int, window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 3) float32 colour and (N,) bool ``found`` per disocclusion run: the median of the left view's background
    just past its occluder's silhouette (see ``synthesis.fill._colours_behind``)."""
    width = left.shape[1]
    device = left.device
    y = rows[:, None]
    d_occ = warped_disparity[rows, occluder]
    wide = _wide(device)
    first = torch.floor(occluder.to(wide) + d_occ.to(wide)).to(torch.int64)[:, None]
    candidates = first + torch.arange(1, BEHIND_SEARCH_PX + 1, device=device)[None, :]
    here = disparity[y, candidates.clamp(0, width - 1)]
    after = disparity[y, (candidates + 1).clamp(0, width - 1)]
    plateau = ((candidates >= 0) & (candidates < width) & (here <= d_occ[:, None] - JOIN_PX)
               & ((after - here).abs() <= JOIN_PX))
    found = plateau.any(dim=1)
    base = candidates.gather(1, plateau.to(torch.int32).argmax(dim=1, keepdim=True))  # the first plateau column
    cols = base + torch.arange(margin + window, device=device)[None, :]
    safe = cols.clamp(0, width - 1)
    surface = disparity[y, safe]
    joined = torch.ones(cols.shape, dtype=torch.bool, device=device)
    joined[:, 1:] = (surface[:, 1:] - surface[:, :-1]).abs() <= JOIN_PX
    use = ((cols < width) & joined).to(torch.int32).cumprod(dim=1).bool()  # logical_and.accumulate
    use[:, :margin] = False
    use[~use.any(dim=1), 0] = True
    return _median_known(left[y, safe].to(torch.float32), use), found


def _run_pixels(start: torch.Tensor, end: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per hole pixel (row-major order): the index of its run and its column."""
    lengths = end - start
    device = start.device
    run_of = torch.repeat_interleave(torch.arange(len(lengths), device=device), lengths)
    total = int(lengths.sum())
    offset = torch.arange(total, device=device) - torch.repeat_interleave(torch.cumsum(lengths, 0) - lengths, lengths)
    return run_of, start[run_of] + offset


def _blend_sides(image: torch.Tensor, runs: dict[str, torch.Tensor], r: torch.Tensor, ys: torch.Tensor,
                 xs: torch.Tensor, pixel_weight: torch.Tensor, colours: torch.Tensor) -> torch.Tensor:
    """``colours`` (float32) plus the linear blend of both sides for the share (1 - weight) the far side leaves,
    computed in float64 and rounded to float32 once, as numpy's ``+=`` does."""
    wide = _wide(image.device)
    left, right = runs.left[r], runs.right[r]
    u = ((xs - left).to(wide) / (right - left).to(torch.float32).to(wide))[:, None]
    linear = image[ys, left].to(wide) * (1.0 - u) + image[ys, right].to(wide) * u
    return (colours.to(wide) + linear * (1.0 - pixel_weight).to(wide)).to(torch.float32)


def _erosion_rim(image: torch.Tensor, holes: torch.Tensor, runs: dict[str, torch.Tensor], run_colour: torch.Tensor,
                 erosion: int) -> tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]]:
    """Background pixels beside each disocclusion (``erosion`` deep, stopping at a hole or the border) and their
    colours: the run's colour in the share of its ramp weight."""
    width = holes.shape[1]
    weight = runs.far_weight
    eroded = torch.nonzero(runs.both & (weight > 0)).squeeze(1)
    extra_y, extra_x, extra_c = [], [], []
    for k in range(erosion):
        col = runs.far_col[eroded] + runs.step[eroded] * k
        row = runs.rows[eroded]
        keep = (col >= 0) & (col < width)
        keep &= ~holes[row, col.clamp(0, width - 1)]
        eroded, col, row = eroded[keep], col[keep], row[keep]
        w = weight[eroded][:, None]
        extra_y.append(row)
        extra_x.append(col)
        extra_c.append(run_colour[eroded] * w + image[row, col].to(torch.float32) * (1.0 - w))
    return extra_y, extra_x, extra_c


def _fill_runs(image: torch.Tensor, holes: torch.Tensor, warped_disparity: torch.Tensor, left: torch.Tensor | None,
               disparity: torch.Tensor | None, margin: int, window: int, erosion: int, same_surface_px: float
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Row-wise fill of every hole run of (R, W) rows. Returns per filled pixel ``ys``, ``xs``, ``colours`` (K, 3)
    float32, and the rows and columns of the hole pixels no row could fill (see ``synthesis.fill._fill_runs``)."""
    runs = _classify_runs(holes, warped_disparity, same_surface_px)
    run_of, xs = _run_pixels(runs.start, runs.end)
    ys = runs.rows[run_of]
    weight = runs.far_weight
    far = weight > 0
    run_colour = torch.zeros((len(weight), 3), dtype=torch.float32, device=image.device)
    if bool(far.any()):
        run_colour[far] = _far_side_colours(image, holes, warped_disparity, runs.rows[far], runs.far_col[far],
                                            runs.step[far], margin, window, left)
    if disparity is not None:  # a disocclusion behind a nearer left side: the background past its silhouette
        rows, occluder = runs.rows, runs.occluder
        behind = torch.nonzero(far & runs.both
                               & (warped_disparity[rows, occluder] > warped_disparity[rows, runs.right])).squeeze(1)
        if len(behind):
            colour, found = _colours_behind(left, disparity, warped_disparity, rows[behind], occluder[behind],
                                            margin, window)
            run_colour[behind[found]] = colour[found]
    pixel_weight = weight[run_of][:, None]
    colours = run_colour[run_of] * pixel_weight
    blend = runs.both[run_of] & (pixel_weight[:, 0] < 1)
    if bool(blend.any()):
        colours[blend] = _blend_sides(image, runs, run_of[blend], ys[blend], xs[blend], pixel_weight[blend],
                                      colours[blend])
    filled = far[run_of] | runs.both[run_of]
    extra_y, extra_x, extra_c = _erosion_rim(image, holes, runs, run_colour, erosion)
    ys_all = torch.cat([ys[filled], *extra_y])
    xs_all = torch.cat([xs[filled], *extra_x])
    colours_all = torch.cat([colours[filled], *extra_c])
    return ys_all, xs_all, colours_all, ys[~filled], xs[~filled]


def _last_of_duplicates(ys: torch.Tensor, xs: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    """Bool mask keeping, of the entries that name the same pixel, only the last (numpy's fancy assignment keeps
    the last value; torch's is unspecified for repeated indices). A rim pixel may border two disocclusions."""
    flat = ys * shape[1] + xs
    order = torch.arange(len(flat), device=flat.device)
    last = torch.full((shape[0] * shape[1],), -1, dtype=torch.int64, device=flat.device)
    last.scatter_reduce_(0, flat, order, reduce="amax")
    return last[flat] == order


def _to_dtype(values: torch.Tensor, like: torch.Tensor, maximum: int) -> torch.Tensor:
    """Float colours rounded (half to even) and clamped to [0, maximum], in the dtype of the buffer ``like``."""
    return values.round().clamp_(0, maximum).to(like.dtype)


def _vertical_smooth(result: torch.Tensor, fy: torch.Tensor, fx: torch.Tensor, height: int, window: int,
                     maximum: int) -> None:
    """Average each filled pixel with the filled pixels within ``window // 2`` rows of it in its own frame."""
    rows_n, width = result.shape[:2]
    done = torch.zeros((rows_n, width), dtype=torch.bool, device=result.device)
    done[fy, fx] = True
    row = fy % height
    base = fy - row
    total = torch.zeros((len(fy), 3), dtype=torch.float32, device=result.device)
    count = torch.zeros(len(fy), dtype=torch.float32, device=result.device)
    for shift in range(-(window // 2), window // 2 + 1):
        shifted = row + shift
        inside = (shifted >= 0) & (shifted < height)
        y = base + shifted.clamp(0, height - 1)
        weight = (done[y, fx] & inside).to(torch.float32)
        total += result[y, fx].to(torch.float32) * weight[:, None]
        count += weight
    result[fy, fx] = _to_dtype(total / count[:, None], result, maximum)


def _inpaint_rest(result: torch.Tensor, ys: torch.Tensor, xs: torch.Tensor, height: int, radius: int,
                  dtype: np.dtype) -> None:
    """The numpy fill's ``cv2.inpaint`` (Telea) step, frame by frame on the CPU, for the pixels no row could fill."""
    frames = ys // height
    for frame in torch.unique(frames).tolist():
        sel = frames == frame
        rows = slice(frame * height, (frame + 1) * height)
        picture = result[rows].cpu().numpy().astype(dtype)
        inpaint_remainder(picture, np.stack([(ys[sel] - frame * height).cpu().numpy(), xs[sel].cpu().numpy()]), radius)
        result[rows] = torch.from_numpy(picture).to(result.device, result.dtype)


def _check_inputs(warped: torch.Tensor, holes: torch.Tensor, depth_order: torch.Tensor,
                  left: torch.Tensor | None) -> None:
    if not isinstance(warped, torch.Tensor) or warped.ndim != 4 or warped.shape[-1] != 3 \
            or warped.dtype not in _MAX_VALUE:
        raise ValueError(f"warped must be a (B, H, W, 3) uint8 or uint16 tensor, got {getattr(warped, 'shape', None)} "
                         f"{getattr(warped, 'dtype', None)}")
    if not isinstance(holes, torch.Tensor) or holes.shape != warped.shape[:3] or holes.dtype != torch.bool:
        raise ValueError(f"holes must be a (B, H, W) bool tensor matching warped, got "
                         f"{getattr(holes, 'shape', None)} {getattr(holes, 'dtype', None)}")
    if not isinstance(depth_order, torch.Tensor) or depth_order.shape != warped.shape[:3] \
            or not depth_order.is_floating_point():
        raise ValueError(f"depth_order must be a (B, H, W) float tensor matching warped, got "
                         f"{getattr(depth_order, 'shape', None)} {getattr(depth_order, 'dtype', None)}")
    if left is not None and (not isinstance(left, torch.Tensor) or left.shape != warped.shape
                             or left.dtype != warped.dtype):
        raise ValueError(f"left must be the (B, H, W, 3) views the warp was made from, matching warped "
                         f"{tuple(warped.shape)} {warped.dtype}, got {getattr(left, 'shape', None)} {getattr(left, 'dtype', None)}")
    for name, tensor in (("holes", holes), ("depth_order", depth_order), ("left", left)):
        if tensor is not None and tensor.device != warped.device:
            raise ValueError(f"{name} is on {tensor.device}, warped on {warped.device}: they must share a device")


def _check_disparity(disparity: torch.Tensor | None, warped: torch.Tensor, left: torch.Tensor | None) -> None:
    if disparity is None:
        return
    if left is None or not isinstance(disparity, torch.Tensor) or disparity.shape != warped.shape[:3] \
            or not disparity.is_floating_point() or disparity.device != warped.device:
        raise ValueError(f"disparity must be the (B, H, W) float disparity of left (which must be given too) on "
                         f"{warped.device}, matching warped, got {getattr(disparity, 'shape', None)} "
                         f"{getattr(disparity, 'dtype', None)} {getattr(disparity, 'device', None)}"
                         f"{' without left' if left is None else ''}")


def fast_fill_batch(warped: torch.Tensor, holes: torch.Tensor, depth_order: torch.Tensor,
                    left: torch.Tensor | None = None, *, disparity: torch.Tensor | None = None,
                    background_margin: int = DEFAULT_BACKGROUND_MARGIN,
                    window: int = DEFAULT_WINDOW, edge_erosion: int = DEFAULT_EDGE_EROSION,
                    vertical_smooth: int = DEFAULT_VERTICAL_SMOOTH, same_surface_px: float = DEFAULT_SAME_SURFACE_PX,
                    inpaint_radius: int = DEFAULT_INPAINT_RADIUS) -> torch.Tensor:
    """Fill the holes of a batch of warped views with background colour (see ``synthesis.fill.fast_fill``).

    Args:
        warped: (B, H, W, 3) uint8 or uint16 warped views (values at holes are ignored).
        holes: (B, H, W) bool, True where the warp left the pixel empty.
        depth_order: (B, H, W) float warped disparity (larger = nearer) from the warp's z-buffer.
        left: the (B, H, W, 3) views the warp was made from (optional); given, the background colours are
            read from them at the exact source columns, as ``fast_fill(..., left=left)``.
        disparity: the (B, H, W) float disparity of ``left`` the warp was given (optional; needs ``left``), as
            ``fast_fill(..., disparity=disparity)``.
        The other arguments as in ``fast_fill``. All tensors on one device.

    Returns:
        (B, H, W, 3) filled views of ``warped``'s dtype, on its device.
    """
    _check_inputs(warped, holes, depth_order, left)
    _check_disparity(disparity, warped, left)
    check_options(background_margin, window, edge_erosion, vertical_smooth)
    batch, height, width, _ = warped.shape
    image = warped.reshape(batch * height, width, 3)
    mask = holes.reshape(batch * height, width)
    warped_disparity = depth_order.reshape(batch * height, width).to(torch.float32)
    source = None if left is None else left.reshape(batch * height, width, 3)
    surface = None if disparity is None else disparity.reshape(batch * height, width).to(torch.float32)
    maximum = _MAX_VALUE[warped.dtype]
    result = image.clone() if warped.dtype == torch.uint8 else image.to(torch.int32)  # uint16 has no index_put
    mask = mask | _crack_leaks(mask, warped_disparity, same_surface_px)
    if not bool(mask.any()):
        return image.clone().view_as(warped)
    fy, fx, colours, rest_y, rest_x = _fill_runs(image, mask, warped_disparity, source, surface, background_margin, window,
                                                 edge_erosion, same_surface_px)
    if edge_erosion > 0 and len(fy):
        keep = _last_of_duplicates(fy, fx, (batch * height, width))
        fy, fx, colours = fy[keep], fx[keep], colours[keep]
    result[fy, fx] = _to_dtype(colours, result, maximum)
    if vertical_smooth > 1 and len(fy):
        _vertical_smooth(result, fy, fx, height, vertical_smooth, maximum)
    if len(rest_y):
        _inpaint_rest(result, rest_y, rest_x, height, inpaint_radius, np.dtype(_NUMPY_DTYPE[warped.dtype]))
    return result.to(warped.dtype).view_as(warped)
