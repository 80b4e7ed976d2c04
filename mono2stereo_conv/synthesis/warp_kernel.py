"""Compiled CPU kernel of the forward warp (numba), one pass per row.

It computes exactly what :func:`mono2stereo_conv.synthesis.warp.warp_core` computes with torch tensor
operations - piecewise-linear row surfaces, the float32 source-column z-buffer (``amax``), the same winner
decoding - but in one loop over each row instead of a dozen full-frame tensor passes, so a 1080p frame costs
tens of milliseconds of one core instead of a few hundred. Every float32 operation is done in the same order
as in the torch code; the colour interpolation follows torch's two-sided ``lerp`` (a fused multiply-add, done
here in float64 and rounded once to float32). The tests compare both paths on random and structured scenes.

Frames of at least ``PARALLEL_MIN_ROWS`` rows are split into blocks of rows that run on numba's threads
(the result does not depend on it). ``AVAILABLE`` is False when numba is not installed; the torch path is then
used everywhere.
"""

from __future__ import annotations

import math
import threading

import numpy as np

try:  # numba is a dependency; keep the package importable without it (the torch path still works)
    import numba
except ImportError:  # pragma: no cover
    numba = None

AVAILABLE = numba is not None


def _rows_kernel(image, disparity, threshold, n_steps, to_int, max_value, out, holes, out_disp):  # pragma: no cover
    n_rows, width, channels = image.shape
    f32 = np.float32
    neg_inf = f32(-np.inf)
    half = f32(0.5)
    one = f32(1.0)
    zero = f32(0.0)
    tiny = f32(1e-6)
    seg_cap = f32(0.9995)
    foot_cap = f32(0.4995)
    last = f32(width - 1)
    target = np.empty(width, np.float32)
    joined = np.empty(width, np.bool_)
    zbuf = np.empty(width, np.float32)
    for row in range(n_rows):
        d = disparity[row]
        for x in range(width):
            target[x] = f32(x) - d[x]
            zbuf[x] = neg_inf
        joined_prev = False
        for x in range(width):
            tx = target[x]
            col = f32(x)
            has_next = x + 1 < width
            step = (d[x + 1] - d[x]) if has_next else zero
            is_joined = has_next and abs(step) <= threshold
            joined[x] = is_joined
            if is_joined:
                end = (tx + one) - step
                length = end - tx
                if length < tiny:
                    length = tiny
                inv = one / length
                first = f32(math.ceil(tx))
                for k in range(n_steps):
                    t = first + f32(k)
                    if t < end and t >= zero and t <= last:
                        u = (t - tx) * inv
                        if u < zero:
                            u = zero
                        elif u > seg_cap:
                            u = seg_cap
                        s = col + u
                        ti = int(t)
                        if s > zbuf[ti]:
                            zbuf[ti] = s
            low = tx if joined_prev else tx - half
            high = tx if is_joined else tx + half
            t = f32(math.ceil(low))
            if t < high and t >= zero and t <= last:
                s = t + d[x]
                lo = col - half
                hi = col + foot_cap
                if s < lo:
                    s = lo
                elif s > hi:
                    s = hi
                ti = int(t)
                if s > zbuf[ti]:
                    zbuf[ti] = s
            joined_prev = is_joined
        for x in range(width):
            best = zbuf[x]
            if best == neg_inf:
                holes[row, x] = True
                for c in range(channels):
                    out[row, x, c] = zero
                out_disp[row, x] = zero
                continue
            holes[row, x] = False
            floor_col = f32(math.floor(best))
            base = floor_col
            if base < zero:
                base = zero
            elif base > last:
                base = last
            base_i = int(base)
            is_segment = joined[base_i] and floor_col >= zero
            if is_segment:
                src = base_i
                u = best - base
                if u < zero:
                    u = zero
                elif u > one:
                    u = one
                src_next = src + 1
            else:
                rc = f32(math.floor(best + half))
                if rc < zero:
                    rc = zero
                elif rc > last:
                    rc = last
                src = int(rc)
                u = zero
                src_next = src
            small = abs(u) < half
            for c in range(channels):
                c0 = f32(image[row, src, c])
                c1 = f32(image[row, src_next, c])
                diff = c1 - c0
                if small:
                    v = f32(np.float64(u) * np.float64(diff) + np.float64(c0))
                else:
                    v = f32(np.float64(u - one) * np.float64(diff) + np.float64(c1))
                if to_int:  # round half to even, clamp: as torch's round_().clamp_(0, max_value).to(dtype)
                    v = np.rint(v)
                    if v < zero:
                        v = zero
                    elif v > max_value:
                        v = max_value
                out[row, x, c] = v
            out_disp[row, x] = best - f32(x)


def _parallel_rows(image, disparity, threshold, n_steps, to_int, max_value, out, holes, out_disp):  # pragma: no cover
    """Rows are independent: blocks of rows run on numba's worker threads (same results as one thread)."""
    n_rows = image.shape[0]
    n_blocks = 16
    step = (n_rows + n_blocks - 1) // n_blocks
    for block in numba.prange(n_blocks):
        start = block * step
        stop = min(n_rows, start + step)
        if start < stop:
            _serial(image[start:stop], disparity[start:stop], threshold, n_steps, to_int, max_value,
                    out[start:stop], holes[start:stop], out_disp[start:stop])


_compiled = None
_serial = None
_lock = threading.Lock()  # numba's default (workqueue) threading layer must not be entered concurrently
PARALLEL_MIN_ROWS = 64
_INT_MAX = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}  # integer images: largest value


def warp_rows(image: np.ndarray, disparity: np.ndarray, edge_threshold: float, *, uint8_output: bool = False
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Warp (R, W, C) rows (uint8, uint16 or float32) by (R, W) float32 disparity.

    Returns ``(warped (R, W, C), holes (R, W) bool, warped_disparity (R, W) float32)`` - the same contract as
    the torch ``warp_core`` with the batch and height flattened into rows. ``warped`` is float32, or, with
    ``uint8_output`` (the name of the 8-bit case; it means "integer output") and a uint8 or uint16 image,
    already rounded (half to even) and clamped to the image's dtype (0..255 or 0..65535) as the public
    ``forward_warp`` would do (saving a float copy of the frame). numba compiles one kernel per image dtype.
    """
    global _compiled, _serial
    if _compiled is None:
        _serial = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(_rows_kernel)
        _compiled = numba.njit(cache=True, nogil=True, parallel=True)(_parallel_rows)
    n_rows, width, channels = image.shape
    to_int = image.dtype in _INT_MAX and uint8_output
    out = np.empty((n_rows, width, channels), image.dtype if to_int else np.float32)
    holes = np.empty((n_rows, width), np.bool_)
    out_disp = np.empty((n_rows, width), np.float32)
    n_steps = int(math.ceil(1.0 + edge_threshold))
    max_value = np.float32(_INT_MAX.get(image.dtype, 0.0))
    args = (image, disparity, np.float32(edge_threshold), n_steps, to_int, max_value, out, holes, out_disp)
    if n_rows >= PARALLEL_MIN_ROWS:
        with _lock:
            _compiled(*args)
    else:
        _serial(*args)
    return out, holes, out_disp
