"""Tests of mono2stereo_conv.eval.datasets: PFM I/O and every supported layout, written tiny in tmp_path.

The ``write_*`` helpers are also used by tests/test_eval_cli.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from mono2stereo_conv.errors import InputError
from mono2stereo_conv.eval import datasets

HEIGHT, WIDTH = 32, 48
FOCAL_PX, BASELINE = 50.0, 120.0


def make_scene(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A consistent pair: left[y, x] = right[y, x - d] with a near square (d = 6) on a far plane (d = 2)."""
    rng = np.random.default_rng(seed)
    right = cv2.GaussianBlur(rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8), (3, 3), 0)
    disparity = np.full((HEIGHT, WIDTH), 2.0, np.float32)
    disparity[8:24, 16:32] = 6.0
    xs = np.clip(np.arange(WIDTH)[None, :] - disparity.astype(int), 0, WIDTH - 1)
    left = right[np.arange(HEIGHT)[:, None], xs]
    return np.ascontiguousarray(left), right, disparity


def _write_rgb(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _middlebury_calib(focal: float) -> str:
    return (
        f"cam0=[{focal} 0 24; 0 {focal} 16; 0 0 1]\ncam1=[{focal} 0 24; 0 {focal} 16; 0 0 1]\n"
        f"doffs=0\nbaseline={BASELINE}\nwidth={WIDTH}\nheight={HEIGHT}\nndisp=16\n"
    )


def write_kitti(root: Path, n: int = 2, with_calib: bool = True) -> Path:
    base = root / "training"
    for i in range(n):
        left, right, disparity = make_scene(i)
        _write_rgb(base / "image_2" / f"{i:06d}_10.png", left)
        _write_rgb(base / "image_3" / f"{i:06d}_10.png", right)
        _write_rgb(base / "image_2" / f"{i:06d}_11.png", right)  # the second frame of the flow pair: ignored
        encoded = np.round(disparity * 256).astype(np.uint16)
        encoded[0, :4] = 0  # invalid pixels
        (base / "disp_occ_0").mkdir(parents=True, exist_ok=True)
        assert cv2.imwrite(str(base / "disp_occ_0" / f"{i:06d}_10.png"), encoded)
        if with_calib:
            (base / "calib_cam_to_cam").mkdir(parents=True, exist_ok=True)
            p2 = [FOCAL_PX, 0, 24, 0.06 * FOCAL_PX, 0, FOCAL_PX, 16, 0, 0, 0, 1, 0]
            p3 = [FOCAL_PX, 0, 24, -0.48 * FOCAL_PX, 0, FOCAL_PX, 16, 0, 0, 0, 1, 0]
            (base / "calib_cam_to_cam" / f"{i:06d}.txt").write_text(
                "calib_time: 09-Jan-2012\n"
                f"P_rect_02: {' '.join(map(str, p2))}\nP_rect_03: {' '.join(map(str, p3))}\n"
            )
    return root


def _write_scene_folder(scene: Path, index: int, disparity_name: str, grey: bool = False) -> None:
    left, right, disparity = make_scene(index)
    if grey:
        left = np.repeat(cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)
        right = np.repeat(cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)
        scene.mkdir(parents=True, exist_ok=True)
        assert cv2.imwrite(str(scene / "im0.png"), left[..., 0])  # single-channel PNGs, as ETH3D ships them
        assert cv2.imwrite(str(scene / "im1.png"), right[..., 0])
    else:
        _write_rgb(scene / "im0.png", left)
        _write_rgb(scene / "im1.png", right)
    disparity = disparity.copy()
    disparity[0, :4] = np.inf
    datasets.write_pfm(scene / disparity_name, disparity)
    (scene / "calib.txt").write_text(_middlebury_calib(FOCAL_PX))


def write_middlebury(root: Path, n: int = 2) -> Path:
    for i in range(n):
        _write_scene_folder(root / f"Scene{i}-perfect", i, "disp0.pfm")
    return root


def write_eth3d(root: Path, n: int = 2) -> Path:
    for i in range(n):
        scene = root / f"scene_{i}"
        _write_scene_folder(scene, i, "disp0GT.pfm", grey=True)
        mask = np.full((HEIGHT, WIDTH), 255, np.uint8)
        mask[:, -2:] = 128  # occluded
        assert cv2.imwrite(str(scene / "mask0nocc.png"), mask)
    return root


def write_folder(root: Path, n: int = 2) -> Path:
    for i in range(n):
        left, right, disparity = make_scene(i)
        _write_rgb(root / "left" / f"frame{i:03d}.png", left)
        _write_rgb(root / "right" / f"frame{i:03d}.png", right)
        (root / "disparity").mkdir(parents=True, exist_ok=True)
        if i % 2:
            np.save(root / "disparity" / f"frame{i:03d}.npy", disparity)
        else:
            datasets.write_pfm(root / "disparity" / f"frame{i:03d}.pfm", disparity)
    (root / "calib.json").write_text(json.dumps({"focal_px": FOCAL_PX, "baseline": BASELINE}))
    return root


def write_mono2stereo(root: Path, n: int = 2) -> Path:
    for group in ("animation", "indoor"):
        for i in range(n):
            left, right, _ = make_scene(i)
            _write_rgb(root / group / "left" / f"{i + 1:09d}.jpg", left)
            _write_rgb(root / group / "right" / f"{i + 1:09d}.jpg", right)
    return root


WRITERS = {
    "kitti2015": write_kitti,
    "middlebury2014": write_middlebury,
    "eth3d": write_eth3d,
    "folder": write_folder,
    "mono2stereo": write_mono2stereo,
}


# ---------------------------------------------------------------------------------------------------- PFM


def test_pfm_round_trip_grey_and_colour(tmp_path):
    grey = np.arange(12, dtype=np.float32).reshape(3, 4)
    grey[0, 0] = np.inf
    grey[2, 3] = np.nan
    datasets.write_pfm(tmp_path / "g.pfm", grey)
    back = datasets.read_pfm(tmp_path / "g.pfm")
    np.testing.assert_array_equal(back, grey)  # also checks the bottom-to-top row order of the format
    colour = np.random.default_rng(0).normal(size=(3, 5, 3)).astype(np.float32)
    datasets.write_pfm(tmp_path / "c.pfm", colour)
    np.testing.assert_array_equal(datasets.read_pfm(tmp_path / "c.pfm"), colour)


def test_pfm_reads_big_endian_and_rejects_garbage(tmp_path):
    values = np.array([[1.0, 2.0], [3.0, 4.0]], np.float32)
    # big-endian (positive scale), rows stored bottom first
    (tmp_path / "be.pfm").write_bytes(b"Pf\n2 2\n1.0\n" + np.flipud(values).astype(">f4").tobytes())
    np.testing.assert_array_equal(datasets.read_pfm(tmp_path / "be.pfm"), values)
    (tmp_path / "bad.pfm").write_bytes(b"P6\n2 2\n255\n")
    with pytest.raises(InputError, match="bad.pfm: not a PFM"):
        datasets.read_pfm(tmp_path / "bad.pfm")
    (tmp_path / "short.pfm").write_bytes(b"Pf\n4 4\n-1\n" + b"\0" * 8)
    with pytest.raises(InputError, match="truncated"):
        datasets.read_pfm(tmp_path / "short.pfm")


def test_read_npy_loads_arrays_and_names_unreadable_files(tmp_path):
    values = np.arange(6, dtype=np.float32).reshape(2, 3)
    np.save(tmp_path / "ok.npy", values)
    np.testing.assert_array_equal(datasets.read_npy(tmp_path / "ok.npy", "token map"), values)
    np.save(tmp_path / "pickled.npy", np.array([{"a": 1}], dtype=object))
    with pytest.raises(InputError, match=r"pickled\.npy: cannot read token map"):
        datasets.read_npy(tmp_path / "pickled.npy", "token map")
    with pytest.raises(InputError, match="missing.npy: cannot read array"):
        datasets.read_npy(tmp_path / "missing.npy")


def test_kitti_png_disparity_encoding(tmp_path):
    disparity = np.array([[0.5, 100.25], [np.nan, 3.0]], np.float32)
    datasets.write_disparity_png16(tmp_path / "d.png", disparity)
    back = datasets.read_disparity(tmp_path / "d.png")
    assert np.isnan(back[1, 0])
    np.testing.assert_allclose(back[[0, 0, 1], [0, 1, 1]], [0.5, 100.25, 3.0])


# ---------------------------------------------------------------------------------------------------- layouts


@pytest.mark.parametrize("layout", sorted(WRITERS))
def test_each_layout_loads_and_is_detected(tmp_path, layout):
    root = WRITERS[layout](tmp_path / layout)
    assert datasets.detect_format(root) == layout
    dataset = datasets.open_dataset(root)
    expected_count = 4 if layout == "mono2stereo" else 2
    assert len(dataset) == expected_count and len(set(dataset.names)) == expected_count
    left0, right0, disparity0 = make_scene(0)
    samples = list(dataset)
    first = samples[0]
    assert first.left.dtype == np.uint8 and first.left.shape == (HEIGHT, WIDTH, 3)
    assert first.right is not None and first.right.shape == (HEIGHT, WIDTH, 3)
    if layout in ("kitti2015", "middlebury2014", "folder"):  # lossless colour
        np.testing.assert_array_equal(first.left, left0)
        np.testing.assert_array_equal(first.right, right0)
    if layout == "mono2stereo":
        assert first.disparity is None and first.focal_px is None
        assert dataset.names[0] == "animation/000000001" and first.meta["group"] == "animation"
        assert np.corrcoef(first.left.ravel(), left0.ravel())[0, 1] > 0.8  # JPEG: close, not equal
        return
    assert first.disparity.dtype == np.float32 and first.disparity.shape == (HEIGHT, WIDTH)
    if layout in ("kitti2015", "middlebury2014", "eth3d"):
        assert not np.isfinite(first.disparity[0, :4]).any()  # invalid stays NaN/inf, never 0
        np.testing.assert_array_equal(first.disparity[1:], disparity0[1:])
    else:
        np.testing.assert_array_equal(first.disparity, disparity0)
        np.testing.assert_array_equal(samples[1].disparity, make_scene(1)[2])  # the .npy one
    assert first.focal_px == pytest.approx(FOCAL_PX)
    if layout == "kitti2015":
        assert first.baseline == pytest.approx(0.54) and first.baseline_unit == "m"
    else:
        assert first.baseline == pytest.approx(BASELINE)
    if layout == "eth3d":
        assert first.mask is not None and first.mask[:, :-2].all() and not first.mask[:, -2:].any()
        np.testing.assert_array_equal(first.left[..., 0], first.left[..., 2])  # grey repeated to RGB


def test_kitti_without_calibration_uses_documented_constants(tmp_path):
    root = write_kitti(tmp_path / "kitti", n=1, with_calib=False)
    sample = datasets.open_dataset(root / "training", "kitti2015")[0]  # the training folder itself also works
    # the rectified projections of cameras 2 and 3 as published in KITTI's raw-data calib_cam_to_cam.txt of
    # 2011-09-26 (the day the KITTI 2015 constants come from): f = P2[0], B = (P2[3] - P3[3]) / f
    p2 = [7.215377e02, 0, 6.095593e02, 4.485728e01, 0, 7.215377e02, 1.728540e02, 2.163791e-01, 0, 0, 1, 2.745884e-03]
    p3 = [7.215377e02, 0, 6.095593e02, -3.395242e02, 0, 7.215377e02, 1.728540e02, 2.199936e00, 0, 0, 1, 2.729905e-03]
    assert sample.focal_px == pytest.approx(p2[0], abs=1e-4)
    assert sample.baseline == pytest.approx((p2[3] - p3[3]) / p2[0], abs=1e-4)
    assert sample.baseline_unit == "m" and sample.meta["calibration"] == "default-constants"


def test_single_scene_folder_is_a_dataset(tmp_path):
    write_middlebury(tmp_path / "mb", n=1)
    dataset = datasets.open_dataset(tmp_path / "mb" / "Scene0-perfect")
    assert dataset.format == "middlebury2014" and dataset.names == ["Scene0-perfect"]


def test_errors_name_the_path_and_the_layout(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"empty: unknown dataset layout.*kitti2015: ROOT\[/training\]/image_2"):
        datasets.open_dataset(tmp_path / "empty")
    with pytest.raises(InputError, match="dataset folder does not exist"):
        datasets.open_dataset(tmp_path / "missing")
    with pytest.raises(InputError, match=r"not a KITTI 2015 folder.*expected ROOT"):
        datasets.open_dataset(tmp_path / "empty", "kitti2015")
    root = write_middlebury(tmp_path / "mb", n=1)
    (root / "Scene0-perfect" / "calib.txt").unlink()
    with pytest.raises(InputError, match=r"Scene0-perfect/calib.txt: missing; expected ROOT/<scene>"):
        datasets.open_dataset(root, "middlebury2014")
    root = write_mono2stereo(tmp_path / "m2s", n=1)
    (root / "indoor" / "right" / "000000001.jpg").unlink()
    with pytest.raises(InputError, match=r"indoor/right: no right view for 000000001.jpg"):
        datasets.open_dataset(root, "mono2stereo")
    with pytest.raises(ValueError, match="format"):
        datasets.open_dataset(root, "sintel")


def test_calibration_parsers(tmp_path):
    (tmp_path / "calib.txt").write_text("cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]\ndoffs=131.111\n"
                                        "baseline=193.001\nwidth=2964\nvmin=23\n")
    calib = datasets.parse_middlebury_calib(tmp_path / "calib.txt")
    assert calib["cam0"][0, 0] == 3997.684 and calib["doffs"] == 131.111 and calib["baseline"] == 193.001
    (tmp_path / "bad.txt").write_text("doffs=1\n")
    with pytest.raises(InputError, match="bad.txt: calib.txt needs a 3x3 'cam0="):
        datasets.parse_middlebury_calib(tmp_path / "bad.txt")
    (tmp_path / "k.txt").write_text("P_rect_02: 721.5377 0 609.5593 44.85728 0 721.5377 172.854 0.2163791 0 0 1 "
                                    "0.002745884\nP_rect_03: 721.5377 0 609.5593 -339.5242 0 721.5377 172.854 "
                                    "2.199936 0 0 1 0.002729905\n")
    focal, baseline = datasets.parse_kitti_cam_to_cam(tmp_path / "k.txt")
    assert focal == 721.5377 and baseline == pytest.approx(0.5327, abs=1e-4)
