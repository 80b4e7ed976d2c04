"""Depth-ordered, sub-pixel forward warp of the left view into the right view.

Convention: the input frame is the LEFT view. A scene point at left column x appears at x - d in the right
view; larger d = nearer (d may be negative behind a convergence plane). ``left[y, x] ≈ right[y, x - d]``
(Middlebury). Pixel centres sit at integer coordinates; pixel x covers the continuous interval [x - 0.5, x + 0.5).

Method (one code path, torch, numpy inputs are wrapped without copy):

* Each row of the left view is a piecewise-linear surface: two neighbouring pixels x, x+1 whose disparities
  differ by at most ``edge_threshold`` pixels are joined by a segment that lands on [x - d(x), x + 1 - d(x+1))
  in the right view. Every right-view pixel centre inside it takes the linearly interpolated colour and
  disparity. This is exact inverse warping of the piecewise-linear surface: no cracks however a slanted surface
  is stretched, and sub-pixel shifts interpolate instead of rounding.
* Where neighbours are not joined (a depth edge), the pixel keeps its own footprint [x - 0.5, x + 0.5) shifted
  by its own disparity, with constant colour, so that silhouettes land at sub-pixel accurate positions and the
  stretch between foreground and background stays empty: a disocclusion hole.
* Candidates for the same right-view pixel are resolved with an explicit z-buffer: the larger (interpolated)
  disparity wins. At a fixed right-view column t the disparity of a candidate is s - t, with s its continuous
  left-view column, so the buffer keeps the largest s (float32 ``scatter_reduce(amax)``: exact, deterministic,
  identical on CPU and GPU) and the winning pixel and its interpolation weight are decoded from s.

Soft depth edges (a ramp of pixels each stepping more than ``edge_threshold`` from both neighbours, typical of a
depth map resized from the model's resolution) are first snapped to the nearer plateau, so that they do not land
as isolated "flying pixels" inside the disocclusion (:func:`snap_depth_edges`).

The hole mask marks right-view pixels that no left pixel reaches: disocclusions (right of foreground edges when
d > 0) and the border the shift uncovers.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from . import warp_kernel

USE_CPU_KERNEL = True  # numba row kernel on the CPU (False: the torch code everywhere, e.g. to compare)
# Neighbours whose disparities differ by more than this (px) are not joined. Above 1 px so that a slanted surface
# stepping 1 px per pixel (common in integer or quantised depth) stays joined when the depth grows by a few percent
# from frame to frame instead of cracking open; a step this small is not a disocclusion worth a hole.
DEFAULT_EDGE_THRESHOLD = 1.5
CPU_BLOCK_PIXELS = 1 << 18  # CPU warps blocks of rows of about this many pixels (memory-bound ops stay in cache)
DEFAULT_SNAP_RADIUS = 4  # soft depth edges are snapped to the nearer plateau within this many pixels
_INTEGER = {np.dtype(np.uint8): (torch.uint8, 255), torch.uint8: (torch.uint8, 255),
            np.dtype(np.uint16): (torch.uint16, 65535)}


def _as_tensors(image, disparity, check_finite: bool = True
                ) -> tuple[torch.Tensor, torch.Tensor, bool, bool, torch.dtype | np.dtype]:
    """Validate and convert inputs to batched tensors: image (B,H,W,C) uint8 or (numpy) uint16 (kept) or float32,
    disparity (B,H,W) float32. Numpy inputs are wrapped without a copy when they are contiguous."""
    is_numpy = isinstance(image, np.ndarray)
    if is_numpy != isinstance(disparity, np.ndarray):
        raise ValueError("image and disparity must both be numpy arrays or both be torch tensors")
    if not is_numpy and not (isinstance(image, torch.Tensor) and isinstance(disparity, torch.Tensor)):
        raise ValueError(f"image must be a numpy array or torch tensor, got {type(image).__name__}")
    if image.ndim not in (3, 4) or image.shape[-1] not in (1, 3, 4):
        raise ValueError(f"image must be (H, W, C) or (B, H, W, C) with C in 1/3/4, got shape {tuple(image.shape)}")
    batched = image.ndim == 4
    expected = tuple(image.shape[:-1])
    if tuple(disparity.shape) != expected:
        raise ValueError(f"disparity must have shape {expected} to match image {tuple(image.shape)}, "
                         f"got {tuple(disparity.shape)}")
    in_dtype = image.dtype
    if is_numpy:
        if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
            raise ValueError(f"image must be uint8, uint16 or float, got {image.dtype}")
        if not np.issubdtype(disparity.dtype, np.floating):
            raise ValueError(f"disparity must be a float array (pixels), got {disparity.dtype}")
        img_t = torch.from_numpy(np.ascontiguousarray(image))
        disp_t = torch.from_numpy(np.ascontiguousarray(disparity, dtype=np.float32))
    else:
        if image.dtype not in (torch.uint8, torch.float16, torch.bfloat16, torch.float32, torch.float64):
            raise ValueError(f"image must be uint8 or float, got {image.dtype}")
        if not disparity.is_floating_point():
            raise ValueError(f"disparity must be a float tensor (pixels), got {disparity.dtype}")
        if image.device != disparity.device:
            raise ValueError(f"image ({image.device}) and disparity ({disparity.device}) must be on the same device")
        img_t, disp_t = image, disparity.to(torch.float32)
    if check_finite and not bool(torch.isfinite(disp_t).all()):
        raise ValueError("disparity must be finite everywhere; replace invalid values (e.g. +inf) before warping")
    if img_t.dtype not in (torch.uint8, torch.uint16):
        img_t = img_t.to(torch.float32)
    if not batched:
        img_t, disp_t = img_t.unsqueeze(0), disp_t.unsqueeze(0)
    return img_t.contiguous(), disp_t.contiguous(), is_numpy, batched, in_dtype


def snap_depth_edges(disparity: torch.Tensor, edge_threshold: float, radius: int) -> torch.Tensor:
    """Snap the pixels of soft depth edges (ramps) to the nearer plateau: foreground or background.

    A depth map predicted at a lower resolution and resized bilinearly turns a depth edge into a ramp of pixels
    whose disparities step by more than ``edge_threshold`` from both neighbours. Warped, each such pixel lands alone
    inside the disocclusion ("flying pixels", a hatched halo). Every pixel whose links to BOTH row neighbours are
    depth edges takes the row-wise minimum or maximum disparity within ``radius`` pixels, whichever is closer.
    Sharp edges (plateau pixels on both sides), smooth and slanted surfaces (joined links) are unchanged.

    Args:
        disparity: (B, H, W) float32.
        edge_threshold: the warp's join threshold in pixels.
        radius: half width of the min/max window; 0 returns the input.
    """
    if radius <= 0 or disparity.shape[-1] < 3:
        return disparity
    step = disparity[..., 1:] - disparity[..., :-1]
    edge = step.abs() > edge_threshold
    ramp = torch.zeros_like(disparity, dtype=torch.bool)
    ramp[..., 1:-1] = edge[..., :-1] & edge[..., 1:]
    if not bool(ramp.any()):
        return disparity
    rows = disparity.reshape(-1, 1, disparity.shape[-1])
    size = 2 * radius + 1
    local_max = torch.nn.functional.max_pool1d(rows, size, stride=1, padding=radius).view_as(disparity)
    local_min = -torch.nn.functional.max_pool1d(-rows, size, stride=1, padding=radius).view_as(disparity)
    snapped = torch.where(local_max - disparity <= disparity - local_min, local_max, local_min)
    return torch.where(ramp, snapped, disparity)


def warp_core(image: torch.Tensor, disparity: torch.Tensor, edge_threshold: float
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Warp (B,H,W,C) by (B,H,W) float32. Returns warped (B,H,W,C) float32, holes (B,H,W), warped disparity.

    Z-buffer key: for a candidate at right-view column t coming from continuous left-view column s, the
    disparity there is s - t, so at a fixed t "larger disparity wins" is "larger s wins". The buffer keeps the
    maximum s (float32 ``scatter_reduce(amax)``, exact and deterministic) and the winner is decoded from it:
    x = floor(s) is the left pixel; if x is joined to x + 1 the candidate was its segment with weight s - x,
    otherwise it was a half footprint of pixel round(s) (the two cases exclude each other).
    """
    batch, height, width, channels = image.shape
    device = image.device
    n_pixels = batch * height * width
    cols = torch.arange(width, device=device, dtype=torch.float32)
    target_x = cols - disparity  # where each left pixel centre lands in the right view

    # joined[x]: pixel x and x+1 are one surface (the last column is never joined).
    disp_next = torch.cat([disparity[..., 1:], disparity[..., -1:]], dim=-1)
    joined = (disp_next - disparity).abs() <= edge_threshold
    joined[..., -1] = False
    joined_left = torch.cat([torch.zeros_like(joined[..., :1]), joined[..., :-1]], dim=-1)
    seg_end = target_x + 1.0 - (disp_next - disparity)  # = target_x of x + 1
    inv_len = 1.0 / (seg_end - target_x).clamp_min(1e-6)
    row_base = (torch.arange(batch * height, device=device, dtype=torch.int64) * width).view(batch, height, 1)
    zbuf = torch.full((n_pixels,), -math.inf, dtype=torch.float32, device=device)
    source_col = cols.view(1, 1, width)

    def splat(t: torch.Tensor, valid: torch.Tensor, source: torch.Tensor) -> None:
        valid &= (t >= 0) & (t <= width - 1)
        target = (row_base + t.clamp_(0, width - 1).to(torch.int64)).view(-1)
        zbuf.scatter_reduce_(0, target, source.masked_fill_(~valid, -math.inf).view(-1), reduce="amax",
                             include_self=True)

    # Joined segments [x', x'_next): every integer centre t inside gets source column s = x + u.
    n_steps = math.ceil(1.0 + edge_threshold)  # integers a segment of length <= 1 + threshold can hold
    first_t = torch.ceil(target_x)
    for step in range(n_steps):
        t = first_t + step
        u = (t - target_x) * inv_len
        splat(t, joined & (t < seg_end), source_col + u.clamp_(0.0, 0.9995))
    # Unjoined sides keep the pixel's own half footprint: [x' - 0.5, x') on the left, [x', x' + 0.5) on the right;
    # the source column is s = t + d (within [x - 0.5, x + 0.5)).
    low = torch.where(joined_left, target_x, target_x - 0.5)
    high = torch.where(joined, target_x, target_x + 0.5)
    t = torch.ceil(low)
    splat(t, t < high, (t + disparity).clamp_(source_col - 0.5, source_col + 0.4995))

    holes = zbuf == -math.inf
    best = zbuf.masked_fill_(holes, 0.0).view(batch, height, width)
    floor_col = best.floor()
    base_col = floor_col.clamp(0, width - 1)
    base_index = (row_base + base_col.to(torch.int64)).view(-1)
    # s in [-0.5, 0) is the left half footprint of pixel 0, never a segment
    is_segment = joined.view(-1).index_select(0, base_index) & (floor_col.view(-1) >= 0)
    round_col = (best + 0.5).floor_().clamp_(0, width - 1)
    src_col = torch.where(is_segment.view(batch, height, width), base_col, round_col)
    src = (row_base + src_col.to(torch.int64)).view(-1)
    u = torch.where(is_segment, (best.view(-1) - base_col.view(-1)).clamp_(0.0, 1.0), torch.zeros_like(best.view(-1)))
    src_next = src + is_segment.to(torch.int64)  # a joined pixel is never in the last column
    flat_img = image.reshape(-1, channels)
    c0 = flat_img.index_select(0, src).to(torch.float32)
    c1 = flat_img.index_select(0, src_next).to(torch.float32)
    warped = torch.lerp(c0, c1, u.unsqueeze(1))
    warped.masked_fill_(holes.unsqueeze(1), 0.0)
    warped_disp = (best - source_col).view(-1)  # d = s - t at the winner
    warped_disp.masked_fill_(holes, 0.0)
    return (warped.view(batch, height, width, channels), holes.view(batch, height, width),
            warped_disp.view(batch, height, width))


