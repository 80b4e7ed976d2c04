"""The GPU path, run whenever a CUDA device is present (``python -m pytest -m cuda`` checks it in one command):
the torch backend on CUDA against the numpy path, the models' low precision (autocast) on the device, the NVENC
preference, and ``m2s convert`` with every default (device auto = the GPU, backend auto = torch, StereoVGGT).

Without a CUDA device each test is skipped with the reason below (counted in pytest's ``-ra`` summary).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import torch
from test_torch_path_colour import _convert

pytestmark = [pytest.mark.cuda,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device: the GPU path is not run")]


@pytest.mark.parametrize("layout", ["sbs-full", "tb-half", "anaglyph"])
def test_torch_backend_on_cuda_matches_numpy(tmp_path, layout):
    """Warp, fill, packing and colour conversion on the GPU: the lossless output is the CPU path's within a level."""
    numpy_frames = _convert(tmp_path, "numpy", layout)
    cuda_frames = _convert(tmp_path, "torch", layout, device="cuda")
    assert len(cuda_frames) == len(numpy_frames) == 8
    for a, b in zip(numpy_frames, cuda_frames, strict=True):
        assert a.shape == b.shape and np.abs(a.astype(int) - b).max() <= 1


def test_low_precision_and_nvenc_on_the_gpu():
    from mono2stereo_conv.devices import low_precision_dtype, resolve_device
    from mono2stereo_conv.io.segments import EncodeSettings
    from mono2stereo_conv.torchpath.output import encoder_opens, prefer_nvenc

    device = resolve_device("auto")
    assert device.type == "cuda"
    major, _ = torch.cuda.get_device_capability(device)
    assert low_precision_dtype(device) == (torch.bfloat16 if major >= 8 else torch.float16)
    settings = EncodeSettings(codec="libx264", crf=18, preset="fast", pix_fmt="yuv420p", width=256, height=128,
                              time_base=Fraction(1, 25), rate=Fraction(25))
    chosen, warning = prefer_nvenc(settings, device)
    reason = encoder_opens("h264_nvenc", 256, 128)
    if reason is None:  # an FFmpeg with NVENC and a driver: the GPU encoder is chosen, silently
        assert chosen.codec == "h264_nvenc" and warning is None
    else:
        assert chosen == settings and "h264_nvenc" in warning


def test_convert_with_every_default_on_the_gpu(tmp_path, progress_env):
    """``m2s convert`` with no device or backend option picks the GPU; the tiny StereoVGGT runs there in its low
    precision; the output has every frame."""
    import json
    import subprocess
    import sys

    from corpus import ffmpeg, ffprobe_exe, lavfi_video
    from tiny_specs import tiny_spec, write_tiny_weights

    weights_dir = write_tiny_weights(tmp_path / "weights")
    spec = tiny_spec(tmp_path / "specs", "stereovggt")
    src = tmp_path / "film.mp4"
    ffmpeg(*lavfi_video("64x48", "24", 30 / 24), "-c:v", "libx264", "-pix_fmt", "yuv420p", str(src))
    env = {**progress_env, "M2S_WEIGHTS_DIR": str(weights_dir), "M2S_SKIP_VERIFY": "1"}
    out = tmp_path / "out.mkv"
    proc = subprocess.run([sys.executable, "-m", "mono2stereo_conv.cli", "-v", "convert", str(src), "-o", str(out),
                           "--pipeline", str(spec)], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    probe = json.loads(subprocess.run([ffprobe_exe(), "-v", "error", "-count_frames", "-show_streams", "-of",
                                       "json", str(out)], capture_output=True, text=True, check=True).stdout)
    video = probe["streams"][0]
    assert (video["width"], video["height"], int(video["nb_read_frames"])) == (128, 48, 30)
