"""``m2s preview``: one frame with convert's settings, as a PNG, on a tiny clip and on an image."""

from __future__ import annotations

import cv2
import numpy as np
from click.testing import CliRunner

from mono2stereo_conv import build_config
from mono2stereo_conv.cli import main
from mono2stereo_conv.preview import render_frame

from media import depth_ramp, make_depth_video, make_video, pattern

W, H = 96, 64


def _png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_preview_of_a_clip_and_of_an_image(tmp_path):
    clip, depth = tmp_path / "clip.mp4", tmp_path / "d.mkv"
    make_video(clip, n_frames=12, width=W, height=H, audio=False)
    make_depth_video(depth, depth_ramp(W, H, 12))
    out = tmp_path / "p.png"
    common = ["--device", "cpu", "-o", str(out)]
    r = CliRunner().invoke(main, ["preview", str(clip), "--at", "0.2", "--depth", str(depth), *common])
    assert r.exit_code == 0, r.output
    width, height = _png_size(out)
    assert width >= 600 and height >= 400
    image, depth_image = tmp_path / "i.png", tmp_path / "di.png"
    cv2.imwrite(str(image), pattern(0, W, H)[..., ::-1])
    cv2.imwrite(str(depth_image), depth_ramp(W, H, 1)[0])
    r = CliRunner().invoke(main, ["preview", str(image), "--depth", str(depth_image), "--layout", "sbs-half", *common])
    assert r.exit_code == 0, r.output
    # options that do not apply, and bad requests, are one-line errors
    r = CliRunner().invoke(main, ["preview", str(image), "--at", "1", "--depth", str(depth_image), *common])
    assert r.exit_code != 0 and "applies to videos" in r.output
    r = CliRunner().invoke(main, ["preview", str(clip), "--at", "60", "--depth", str(depth), *common])
    assert r.exit_code != 0 and "past the end" in r.output
    r = CliRunner().invoke(main, ["preview", str(clip), "--depth", str(depth), "--baseline", "0.1", *common])
    assert r.exit_code == 2 and "applies only in prior mode" in r.output
    r = CliRunner().invoke(main, ["preview", str(clip), "--depth", str(depth), "--device", "cpu", "-o", "x.jpg"])
    assert r.exit_code == 2 and "PNG" in r.output


def _converted(clip, cfg) -> list:
    """Every frame of ``clip`` as ``m2s convert`` renders it before packing (the same converter, from the start)."""
    from mono2stereo_conv.converter import StereoConverter
    from mono2stereo_conv.io.reader import open_input

    reader = open_input(clip)
    try:
        converter = StereoConverter(cfg)
        converter.start(reader.info)
        return list(converter.process(reader.frames()))
    finally:
        reader.close()


def test_preview_frame_is_the_conversions_frame(tmp_path):
    """At a shot's first frame (and at the start) the preview is exactly the conversion's frame of that time:
    the same pair and disparity, to the level. (Elsewhere only the EMA's memory of earlier frames differs.)"""
    clip, depth = tmp_path / "clip.mp4", tmp_path / "d.mkv"
    make_video(clip, n_frames=36, width=W, height=H, audio=False, cut_at=12)
    maps = depth_ramp(W, H, 36)
    maps[12:] = [np.ascontiguousarray(m[:, ::-1]) for m in maps[12:]]  # another scene after the cut
    make_depth_video(depth, maps)
    cfg = build_config(overrides={"depth": {"source": "file", "path": str(depth)}, "device": "cpu"})
    converted = _converted(clip, cfg)
    assert len(converted) == 36
    for at, index in ((0.0, 0), (0.5, 12)):
        frame = render_frame(clip, cfg, at=at)
        same = converted[index]
        assert abs(frame.time - float(same.frame.time)) < 1e-9
        np.testing.assert_array_equal(frame.left, same.left)
        np.testing.assert_array_equal(frame.right, same.right)
        np.testing.assert_array_equal(frame.disparity, same.disparity)
    assert not np.array_equal(converted[12].right, converted[11].right)
    frame = render_frame(clip, cfg, at=0.25)
    assert abs(frame.time - 0.25) < 1 / 24 + 1e-9
    assert frame.left.shape == frame.right.shape == (H, W, 3)
    d = frame.disparity
    assert d.max() <= frame.front_px + 1e-4 and d.min() >= -frame.behind_px - 1e-4
    assert abs(float((d < 0).mean()) - 2 / 3) < 0.05  # the comfort model's screen plane
    assert not np.array_equal(frame.left, frame.right)
