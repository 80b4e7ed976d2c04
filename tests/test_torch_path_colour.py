"""Device RGB -> yuv420p equals swscale's conversion; encoder frames, NVENC preference, the torch path end to end."""

from __future__ import annotations

from fractions import Fraction

import av
import numpy as np
import pytest
import torch
from skimage import data

from mono2stereo_conv.config import build_config
from mono2stereo_conv.engine import convert_file
from mono2stereo_conv.io.segments import EncodeSettings, SegmentEncoder, yuv420p_frame
from mono2stereo_conv.torchpath.colour import PYAV_COLORSPACE, pad_even, rgb_to_yuv420p
from mono2stereo_conv.torchpath.output import encoder_opens, prefer_nvenc

from media import depth_ramp, make_depth_video, make_video


def _swscale(rgb: np.ndarray, matrix: str) -> np.ndarray:
    frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
    return frame.reformat(format="yuv420p", dst_colorspace=PYAV_COLORSPACE[matrix], dst_color_range="MPEG").to_ndarray()


def _images():
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:48, 0:66]
    smooth = np.stack([(xx * 3.7) % 256, (yy * 5.1) % 256, (xx + yy) * 1.9 % 256], -1).astype(np.uint8)
    left = data.stereo_motorcycle()[0][:120, :200]
    return {"noise": rng.integers(0, 256, (36, 50, 3), dtype=np.uint8), "smooth": smooth,
            "motorcycle": np.ascontiguousarray(left), "red": np.full((8, 8, 3), (255, 0, 0), np.uint8)}


@pytest.mark.parametrize("matrix", ["bt709", "bt601"])
@pytest.mark.parametrize("name", ["noise", "smooth", "motorcycle", "red"])
def test_yuv420p_equals_swscale(matrix, name):
    rgb = _images()[name]
    expected = _swscale(rgb, matrix)
    got = rgb_to_yuv420p(torch.from_numpy(rgb), matrix).numpy()
    assert got.shape == expected.shape == (rgb.shape[0] * 3 // 2, rgb.shape[1])
    assert np.abs(got.astype(int) - expected).max() <= 1
    if name == "noise":  # the other matrix is measurably different: the check can fail
        other = "bt601" if matrix == "bt709" else "bt709"
        assert np.abs(rgb_to_yuv420p(torch.from_numpy(rgb), other).numpy().astype(int) - expected).max() > 3


def test_yuv420p_limited_range_extremes():
    rgb = torch.tensor([[[0, 0, 0], [255, 255, 255]], [[0, 0, 0], [255, 255, 255]]], dtype=torch.uint8)
    out = rgb_to_yuv420p(rgb, "bt709")
    assert out[:2].flatten().tolist() == [16, 235, 16, 235]
    assert out[2:].flatten().tolist() == [128, 128]


def test_yuv420p_rejects_odd_sizes_and_pad_even_repeats_edges():
    with pytest.raises(ValueError, match="even"):
        rgb_to_yuv420p(torch.zeros(3, 4, 3, dtype=torch.uint8))
    img = torch.arange(3 * 5 * 3, dtype=torch.uint8).view(3, 5, 3)
    padded = pad_even(img)
    assert padded.shape == (4, 6, 3)
    assert torch.equal(padded[3, :5], img[2]) and torch.equal(padded[:3, 5], img[:, 4])


def test_yuv_frames_encode_as_given(tmp_path):
    rgb = _images()["smooth"]
    settings = EncodeSettings(codec="libx264", crf=0, preset="ultrafast", pix_fmt="yuv420p", width=66, height=48,
                              time_base=Fraction(1, 25), rate=Fraction(25))
    planes = rgb_to_yuv420p(torch.from_numpy(rgb), "bt709").numpy()
    frame = yuv420p_frame(planes, "bt709")
    assert (frame.format.name, frame.width, frame.height) == ("yuv420p", 66, 48)
    assert (frame.colorspace, frame.color_range) == (1, 1)  # AVCOL_SPC_BT709, AVCOL_RANGE_MPEG
    enc = SegmentEncoder(tmp_path / "seg.mkv", settings)
    for pts in range(3):
        enc.encode([yuv420p_frame(planes, "bt709")], pts)
    enc.close()
    with av.open(str(tmp_path / "seg.mkv")) as c:
        decoded = [f.to_ndarray() for f in c.decode(video=0)]
    assert len(decoded) == 3
    np.testing.assert_array_equal(decoded[0], planes)  # crf 0: lossless, no second conversion on the way
    with pytest.raises(ValueError, match="matrix"):
        yuv420p_frame(planes, "bt2020")


@pytest.mark.cuda  # runs everywhere; on a GPU machine its NVENC branch is the one taken
def test_encoder_opens_and_nvenc_preference():
    assert encoder_opens("libx264", 64, 48) is None
    settings = EncodeSettings(codec="libx264", crf=18, preset="fast", pix_fmt="yuv420p", width=256, height=128,
                              time_base=Fraction(1, 25), rate=Fraction(25))
    assert prefer_nvenc(settings, torch.device("cpu")) == (settings, None)  # the CPU keeps the software encoder
    nvenc_reason = encoder_opens("h264_nvenc", 256, 128)
    chosen, warning = prefer_nvenc(settings, torch.device("cuda"))
    if nvenc_reason is None:
        assert chosen.codec == "h264_nvenc" and warning is None
    else:  # no GPU / driver here: the software encoder stays and the warning says so
        assert chosen == settings
        assert "h264_nvenc" in warning and "libx264" in warning
    svt = EncodeSettings(codec="libsvtav1", crf=30, preset="fast", pix_fmt="yuv420p", width=256, height=128,
                         time_base=Fraction(1, 25), rate=Fraction(25))
    assert prefer_nvenc(svt, torch.device("cuda")) == (svt, None)  # no NVENC twin


def _convert(tmp_path, backend, layout="sbs-full", device="cpu"):
    src = tmp_path / "in.mp4"
    depth = tmp_path / "depth.mkv"
    if not src.exists():
        make_video(src, n_frames=8, width=64, height=48)
        make_depth_video(depth, depth_ramp(64, 48, 8))
    cfg = build_config(overrides={
        "depth": {"source": "file", "path": str(depth)}, "temporal": {"window": 3}, "device": device,
        "synthesis": {"backend": backend},
        "output": {"codec": "libx264", "preset": "ultrafast", "crf": 0, "segment_frames": 3, "layout": layout}})
    dst = tmp_path / f"out_{device}_{backend}_{layout}.mkv"
    report = convert_file(src, dst, cfg, progress=False)
    assert report.status == "ok", report.message
    with av.open(str(dst)) as c:
        return [f.to_ndarray() for f in c.decode(video=0)]


@pytest.mark.parametrize("layout", ["sbs-full", "tb-half", "two-stream"])
def test_engine_torch_backend_equals_numpy(tmp_path, layout):
    """Losslessly encoded (crf 0) SD output: the YUV planes of both paths agree within one level (BT.601 both)."""
    numpy_frames = _convert(tmp_path, "numpy", layout)
    torch_frames = _convert(tmp_path, "torch", layout)
    assert len(torch_frames) == len(numpy_frames) == 8
    for a, b in zip(numpy_frames, torch_frames, strict=True):
        assert a.shape == b.shape
        assert np.abs(a.astype(int) - b).max() <= 1
