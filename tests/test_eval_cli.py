"""`m2s eval` through click's CliRunner on `eval_group`, on tiny synthetic datasets of every layout."""

from __future__ import annotations

import csv
import json
import math

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from test_eval_datasets import WRITERS

from mono2stereo_conv.eval import datasets
from mono2stereo_conv.cli.eval import eval_group

DISPARITY_LAYOUTS = ("kitti2015", "middlebury2014", "eth3d", "folder")


def only_method(path):
    """The single method's block of an `m2s eval --json` file."""
    payload = json.loads(path.read_text())
    assert len(payload["methods"]) == 1
    return payload["methods"][0]


def invoke(args, exit_code=0):
    result = CliRunner().invoke(eval_group, [str(a) for a in args])
    assert result.exit_code == exit_code, f"exit {result.exit_code}\n{result.output}\n{result.exception!r}"
    return result


def _prediction_path(folder, name, ext):
    path = folder / f"{name}{ext}"
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


@pytest.mark.parametrize("layout", sorted(WRITERS))
def test_conversion_on_every_layout(tmp_path, layout):
    root = WRITERS[layout](tmp_path / layout)
    dataset = datasets.open_dataset(root)
    predictions = tmp_path / "pred"
    for sample in dataset:  # the real right view as the prediction: a perfect score
        path = _prediction_path(predictions, sample.name, ".png")
        assert cv2.imwrite(str(path), cv2.cvtColor(sample.right, cv2.COLOR_RGB2BGR))
    out = tmp_path / "out"
    result = invoke(["conversion", root, "--predictions", predictions, "--csv", out / "c.csv", "--json", out / "c.json",
                     "--plot", out / "c.png", "--figures", out / "fig"])
    assert "siou" in result.output and "mean" in result.output
    payload = json.loads((out / "c.json").read_text())
    assert payload["format"] == layout and payload["task"] == "conversion"
    summary = payload["methods"][0]["summary"]
    assert summary["samples"] == len(dataset)
    assert summary["rmse"] == 0.0 and summary["psnr"] == "inf"
    assert summary["ssim"] == pytest.approx(1.0)
    rows = list(csv.DictReader((out / "c.csv").open()))
    assert [r["name"] for r in rows] == [*dataset.names, "mean"]
    assert {r["method"] for r in rows} == {"pred"}
    plot = cv2.imread(str(out / "c.png"))
    assert plot is not None and plot.shape[0] > 100
    figure = cv2.imread(str(out / "fig" / f"{dataset.names[0]}.png"))
    assert figure is not None and figure.shape[1] > 4 * sample.left.shape[1]  # four panels side by side


def test_conversion_copy_left_baseline_is_imperfect(tmp_path):
    root = WRITERS["folder"](tmp_path / "folder")
    result = invoke(["conversion", root, "--method", "copy-left", "--json", tmp_path / "c.json"])
    summary = only_method(tmp_path / "c.json")["summary"]
    assert summary["rmse"] > 1.0 and math.isfinite(summary["psnr"]) and summary["siou"] < 1.0
    assert result.output.splitlines()[-2].startswith("mean")  # table, then "wrote …"


def test_conversion_usage_errors(tmp_path):
    root = WRITERS["folder"](tmp_path / "folder")
    result = invoke(["conversion", root], exit_code=2)
    assert "give --predictions DIR, --method copy-left|warp-gt and/or --pipeline" in result.output
    (tmp_path / "empty_pred").mkdir()
    result = invoke(["conversion", root, "--predictions", tmp_path / "empty_pred"], exit_code=1)
    assert "no predicted right view for sample 'frame000'" in result.output
    small = tmp_path / "small_pred"
    small.mkdir()
    for i in range(2):
        cv2.imwrite(str(small / f"frame{i:03d}.png"), np.zeros((8, 8, 3), np.uint8))
    result = invoke(["conversion", root, "--predictions", small], exit_code=1)
    assert "write predictions at the dataset's resolution" in result.output
    (tmp_path / "nothing").mkdir()
    result = invoke(["conversion", tmp_path / "nothing", "--method", "copy-left"], exit_code=2)
    assert "unknown dataset layout" in result.output


