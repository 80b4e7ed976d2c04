"""The ``fast`` hole fill as batched torch operations: a port of :func:`mono2stereo_conv.synthesis.fill.fast_fill`.

Same algorithm, same parameters and the same arithmetic in the same order and precision as the numpy fill (float32
where numpy computes in float32, float64 where numpy promotes to it; MPS, which has no float64, uses float32 there),
so that on the CPU the result equals the numpy fill (bit for bit on the test scenes and the 1080p frame of
``benchmarks/bench_warp.py``; ``tests/test_torch_path.py`` allows one grey level) and on a GPU it is within one level
of it. The batch is handled as one stack of B·H rows: hole runs
never cross a row, and the vertical smoothing is kept inside each frame.

Stages, as in the numpy fill: far pixels leaking through cracks added to the holes -> hole runs -> occluder (a
layered left neighbour looked past), far side and crack/disocclusion ramp weight per run -> one colour per far-side
run (median over ``window`` left-view columns beyond the silhouette, read from ``left`` at exact source columns when
given; with ``disparity`` too, past the occluder's silhouette) -> blend of both sides for the crack share ->
``edge_erosion`` rim -> vertical smoothing.
The layered pixels are found with one ``cummax`` over whole rows (the numpy fill reads only the columns within the
disparity range before each run; a maximum is exact, so both give the same pixels).

Only the last resort of the numpy fill, ``cv2.inpaint`` (Telea) on pixels no row can fill (a row that is all hole),
has no torch version: those frames' bounding boxes go to the CPU and back, which happens only when a whole row of
the warped view is empty (a disparity larger than the frame).

Port boundary: :func:`fast_fill_batch` is the one function the torch path calls; a re-port of a changed numpy fill
replaces this module and keeps that signature.
"""

from __future__ import annotations

import cv2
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
    JOIN_PX,
    LAYERED_PX,
    LEAK_PX,
    SURFACE_RAMP_PX,
    check_options,
)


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


def _crack_leaks(holes: torch.Tensor, depth: torch.Tensor, same_surface_px: float) -> torch.Tensor:
    """(R, W) bool: far pixels let through a crack of a steep near surface (``synthesis.fill._crack_leaks``)."""
    rows_n, width = holes.shape
    device = holes.device
    valid = ~holes
    passed = torch.zeros((rows_n, width), dtype=torch.bool, device=device)
    for k in range(1, LEAK_PX + 1):
        passed[:, k:] |= (depth[:, :-k] - depth[:, k:] > max(k + LAYERED_PX, JOIN_PX)) & valid[:, :-k]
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
    d_left, d_right = depth[ys, left], depth[ys, right]
    leak = (has_left & has_right & (right - left - 1 <= LEAK_PX)
            & ((d_left - d_right).abs() <= same_surface_px + SURFACE_RAMP_PX / 2)
            & (depth[ys, xs] < torch.minimum(d_left, d_right) - JOIN_PX))
    leaks[ys[leak], xs[leak]] = True
    return leaks


