"""Steadiness of the fast fill under a small depth change (shared/docs/steadiness.md), on Middlebury motorcycle
(scikit-image) and Middlebury 2006 Aloe (``tests/data/aloe``, OpenCV's ``samples/data`` copies).

The measure lives in benchmarks/bench_steadiness.py (one definition for the benchmark and these guards); it is
loaded from there by path. The tests assert properties against the row-copy reference fill, not today's figures;
the comparison with iw3 (run outside this repository) is the benchmark's alone.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from test_warp import motorcycle_disparity

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_steadiness.py"
ALOE_DIR = Path(__file__).resolve().parent / "data" / "aloe"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_steadiness", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_steadiness"] = module  # dataclasses resolve their module by name
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def motorcycle(bench):
    pair = bench.motorcycle()
    assert pair.iw3_holes is not None and pair.iw3_holes.shape == pair.disparity.shape
    return pair


def test_densified_disparity_is_the_warp_tests_one(bench, motorcycle):
    from skimage import data

    expected, known = motorcycle_disparity(data.stereo_motorcycle()[2])
    np.testing.assert_array_equal(motorcycle.disparity, expected)
    assert np.isfinite(motorcycle.disparity).all() and (~known).any()


@pytest.fixture(scope="module", params=["motorcycle", "aloe"])
def pair(request, bench, motorcycle):
    if request.param == "motorcycle":
        return motorcycle
    aloe = bench.aloe(ALOE_DIR)
    assert aloe.left.shape == (1110, 1282, 3) and aloe.iw3_holes.shape == aloe.disparity.shape
    return aloe


def test_fast_fill_is_steadier_and_better_than_the_row_copy(bench, pair):
    """In the holes, the fast fill changes less under d -> 1.02 d than the nearest-background row copy does, by more
    than the measure's own floor (its score outside the holes, where only the compensation's resampling acts), and
    it is closer to the real right view there; outside the holes both are the same warp."""
    fast = bench.measure(pair, bench.fast)
    reference = bench.measure(pair, bench.row_copy_fill)
    floor = max(fast["steady_out"], reference["steady_out"])
    assert 0 < floor
    assert fast["steady_in"] < reference["steady_in"] - floor
    assert fast["steady_ours"] < reference["steady_ours"] - floor
    assert fast["hole_psnr"] > reference["hole_psnr"] and fast["full_psnr"] > reference["full_psnr"]
    assert fast["holes"] == reference["holes"] > 0


def test_compensation_takes_the_far_side_at_holes(bench):
    order = np.array([[5.0, 9.0, 0.0, 0.0, 2.0, 2.0], [3.0, 3.0, 3.0, 0.0, 0.0, 0.0]], dtype=np.float32)
    holes = order == 0
    expected = np.array([[5.0, 9.0, 2.0, 2.0, 2.0, 2.0], [3.0, 3.0, 3.0, 3.0, 3.0, 3.0]], dtype=np.float32)
    np.testing.assert_array_equal(bench.compensation(order, holes), expected)


def test_a_fill_that_moves_with_the_depth_is_scored_as_unsteady(bench, motorcycle):
    # A fill whose colours follow the absolute column (not the geometry): every hole pixel takes the left view's
    # pixel at its own column. Under d -> 1.02 d the compensation shifts it, so the measure must see it change
    # more than the fast fill (sanity check of the measure itself).
    def by_column(left, disparity, warped, holes, order):
        return np.where(holes[..., None], left, warped).astype(np.uint8)

    moving = bench.measure(motorcycle, by_column)
    assert moving["steady_ours"] > bench.measure(motorcycle, bench.fast)["steady_ours"] + 1.0