@pytest.mark.parametrize("layout", DISPARITY_LAYOUTS)
def test_disparity_on_every_layout_with_disparity(tmp_path, layout):
    root = WRITERS[layout](tmp_path / layout)
    dataset = datasets.open_dataset(root)
    predictions = tmp_path / "pred"
    for index, sample in enumerate(dataset):
        # a relative prediction: the GT at another scale, dense, in alternating file formats
        dense = np.where(np.isfinite(sample.disparity), sample.disparity, 1.0).astype(np.float32) * 0.25
        if index % 2:
            np.save(_prediction_path(predictions, sample.name, ".npy"), dense)
        else:
            datasets.write_pfm(_prediction_path(predictions, sample.name, ".pfm"), dense)
    out = tmp_path / "out"
    invoke(["disparity", root, "--predictions", predictions, "--json", out / "d.json", "--csv", out / "d.csv",
            "--plot", out / "d.png", "--figures", out / "fig"])
    summary = only_method(out / "d.json")["summary"]
    assert summary["epe"] == pytest.approx(0.0, abs=1e-5)
    assert summary["scale"] == pytest.approx(4.0)
    assert summary["bad_7"] == 0.0 and summary["bad_15"] == 0.0
    assert cv2.imread(str(out / "d.png")) is not None
    assert cv2.imread(str(out / "fig" / f"{dataset.names[0]}.png")) is not None
    unscaled = invoke(["disparity", root, "--predictions", predictions, "--scale", "none", "--thresholds", "1,2",
                       "--json", out / "n.json"])
    summary = only_method(out / "n.json")["summary"]
    assert summary["epe"] > 1.0 and "bad_1" in summary and "bad_7" not in summary
    assert "bad_2" in unscaled.output