def _layered(holes: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """(R, W) bool: valid pixels whose source column lies left of the running maximum (``synthesis.fill._layered``)."""
    width = holes.shape[1]
    cols = torch.arange(width, dtype=torch.float32, device=holes.device)[None, :]
    source = torch.where(holes, torch.full_like(depth, float("-inf")), cols + depth)
    before = torch.full_like(source, float("-inf"))
    before[:, 1:] = torch.cummax(source, dim=1).values[:, :-1]
    return ~holes & (source < before - LAYERED_PX)


def _classify_runs(holes: torch.Tensor, depth: torch.Tensor, same_surface_px: float) -> dict[str, torch.Tensor]:
    """Per hole run of (R, W) rows: row, start, end, both sides' columns, far side, ramp weight and occluder
    (see ``synthesis.fill._classify_runs``)."""
    width = holes.shape[1]
    rows, start, end = _hole_runs(holes)
    left_col, right_col = start - 1, end
    have_left, have_right = left_col >= 0, right_col < width
    left_safe, right_safe = left_col.clamp(0, width - 1), right_col.clamp(0, width - 1)
    depth_left, depth_right = depth[rows, left_safe], depth[rows, right_safe]
    both = have_left & have_right
    cols = torch.arange(width, device=holes.device)[None, :].expand(holes.shape[0], -1)
    layered = _layered(holes, depth)
    solid = torch.where(~holes & ~layered, cols, torch.full_like(cols, -1))
    solid_left = torch.cummax(solid, dim=1).values[rows, left_safe]
    occluder = solid_left.clamp(0, width - 1)
    look_past = both & layered[rows, left_safe] & (solid_left >= 0) & (depth[rows, occluder] > depth_right)
    occluder = torch.where(look_past, occluder, left_safe)
    depth_left = torch.where(look_past, depth[rows, occluder], depth_left)
    ramp = (((depth_left - depth_right).abs() - same_surface_px) / SURFACE_RAMP_PX + 0.5).clamp(0.0, 1.0)
    one_side = (have_left | have_right).to(torch.float32)
    far_weight = torch.where(both, ramp, one_side)
    take_left = (have_left & ~have_right) | (both & (depth_left < depth_right))
    take_right = (have_right & ~have_left) | (both & (depth_right <= depth_left))
    far_col = torch.where(take_left, left_safe, torch.where(take_right, right_safe, torch.full_like(left_safe, -1)))
    step = torch.where(take_left, -1, 1)
    return {"rows": rows, "start": start, "end": end, "left": left_safe, "right": right_safe, "both": both,
            "far_col": far_col, "step": step, "far_weight": far_weight, "occluder": occluder}


def _median_known(values: torch.Tensor, known: torch.Tensor) -> torch.Tensor:
    """(N, window, 3) values, (N, window) mask with at least one True per row -> (N, 3) median of the known values
    (the mean of the two middle ones for an even count, as ``np.nanmedian``)."""
    filled = torch.where(known[..., None], values, torch.full_like(values, float("inf")))
    ordered = filled.sort(dim=1).values
    count = known.sum(dim=1, keepdim=True)  # (N, 1)
    low = ((count - 1) // 2)[..., None].expand(-1, 1, 3)
    high = (count // 2)[..., None].expand(-1, 1, 3)
    return ((ordered.gather(1, low) + ordered.gather(1, high)) / 2.0)[:, 0]


def _far_side_colours(image: torch.Tensor, holes: torch.Tensor, depth: torch.Tensor, rows: torch.Tensor,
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
    sample_depth = depth[y, safe]
    joined = torch.ones_like(inside)
    joined[:, 1:] = (sample_depth[:, 1:] - sample_depth[:, :-1]).abs() <= JOIN_PX
    ok = (inside & ~holes[y, safe] & joined).to(torch.int32).cumprod(dim=1).bool()  # logical_and.accumulate
    source = safe.to(wide) + sample_depth.to(wide)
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


def _colours_behind(left: torch.Tensor, disparity: torch.Tensor, depth: torch.Tensor, rows: torch.Tensor,
                    occluder: torch.Tensor, margin: int, window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 3) float32 colour and (N,) bool ``found`` per disocclusion run: the median of the left view's background
    just past its occluder's silhouette (see ``synthesis.fill._colours_behind``)."""
    width = left.shape[1]
    device = left.device
    y = rows[:, None]
    d_occ = depth[rows, occluder]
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
    left, right = runs["left"][r], runs["right"][r]
    u = ((xs - left).to(wide) / (right - left).to(torch.float32).to(wide))[:, None]
    linear = image[ys, left].to(wide) * (1.0 - u) + image[ys, right].to(wide) * u
    return (colours.to(wide) + linear * (1.0 - pixel_weight).to(wide)).to(torch.float32)


def _erosion_rim(image: torch.Tensor, holes: torch.Tensor, runs: dict[str, torch.Tensor], run_colour: torch.Tensor,
                 erosion: int) -> tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]]:
    """Background pixels beside each disocclusion (``erosion`` deep, stopping at a hole or the border) and their
    colours: the run's colour in the share of its ramp weight."""
    width = holes.shape[1]
    weight = runs["far_weight"]
    eroded = torch.nonzero(runs["both"] & (weight > 0)).squeeze(1)
    extra_y, extra_x, extra_c = [], [], []
    for k in range(erosion):
        col = runs["far_col"][eroded] + runs["step"][eroded] * k
        row = runs["rows"][eroded]
        keep = (col >= 0) & (col < width)
        keep &= ~holes[row, col.clamp(0, width - 1)]
        eroded, col, row = eroded[keep], col[keep], row[keep]
        w = weight[eroded][:, None]
        extra_y.append(row)
        extra_x.append(col)
        extra_c.append(run_colour[eroded] * w + image[row, col].to(torch.float32) * (1.0 - w))
    return extra_y, extra_x, extra_c


def _fill_runs(image: torch.Tensor, holes: torch.Tensor, depth: torch.Tensor, left: torch.Tensor | None,
               disparity: torch.Tensor | None, margin: int, window: int, erosion: int, same_surface_px: float
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Row-wise fill of every hole run of (R, W) rows. Returns per filled pixel ``ys``, ``xs``, ``colours`` (K, 3)
    float32, and the rows and columns of the hole pixels no row could fill (see ``synthesis.fill._fill_runs``)."""
    runs = _classify_runs(holes, depth, same_surface_px)
    run_of, xs = _run_pixels(runs["start"], runs["end"])
    ys = runs["rows"][run_of]
    weight = runs["far_weight"]
    far = weight > 0
    run_colour = torch.zeros((len(weight), 3), dtype=torch.float32, device=image.device)
    if bool(far.any()):
        run_colour[far] = _far_side_colours(image, holes, depth, runs["rows"][far], runs["far_col"][far],
                                            runs["step"][far], margin, window, left)
    if disparity is not None:  # a disocclusion behind a nearer left side: the background past its silhouette
        rows, occluder = runs["rows"], runs["occluder"]
        behind = torch.nonzero(far & runs["both"] & (depth[rows, occluder] > depth[rows, runs["right"]])).squeeze(1)
        if len(behind):
            colour, found = _colours_behind(left, disparity, depth, rows[behind], occluder[behind], margin, window)
            run_colour[behind[found]] = colour[found]
    pixel_weight = weight[run_of][:, None]
    colours = run_colour[run_of] * pixel_weight
    blend = runs["both"][run_of] & (pixel_weight[:, 0] < 1)
    if bool(blend.any()):
        colours[blend] = _blend_sides(image, runs, run_of[blend], ys[blend], xs[blend], pixel_weight[blend],
                                      colours[blend])
    filled = far[run_of] | runs["both"][run_of]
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


def _round_u8(values: torch.Tensor) -> torch.Tensor:
    return values.round().clamp_(0, 255).to(torch.uint8)


def _vertical_smooth(result: torch.Tensor, fy: torch.Tensor, fx: torch.Tensor, height: int, window: int) -> None:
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
    result[fy, fx] = _round_u8(total / count[:, None])


def _inpaint_rest(result: torch.Tensor, ys: torch.Tensor, xs: torch.Tensor, height: int, radius: int) -> None:
    """``cv2.inpaint`` (Telea) on the bounding box of the pixels no row could fill, frame by frame, on the CPU."""
    frames = ys // height
    for frame in torch.unique(frames).tolist():
        sel = frames == frame
        ry, rx = (ys[sel] - frame * height).cpu().numpy(), xs[sel].cpu().numpy()
        pad = radius + 2
        y0, y1 = max(int(ry.min()) - pad, 0), min(int(ry.max()) + pad + 1, height)
        x0, x1 = max(int(rx.min()) - pad, 0), min(int(rx.max()) + pad + 1, result.shape[1])
        view = result[frame * height + y0: frame * height + y1, x0:x1]
        mask = np.zeros(view.shape[:2], dtype=np.uint8)
        mask[ry - y0, rx - x0] = 255
        crop = np.ascontiguousarray(view.cpu().numpy())
        view.copy_(torch.from_numpy(cv2.inpaint(crop, mask, radius, cv2.INPAINT_TELEA)))


def _check_inputs(warped: torch.Tensor, holes: torch.Tensor, depth_order: torch.Tensor,
                  left: torch.Tensor | None) -> None:
    if not isinstance(warped, torch.Tensor) or warped.ndim != 4 or warped.shape[-1] != 3 \
            or warped.dtype != torch.uint8:
        raise ValueError(f"warped must be a (B, H, W, 3) uint8 tensor, got {getattr(warped, 'shape', None)} "
                         f"{getattr(warped, 'dtype', None)}")
    if not isinstance(holes, torch.Tensor) or holes.shape != warped.shape[:3] or holes.dtype != torch.bool:
        raise ValueError(f"holes must be a (B, H, W) bool tensor matching warped, got "
                         f"{getattr(holes, 'shape', None)} {getattr(holes, 'dtype', None)}")
    if not isinstance(depth_order, torch.Tensor) or depth_order.shape != warped.shape[:3] \
            or not depth_order.is_floating_point():
        raise ValueError(f"depth_order must be a (B, H, W) float tensor matching warped, got "
                         f"{getattr(depth_order, 'shape', None)} {getattr(depth_order, 'dtype', None)}")
    if left is not None and (not isinstance(left, torch.Tensor) or left.shape != warped.shape
                             or left.dtype != torch.uint8):
        raise ValueError(f"left must be the (B, H, W, 3) uint8 views the warp was made from, matching warped "
                         f"{tuple(warped.shape)}, got {getattr(left, 'shape', None)} {getattr(left, 'dtype', None)}")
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
        warped: (B, H, W, 3) uint8 warped views (values at holes are ignored).
        holes: (B, H, W) bool, True where the warp left the pixel empty.
        depth_order: (B, H, W) float warped disparity (larger = nearer) from the warp's z-buffer.
        left: the (B, H, W, 3) uint8 views the warp was made from (optional); given, the background colours are
            read from them at the exact source columns, as ``fast_fill(..., left=left)``.
        disparity: the (B, H, W) float disparity of ``left`` the warp was given (optional; needs ``left``), as
            ``fast_fill(..., disparity=disparity)``.
        The other arguments as in ``fast_fill``. All tensors on one device.

    Returns:
        (B, H, W, 3) uint8 filled views on the input's device.
    """
    _check_inputs(warped, holes, depth_order, left)
    _check_disparity(disparity, warped, left)
    check_options(background_margin, window, edge_erosion, vertical_smooth)
    batch, height, width, _ = warped.shape
    image = warped.reshape(batch * height, width, 3)
    mask = holes.reshape(batch * height, width)
    depth = depth_order.reshape(batch * height, width).to(torch.float32)
    source = None if left is None else left.reshape(batch * height, width, 3)
    surface = None if disparity is None else disparity.reshape(batch * height, width).to(torch.float32)
    result = image.clone()
    mask = mask | _crack_leaks(mask, depth, same_surface_px)
    if not bool(mask.any()):
        return result.view_as(warped)
    fy, fx, colours, rest_y, rest_x = _fill_runs(image, mask, depth, source, surface, background_margin, window,
                                                 edge_erosion, same_surface_px)
    if edge_erosion > 0 and len(fy):
        keep = _last_of_duplicates(fy, fx, (batch * height, width))
        fy, fx, colours = fy[keep], fx[keep], colours[keep]
    result[fy, fx] = _round_u8(colours)
    if vertical_smooth > 1 and len(fy):
        _vertical_smooth(result, fy, fx, height, vertical_smooth)
    if len(rest_y):
        _inpaint_rest(result, rest_y, rest_x, height, inpaint_radius)
    return result.view_as(warped)
