"""Steadiness of the fast fill under a small depth change (shared/docs/steadiness.md), on Middlebury motorcycle and,
when its files are on this machine, Middlebury 2006 Aloe.

The measure lives in benchmarks/bench_steadiness.py (one definition for the benchmark and these guards); it is
loaded from there by path. Aloe is not redistributed here: the Aloe test runs when ``M2S_ALOE_DIR`` (default
``/tmp/aloe``) holds OpenCV's ``samples/data`` copies aloeL.jpg, aloeR.jpg, aloeGT.png, and is skipped otherwise;
motorcycle is the guard that always runs.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from test_warp import motorcycle_disparity

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_steadiness.py"
ALOE_DIR = Path(os.environ.get("M2S_ALOE_DIR", "/tmp/aloe"))
ALOE_FILES = ("aloeL.jpg", "aloeR.jpg", "aloeGT.png")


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


def test_fast_fill_is_steadier_than_iw3_and_keeps_its_quality(bench, motorcycle):
    m = bench.measure(motorcycle, bench.fast)
    iw3_steady, _, _, iw3_hole_psnr, iw3_full_psnr = bench.IW3_FIGURES["motorcycle"]
    # Measured: steadiness 1.95 in the union holes (iw3 forward_fill 3.13, the first mirrored fill 3.90),
    # 1.28 in our own holes; hole PSNR 17.00 dB (iw3 14.63); full PSNR 23.84 dB (iw3 22.19).
    assert m["steady_in"] <= 3.1 < iw3_steady
    assert m["steady_in"] == pytest.approx(1.95, abs=0.05)
    assert m["steady_ours"] == pytest.approx(1.28, abs=0.05)
    assert m["hole_psnr"] >= 16.5 > iw3_hole_psnr
    assert m["full_psnr"] >= 23.8 > iw3_full_psnr
    assert 0.8 <= m["steady_out"] <= 1.1  # outside the holes the figure measures the warp itself


def test_row_copy_reference_is_less_steady_and_worse(bench, motorcycle):
    fast = bench.measure(motorcycle, bench.fast)
    reference = bench.measure(motorcycle, bench.row_copy_fill)
    # Measured: 3.51 steadiness, 15.84 dB hole PSNR, 23.10 dB full PSNR for the nearest-background row copy.
    assert reference["steady_in"] == pytest.approx(3.51, abs=0.03)
    assert reference["hole_psnr"] == pytest.approx(15.84, abs=0.03)
    assert reference["full_psnr"] == pytest.approx(23.10, abs=0.03)
    assert fast["steady_in"] < reference["steady_in"] - 0.5
    assert fast["hole_psnr"] > reference["hole_psnr"] + 0.5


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


@pytest.mark.skipif(not all((ALOE_DIR / name).exists() for name in ALOE_FILES),
                    reason=f"Middlebury Aloe not found in {ALOE_DIR} (set M2S_ALOE_DIR)")
def test_aloe_steadiness_and_quality(bench):
    pair = bench.aloe(ALOE_DIR)
    assert pair.iw3_holes is not None and pair.iw3_holes.shape == pair.disparity.shape
    m = bench.measure(pair, bench.fast)
    iw3_steady, _, _, iw3_hole_psnr, iw3_full_psnr = bench.IW3_FIGURES["aloe"]
    # Measured: steadiness 0.30 in the union holes, 0.20 in our own holes (iw3 forward_fill 0.34 / 0.14); hole
    # PSNR 18.59 dB (iw3 16.35); full PSNR 24.80 dB (iw3 23.10).
    assert m["steady_in"] == pytest.approx(0.30, abs=0.03)
    assert m["steady_ours"] == pytest.approx(0.20, abs=0.03)
    assert m["steady_in"] <= 0.4 and m["steady_in"] < iw3_steady
    assert m["hole_psnr"] >= 17.9 > iw3_hole_psnr
    assert m["full_psnr"] >= 24.5 > iw3_full_psnr
    assert 0.6 <= m["steady_out"] <= 0.9