def test_disparity_depth_predictions_and_resizing(tmp_path):
    root = WRITERS["folder"](tmp_path / "folder")
    dataset = datasets.open_dataset(root)
    predictions = tmp_path / "depth"
    predictions.mkdir()
    for sample in dataset:
        depth = 100.0 / sample.disparity  # depth ∝ 1/disparity
        half = cv2.resize(depth, (depth.shape[1] // 2, depth.shape[0] // 2), interpolation=cv2.INTER_NEAREST)
        np.save(predictions / f"{sample.name}.npy", half)
    invoke(["disparity", root, "--predictions", predictions, "--kind", "depth", "--json", tmp_path / "d.json"])
    summary = only_method(tmp_path / "d.json")["summary"]
    assert summary["epe"] < 0.5  # half-resolution nearest depth, bilinear back up: small error at the square edge
    assert summary["bad_7"] == 0.0
    result = invoke(["disparity", root, "--predictions", predictions, "--thresholds", "a,b"], exit_code=2)
    assert "comma-separated pixel thresholds" in result.output


def test_disparity_needs_ground_truth(tmp_path):
    root = WRITERS["mono2stereo"](tmp_path / "m2s")
    (tmp_path / "pred").mkdir()
    result = invoke(["disparity", root, "--predictions", tmp_path / "pred"], exit_code=1)
    assert "has no ground-truth disparity" in result.output


@pytest.mark.parametrize("layout", ["middlebury2014", "mono2stereo"])
def test_structure(tmp_path, layout):
    root = WRITERS[layout](tmp_path / layout)
    dataset = datasets.open_dataset(root)
    tokens = tmp_path / "tokens"
    rng = np.random.default_rng(0)
    for sample in dataset:
        path = _prediction_path(tokens, sample.name, ".npy")
        grid = cv2.resize(sample.left, (24, 16), interpolation=cv2.INTER_AREA).astype(np.float32)
        features = np.concatenate([grid, rng.normal(0, 1, (16, 24, 5)).astype(np.float32)], axis=2)
        np.save(path, np.moveaxis(features, -1, 0))  # channels first
    out = tmp_path / "out"
    invoke(["structure", root, "--tokens", tokens, "--channels-first", "--json", out / "s.json",
            "--plot", out / "s.png", "--figures", out / "fig"])
    payload = only_method(out / "s.json")
    # each row is the PCA-SSIM of that sample's own tokens, read channels-first (a wrong file, order or axis would
    # give another figure), and the summary is their mean
    from mono2stereo_conv.eval import structural

    rows = {row["name"]: row["pca_ssim"] for row in payload["samples"]}
    for sample in dataset:
        tokens_hwc = np.moveaxis(np.load(tokens / f"{sample.name}.npy"), 0, -1)
        assert rows[sample.name] == pytest.approx(structural.pca_ssim(sample.left, tokens_hwc).ssim, abs=1e-12)
    assert len(set(rows.values())) == len(rows) > 1
    assert payload["summary"]["pca_ssim"] == pytest.approx(np.mean(list(rows.values())), abs=1e-12)
    assert -1.0 <= payload["summary"]["pca_ssim"] <= 1.0
    if layout == "middlebury2014":
        assert 0.0 <= payload["summary"]["boundary_f"] <= 1.0
    else:
        assert payload["summary"]["boundary_f"] == "nan"  # no GT disparity
    assert cv2.imread(str(out / "fig" / f"{dataset.names[0]}.png")) is not None
    result = invoke(["structure", root, "--tokens", tokens], exit_code=1)  # (C, h, w) read as (h, w, C)
    assert "pass --channels-first for (C, h, w) maps" in result.output


@pytest.mark.parametrize("layout", ["kitti2015", "middlebury2014", "eth3d", "folder"])
def test_fov_from_json_and_point_maps(tmp_path, layout):
    root = WRITERS[layout](tmp_path / layout)
    dataset = datasets.open_dataset(root)
    truth = {}
    points = tmp_path / "points"
    points.mkdir()
    for sample in dataset:
        width, height = sample.left.shape[1], sample.left.shape[0]
        truth[sample.name] = (math.degrees(2 * math.atan(width / (2 * sample.focal_px))),
                              math.degrees(2 * math.atan(height / (2 * sample.focal_px))))
        # an exact pinhole point map of this camera (principal point at the centre), depths 3..5, shifted in z
        ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
        z = 3.0 + 2.0 * np.random.default_rng(0).random((height, width))
        x = (xs + 0.5 - width / 2) / sample.focal_px * z
        y = (ys + 0.5 - height / 2) / sample.focal_px * z
        np.save(points / f"{sample.name}.npy", np.stack([x, y, z - 1.0], axis=-1) * 7.0)  # affine: shift and scale
    predicted = {name: [fov_x + 2.0, fov_y - 1.0] for name, (fov_x, fov_y) in truth.items()}
    (tmp_path / "fov.json").write_text(json.dumps(predicted))
    invoke(["fov", root, "--fov-json", tmp_path / "fov.json", "--json", tmp_path / "j.json",
            "--plot", tmp_path / "f.png"])
    summary = only_method(tmp_path / "j.json")["summary"]
    assert summary["fov_x_error_median_deg"] == pytest.approx(2.0) and summary["fov_x_error_mean_deg"] == pytest.approx(2.0)
    assert summary["fov_y_error_median_deg"] == pytest.approx(1.0) and summary["fov_y_error_mean_deg"] == pytest.approx(1.0)
    invoke(["fov", root, "--points", points, "--json", tmp_path / "p.json"])
    rows = only_method(tmp_path / "p.json")["samples"]
    for row in rows:
        assert row["fov_x_pred_deg"] == pytest.approx(truth[row["name"]][0], abs=0.05)
        assert row["fov_y_pred_deg"] == pytest.approx(truth[row["name"]][1], abs=0.05)
        assert row["fov_y_gt_deg"] == pytest.approx(truth[row["name"]][1])


def test_fov_needs_a_calibrated_dataset(tmp_path):
    root = WRITERS["mono2stereo"](tmp_path / "m2s")
    names = datasets.open_dataset(root).names
    (tmp_path / "fov.json").write_text(json.dumps({name: [60.0, 40.0] for name in names}))
    result = invoke(["fov", root, "--fov-json", tmp_path / "fov.json"], exit_code=1)
    assert "has no focal length" in result.output
    assert "give --points DIR, --fov-json FILE and/or --pipeline" in invoke(["fov", root], exit_code=2).output
    folder = WRITERS["folder"](tmp_path / "f")
    (tmp_path / "old.json").write_text(json.dumps({name: 60.0 for name in datasets.open_dataset(folder).names}))
    assert "[fov_x_deg, fov_y_deg]" in invoke(["fov", folder, "--fov-json", tmp_path / "old.json"],
                                              exit_code=1).output



def test_conversion_warp_gt_baseline(tmp_path):
    root = WRITERS["middlebury2014"](tmp_path / "mb")
    invoke(["conversion", root, "--method", "warp-gt", "--json", tmp_path / "w.json"])
    invoke(["conversion", root, "--method", "copy-left", "--json", tmp_path / "c.json"])
    warp = only_method(tmp_path / "w.json")["summary"]
    copy = only_method(tmp_path / "c.json")["summary"]
    assert warp["rmse"] < 0.5 * copy["rmse"] and warp["siou"] > copy["siou"]
    result = invoke(["conversion", WRITERS["mono2stereo"](tmp_path / "m2s"), "--method", "warp-gt"], exit_code=1)
    assert "has no ground-truth disparity" in result.output


def test_several_methods_are_compared(tmp_path):
    root = WRITERS["folder"](tmp_path / "folder")
    dataset = datasets.open_dataset(root)
    exact, scaled = tmp_path / "a" / "pred", tmp_path / "b" / "pred"  # same folder name: labelled by path
    for folder, factor in ((exact, 1.0), (scaled, 3.0)):
        folder.mkdir(parents=True)
        for sample in dataset:
            noisy = sample.disparity * factor + (factor - 1.0) * (sample.disparity > 4)  # b: wrong at the square
            np.save(folder / f"{sample.name}.npy", noisy.astype(np.float32))
    out = tmp_path / "out"
    result = invoke(["disparity", root, "--predictions", exact, "--predictions", scaled, "--scale", "none",
                     "--json", out / "d.json", "--csv", out / "d.csv", "--plot", out / "d.png",
                     "--figures", out / "fig"])
    assert "== comparison (means)" in result.output
    methods = json.loads((out / "d.json").read_text())["methods"]
    assert [m["method"] for m in methods] == [str(exact), str(scaled)]
    assert methods[0]["summary"]["epe"] == 0.0 and methods[1]["summary"]["epe"] > 2.0
    rows = list(csv.DictReader((out / "d.csv").open()))
    assert len(rows) == 2 * (len(dataset) + 1)
    assert len(list((out / "fig").iterdir())) == 2  # one sub-folder per method
    conversion = invoke(["conversion", root, "--method", "copy-left", "--predictions", root / "right",
                         "--json", out / "c.json"])
    methods = json.loads((out / "c.json").read_text())["methods"]
    assert [m["method"] for m in methods] == ["right", "copy-left"]
    assert methods[0]["summary"]["rmse"] == 0.0 < methods[1]["summary"]["rmse"]
    assert "copy-left" in conversion.output


def test_motorcycle_end_to_end_as_a_middlebury_scene(tmp_path):
    """skimage's Motorcycle (f = 994.978 px, B = 193.001 mm, invalid = +inf) through `m2s eval`."""
    from skimage.data import stereo_motorcycle

    left, right, disparity = stereo_motorcycle()
    scene = tmp_path / "mb" / "Motorcycle"
    scene.mkdir(parents=True)
    cv2.imwrite(str(scene / "im0.png"), cv2.cvtColor(left, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(scene / "im1.png"), cv2.cvtColor(right, cv2.COLOR_RGB2BGR))
    datasets.write_pfm(scene / "disp0.pfm", disparity)
    (scene / "calib.txt").write_text("cam0=[994.978 0 370.5; 0 994.978 249.5; 0 0 1]\ndoffs=0\nbaseline=193.001\n")
    sample = datasets.open_dataset(tmp_path / "mb")[0]
    assert sample.focal_px == 994.978 and sample.baseline == 193.001 and sample.baseline_unit == "mm"
    assert np.isinf(sample.disparity).sum() == np.isinf(disparity).sum()
    valid = np.isfinite(disparity)
    gt, half, depth = tmp_path / "gt", tmp_path / "half", tmp_path / "depth"
    for folder in (gt, half, depth):
        folder.mkdir()
    datasets.write_pfm(gt / "Motorcycle.pfm", disparity)
    np.save(half / "Motorcycle.npy", np.where(valid, 0.5 * disparity, 0.0).astype(np.float32))
    z_mm = np.where(valid, 994.978 * 193.001 / np.where(valid, disparity, 1.0), 1e6).astype(np.float32)
    np.save(depth / "Motorcycle.npy", z_mm)
    invoke(["disparity", tmp_path / "mb", "--predictions", gt, "--json", tmp_path / "gt.json"])
    assert only_method(tmp_path / "gt.json")["summary"]["epe"] == 0.0
    invoke(["disparity", tmp_path / "mb", "--predictions", half, "--json", tmp_path / "half.json"])
    summary = only_method(tmp_path / "half.json")["summary"]
    assert summary["epe"] == pytest.approx(0.0, abs=1e-5) and summary["scale"] == pytest.approx(2.0)
    invoke(["disparity", tmp_path / "mb", "--predictions", depth, "--kind", "depth", "--json", tmp_path / "z.json"])
    summary = only_method(tmp_path / "z.json")["summary"]
    assert summary["epe"] == pytest.approx(0.0, abs=1e-3)
    assert summary["scale"] == pytest.approx(994.978 * 193.001, rel=1e-5)  # d = f·B / z
    predictions = tmp_path / "right"
    predictions.mkdir()
    cv2.imwrite(str(predictions / "Motorcycle.png"), cv2.cvtColor(right, cv2.COLOR_RGB2BGR))
    invoke(["conversion", tmp_path / "mb", "--predictions", predictions, "--json", tmp_path / "c.json"])
    summary = only_method(tmp_path / "c.json")["summary"]
    assert (summary["rmse"], summary["psnr"], summary["ssim"], summary["siou"]) == (0.0, "inf", 1.0, 1.0)
    fov = [math.degrees(2 * math.atan(size / (2 * 994.978))) for size in (left.shape[1], left.shape[0])]
    (tmp_path / "fov.json").write_text(json.dumps({"Motorcycle": fov}))
    invoke(["fov", tmp_path / "mb", "--fov-json", tmp_path / "fov.json", "--json", tmp_path / "f.json"])
    summary = only_method(tmp_path / "f.json")["summary"]
    assert summary["fov_x_error_median_deg"] == pytest.approx(0.0, abs=1e-9)
    assert summary["fov_y_error_median_deg"] == pytest.approx(0.0, abs=1e-9)
    # no rescaling: depth in metres becomes d = f·B/z with the dataset's f and B (mm -> m), exact
    metres = tmp_path / "metres"
    metres.mkdir()
    np.save(metres / "Motorcycle.npy", z_mm / 1000.0)
    invoke(["disparity", tmp_path / "mb", "--predictions", metres, "--kind", "depth", "--scale", "none",
            "--json", tmp_path / "m.json"])
    summary = only_method(tmp_path / "m.json")["summary"]
    assert summary["epe"] == pytest.approx(0.0, abs=1e-3) and summary["scale"] == 1.0


def test_disparity_pipeline_fails_cleanly_without_weights(tmp_path):
    root = WRITERS["folder"](tmp_path / "folder")
    (tmp_path / "no_weights").mkdir()
    result = invoke(["disparity", root, "--pipeline", "stereovggt", "--weights-dir", tmp_path / "no_weights"],
                    exit_code=2)  # missing weights: exit 2, as `m2s convert`
    assert result.output.startswith("Error: ") and "Traceback" not in result.output
    assert "m2s weights download vggt-1b" in result.output
    assert "give --predictions DIR and/or --pipeline" in invoke(["disparity", root], exit_code=2).output
    assert "unknown pipeline" in invoke(["disparity", root, "--pipeline", "nope"], exit_code=2).output  # a setting


def test_global_scale_is_one_per_dataset_and_per_image_cancels_it(tmp_path):
    root = WRITERS["folder"](tmp_path / "folder")
    dataset = datasets.open_dataset(root)
    assert len(dataset) >= 2
    predictions = tmp_path / "pred"
    predictions.mkdir()
    factors = [0.125 if index == 0 else 0.25 for index in range(len(dataset))]  # image 0 at another scale
    for factor, sample in zip(factors, dataset, strict=True):
        np.save(predictions / f"{sample.name}.npy", (sample.disparity * factor).astype(np.float32))
    invoke(["disparity", root, "--predictions", predictions, "--json", tmp_path / "g.json"])
    method = only_method(tmp_path / "g.json")
    scales = {row["scale"] for row in method["samples"]}
    assert len(scales) == 1 and method["summary"]["global_scale"] == pytest.approx(4.0)  # the majority's scale
    assert method["settings"]["scale"] == "global" and method["samples"][0]["epe"] > 0.5
    assert all(row["epe"] == pytest.approx(0.0, abs=1e-5) for row in method["samples"][1:])
    invoke(["disparity", root, "--predictions", predictions, "--scale", "per-image", "--json", tmp_path / "p.json"])
    method = only_method(tmp_path / "p.json")
    assert method["summary"]["epe"] == pytest.approx(0.0, abs=1e-5)
    assert method["samples"][0]["scale"] == pytest.approx(8.0) and method["samples"][1]["scale"] == pytest.approx(4.0)
    invoke(["disparity", root, "--predictions", predictions, "--fit", "l2", "--json", tmp_path / "l2.json"])
    l2 = only_method(tmp_path / "l2.json")["summary"]["global_scale"]
    assert 4.1 < l2 < 8.0  # least squares is pulled towards image 0, the weighted median is not
