"""Every ``m2s`` command run as a user runs it: a subprocess of the entry point (``python -m mono2stereo_conv.cli``,
i.e. ``mono2stereo_conv.cli:main``), default options, progress bars on and writing to a pipe, the default depth
source (StereoVGGT, the shipped spec with the tiny ``[architecture]`` table, checkpoints in the upstream formats
through the production loading path) and the default temporal window (24 frames; the input is longer).

Inputs are made by FFmpeg's encoders and muxers; outputs are read back by ffprobe. ``m2s weights download`` fetches
from a local stand-in for the Hub (``tests/fake_hub.py``, ``HF_ENDPOINT``) through ``huggingface_hub`` unchanged.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from corpus import ffmpeg, ffprobe_exe, lavfi_audio, lavfi_video
from fake_hub import FakeHub
from tiny_specs import tiny_spec, write_tiny_weights

from mono2stereo_conv import weights

FRAMES = 30  # more than the default temporal window (24): the look-ahead fills and drains
W, H = 64, 48


def m2s(args, env, *, code=0, timeout=300):
    """Run ``m2s ARGS`` in a fresh process (stdout and stderr are pipes); check its exit code."""
    proc = subprocess.run([sys.executable, "-m", "mono2stereo_conv.cli", *map(str, args)], env=env,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == code, f"exit {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    return proc


def bar_shown(stderr: str, total: int, unit: str) -> bool:
    """A tqdm bar of ``total`` ``unit``s was drawn (tqdm's ``n/total [elapsed<eta, rate unit/s]`` text)."""
    return re.search(rf"\d+/{total} \[[^\]]*{unit}/s\]", stderr) is not None or \
        re.search(rf"\d+/{total} \[[^\]]*s/{unit}\]", stderr) is not None


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """(weights folder, spec path) of the tiny StereoVGGT, written once for the module."""
    root = tmp_path_factory.mktemp("tiny-model")
    return write_tiny_weights(root / "weights"), tiny_spec(root / "specs", "stereovggt")


@pytest.fixture()
def model_env(progress_env, tiny_model):
    """A user's environment with the tiny checkpoints as the weights folder (they lack the released sizes)."""
    weights_dir, _ = tiny_model
    return {**progress_env, "M2S_WEIGHTS_DIR": str(weights_dir), "M2S_SKIP_VERIFY": "1"}


@pytest.fixture(scope="module")
def film(tmp_path_factory) -> Path:
    """1.25 s of FFmpeg's testsrc2 at 24 fps (30 frames, 64x48, H.264) with an AAC tone, in MP4."""
    path = tmp_path_factory.mktemp("film") / "film.mp4"
    ffmpeg(*lavfi_video(f"{W}x{H}", "24", FRAMES / 24), *lavfi_audio(FRAMES / 24), "-c:v", "libx264",
           "-pix_fmt", "yuv420p", "-c:a", "aac", "-shortest", str(path))
    return path


def probe(path: Path) -> dict:
    out = subprocess.run([ffprobe_exe(), "-v", "error", "-count_frames", "-show_streams", "-of", "json", str(path)],
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out)


def decode(path: Path, width: int) -> np.ndarray:
    """Every frame of ``path`` as RGB int (FFmpeg decodes; no frame dropped or repeated)."""
    raw = subprocess.run(["ffmpeg", "-v", "error", "-i", str(path), "-fps_mode", "passthrough", "-f", "rawvideo",
                          "-pix_fmt", "rgb24", "-"], capture_output=True, check=True).stdout
    return np.frombuffer(raw, np.uint8).reshape(-1, H, width, 3).astype(int)


def test_convert_with_every_default(film, tmp_path, model_env, tiny_model):
    """``m2s convert FILM -o OUT.mkv --pipeline TINY``: StereoVGGT depth, sbs-full, x264, the default window and
    segment size, the bar on; the output has every frame, the audio, and a right view the depth moved."""
    out = tmp_path / "out.mkv"
    proc = m2s(["convert", film, "-o", out, "--pipeline", tiny_model[1]], model_env)
    assert bar_shown(proc.stderr, FRAMES, "frame"), proc.stderr
    assert f"OK      {film} -> {out} ({FRAMES} frames" in proc.stdout
    streams = {s["codec_type"]: s for s in probe(out)["streams"]}
    video = streams["video"]
    assert (video["width"], video["height"], int(video["nb_read_frames"])) == (2 * W, H, FRAMES)
    assert streams["audio"]["codec_name"] == "aac"
    views = decode(out, 2 * W)
    source = decode(film, W)
    left, right = views[:, :, :W], views[:, :, W:]
    # the default keeps the input as the left eye (up to the codec's noise); the right eye is synthesised (the
    # random tiny model's depth is nearly flat, so the shifts are small: a copy of the left view would give ~0)
    assert np.abs(left - source).mean() < 6
    assert np.abs(right - left).mean() > 0.4

def test_preview_with_every_default(film, tmp_path, model_env, tiny_model):
    from PIL import Image

    out = tmp_path / "p.png"
    proc = m2s(["preview", film, "--at", "1.0", "-o", out, "--pipeline", tiny_model[1]], model_env)
    assert proc.stdout.strip() == f"wrote {out}"
    with Image.open(out) as image:
        assert image.format == "PNG" and image.width > 2 * W


def test_presets_list_and_show(progress_env):
    listed = m2s(["presets"], progress_env).stdout.splitlines()
    names = [line.split()[0] for line in listed]
    assert names == sorted(p.stem for p in (Path(__file__).parents[1] / "presets").glob("*.toml"))
    assert all(len(line.split(None, 1)) == 2 for line in listed)  # every preset has its description
    shown = m2s(["presets", "quality"], progress_env).stdout
    assert shown.strip() == (Path(__file__).parents[1] / "presets" / "quality.toml").read_text().strip()


@pytest.mark.parametrize("task", ["conversion", "disparity", "structure", "fov"])
def test_eval_through_main_with_the_model(task, tmp_path, model_env, tiny_model):
    """``m2s eval TASK DATASET --pipeline TINY``: the model runs on every sample; the JSON has one row each."""
    from test_eval_datasets import WRITERS

    root = WRITERS["middlebury2014"](tmp_path / "mb")
    out = tmp_path / "e.json"
    m2s(["eval", task, root, "--pipeline", tiny_model[1], "--json", out], model_env)
    method = json.loads(out.read_text())["methods"][0]
    assert method["method"] == "stereovggt" and len(method["samples"]) == 2
    assert method["summary"]["samples"] == 2


def test_weights_download_list_verify_merge_from_a_hub(tmp_path, progress_env, tiny_model):
    """``m2s weights download`` through ``huggingface_hub`` from a local Hub: the licence line and the bar show,
    the files land in the HF cache, ``list`` finds them there, ``verify`` (no argument: every local copy) says OK
    or FAILED per file, and ``merge`` (no argument) merges the downloaded encoders."""
    weights_dir, _ = tiny_model
    vggt, moge, vae = (weights.REGISTRY[k] for k in ("vggt-1b", "moge-2-vitl-normal", "sd2-vae-config"))
    files = {(e.repo_id, e.filename): (weights_dir / e.repo_id / e.filename).read_bytes() for e in (vggt, moge)}
    files[(vae.repo_id, vae.filename)] = b'{"_class_name": "AutoencoderKL"}'
    with FakeHub(files) as hub:
        env = {**progress_env, "HF_HUB_OFFLINE": "0", "HF_ENDPOINT": hub.endpoint}
        env.pop("M2S_WEIGHTS_DIR", None)
        # the tiny checkpoints do not have the released sizes: size checks off for them
        got = m2s(["weights", "download", "vggt-1b", "moge-2-vitl-normal"], {**env, "M2S_SKIP_VERIFY": "1"})
        config = m2s(["weights", "download", "sd2-vae-config"], env)
    for entry in (vggt, moge):
        assert f"Downloading {entry.repo_id}/{entry.filename} @ {entry.revision} (" in got.stderr
        assert f"licence: {entry.license}" in got.stderr
    assert re.search(r"model\.pt: +100%\|[^\n\r]*\| [\d.]+[kM]?/[\d.]+[kM]?B? \[", got.stderr), got.stderr
    paths = [Path(line) for line in got.stdout.splitlines()]
    hub_cache = Path(env["HF_HOME"]) / "hub"
    assert [p.read_bytes() for p in paths] == [files[(vggt.repo_id, vggt.filename)], files[(moge.repo_id,
                                                                                               moge.filename)]]
    assert all(hub_cache in p.parents for p in paths)
    assert Path(config.stdout.strip()).read_bytes() == files[(vae.repo_id, vae.filename)]

    offline = {**progress_env, "HF_HUB_OFFLINE": "1"}
    offline.pop("M2S_WEIGHTS_DIR", None)
    listed = m2s(["weights", "list"], offline).stdout
    for entry, path in zip((vggt, moge), paths, strict=True):
        assert re.search(rf"^{re.escape(entry.key)} .*\n +-> {re.escape(str(path))}$", listed, re.M), listed
    verified = m2s(["weights", "verify"], offline, code=2).stdout  # the tiny MoGe-2 lacks the released size
    assert f"sd2-vae-config: OK (present (no reference)) {config.stdout.strip()}" in verified
    assert f"vggt-1b: OK (present (no reference)) {paths[0]}" in verified  # the registry knows no size for it
    assert f"moge-2-vitl-normal: FAILED - moge-2-vitl-normal: {paths[1]} has " in verified
    assert f"expected {moge.size_bytes:,}" in verified
    assert "MISSING" not in verified  # no argument: only what is found locally is checked
    merged = m2s(["merge"], {**offline, "M2S_SKIP_VERIFY": "1"})
    said = re.match(r"merged \(emwm\): (\d+) layers, lambda_vggt ([\d.]+)\.\.([\d.]+), encoder ", merged.stderr)
    report = json.loads(Path(merged.stdout.strip()).read_text())
    lambdas = [layer["lambda_vggt"] for layer in report["layers"]]
    assert said and int(said[1]) == len(lambdas) > 0, merged.stderr
    assert (float(said[2]), float(said[3])) == (round(min(lambdas), 4), round(max(lambdas), 4))
    assert m2s(["merge"], {**offline, "M2S_SKIP_VERIFY": "1"}).stderr.startswith("cached (emwm)")


def test_depth_with_every_default(film, tmp_path, model_env, tiny_model):
    """``m2s depth FILM -o D.mkv``: StereoVGGT depth of every frame with the bar on, as a 16-bit FFV1 video that
    ``m2s convert --depth`` reads back. (Before issue 18's fix its bar yielded tqdm's ``True`` in place of a frame on
    each redraw: this test failed with an AttributeError.)"""
    out = tmp_path / "d.mkv"
    proc = m2s(["depth", film, "-o", out, "--pipeline", tiny_model[1]], model_env)
    assert bar_shown(proc.stderr, FRAMES, "frame"), proc.stderr
    assert proc.stdout.strip() == f"OK      {film} -> {out} ({FRAMES} depth frames)"
    video = probe(out)["streams"][0]
    assert video["codec_name"] == "ffv1"  # at the model's resolution (the source's raw output)
    assert int(video["nb_read_frames"]) == FRAMES and video["pix_fmt"].startswith("gray16")
    converted = tmp_path / "c.mkv"
    reused = m2s(["convert", film, "--depth", out, "-o", converted], model_env)
    assert f"OK      {film} -> {converted} ({FRAMES} frames" in reused.stdout