def _warp_rows(image: torch.Tensor, disparity: torch.Tensor, edge_threshold: float, uint8_output: bool = False
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rows are independent: on CPU warp blocks of about CPU_BLOCK_PIXELS pixels (cache-sized), else all at once."""
    batch, height, width, channels = image.shape
    if image.device.type == "cpu" and warp_kernel.AVAILABLE and USE_CPU_KERNEL:
        # the compiled row kernel computes the same as warp_core, bit for bit, at a third of its CPU cost
        img_np = image.reshape(batch * height, width, channels).numpy()
        if img_np.dtype not in (np.uint8, np.uint16):
            img_np = np.ascontiguousarray(img_np, dtype=np.float32)
        out, holes, out_disp = warp_kernel.warp_rows(img_np, disparity.reshape(batch * height, width).numpy(),
                                                     edge_threshold, uint8_output=uint8_output)
        return (torch.from_numpy(out).view(batch, height, width, channels),
                torch.from_numpy(holes).view(batch, height, width),
                torch.from_numpy(out_disp).view(batch, height, width))
    if image.dtype == torch.uint16:  # torch's uint16 has few CPU ops: the torch code interpolates in float32
        image = image.to(torch.float32)
    if image.device.type != "cpu" or batch * height * width <= 2 * CPU_BLOCK_PIXELS:
        return warp_core(image, disparity, edge_threshold)
    rows_per_block = max(1, CPU_BLOCK_PIXELS // width)
    flat_image = image.reshape(1, batch * height, width, channels)
    flat_disparity = disparity.reshape(1, batch * height, width)
    parts = [warp_core(flat_image[:, start:start + rows_per_block], flat_disparity[:, start:start + rows_per_block],
                        edge_threshold) for start in range(0, batch * height, rows_per_block)]
    return tuple(torch.cat([part[index] for part in parts], dim=1).view(
        (batch, height, width, channels) if index == 0 else (batch, height, width)) for index in range(3))


def forward_warp(image, disparity, *, return_depth_order: bool = False,
                 edge_threshold: float = DEFAULT_EDGE_THRESHOLD, snap_radius: int = DEFAULT_SNAP_RADIUS,
                 check_finite: bool = True):
    """Forward-warp the left view into the right view with an explicit z-buffer.

    Args:
        image: left view, (H, W, C) or (B, H, W, C), uint8 or float, numpy array or torch tensor (any device);
            also uint16 (0..65535, high bit depth) as a numpy array.
        disparity: (H, W) or (B, H, W) float pixel disparity of the left view, finite, same type/device as image.
            Convention: left[y, x] lands at right[y, x - d]; larger d = nearer and wins collisions.
        return_depth_order: also return the disparity of the surface that won each right-view pixel (the
            z-buffer, 0 at holes); :func:`fast_fill` uses it to tell background from foreground.
        edge_threshold: neighbours whose disparities differ by more than this many pixels are treated as a
            depth edge (not joined), which leaves the disocclusion between them empty.
        snap_radius: soft depth edges (ramps from a resized depth map) are snapped to the nearer plateau within
            this many pixels before warping (:func:`snap_depth_edges`); 0 warps the disparity as given.
        check_finite: verify that the disparity is finite (skip only when the caller already did).

    Returns:
        ``(warped, holes)`` or ``(warped, holes, warped_disparity)`` in the input's type, device and batch
        layout. ``warped`` has the image's dtype (uint8 and uint16 rounded half to even) with 0 at holes; ``holes`` is bool, True where
        no left pixel landed (disocclusions and the uncovered border); ``warped_disparity`` is float32.

    Raises:
        ValueError: on wrong shapes, dtypes, mixed numpy/torch inputs or non-finite disparity.
    """
    if not edge_threshold > 0:
        raise ValueError(f"edge_threshold must be > 0 pixels, got {edge_threshold}")
    if not 0 <= snap_radius <= 32:
        raise ValueError(f"snap_radius must be in [0, 32] pixels, got {snap_radius}")
    img_t, disp_t, is_numpy, batched, in_dtype = _as_tensors(image, disparity, check_finite)
    with torch.no_grad():
        disp_t = snap_depth_edges(disp_t, float(edge_threshold), int(snap_radius))
        warped, holes, warped_disp = _warp_rows(img_t, disp_t, float(edge_threshold), uint8_output=True)
    integer = _INTEGER.get(in_dtype)  # (torch dtype, largest value) of an integer image
    if integer is not None and warped.dtype != integer[0]:
        warped = warped.round_().clamp_(0, integer[1]).to(integer[0])
    elif not is_numpy:
        warped = warped.to(in_dtype)
    if not batched:
        warped, holes, warped_disp = warped[0], holes[0], warped_disp[0]
    if is_numpy:
        warped = warped.numpy()
        if integer is None:
            warped = warped.astype(in_dtype, copy=False)
        holes, warped_disp = holes.numpy(), warped_disp.numpy()
    if return_depth_order:
        return warped, holes, warped_disp
    return warped, holes
