"""The floating window on synthetic scenes of known depth: violations removed, no mask where nothing touches,
a bounded rate of change, every layout, both backends, resume."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from skimage import data

from mono2stereo_conv import StereoConverter, build_config
from mono2stereo_conv.depth.file_source import ArrayDepthSource
from mono2stereo_conv.layouts import get as get_layout
from mono2stereo_conv.layouts import names as layout_names
from mono2stereo_conv.config import StereoConfig, WindowConfig
from mono2stereo_conv.stages.window import apply_window, lookahead_frames, window_widths

W, H = 320, 90
FPS = 24.0  # the Python API's frame rate
SHOT_A, SHOT_B = 140, 40  # the object through both edges; then a shot where nothing touches an edge
ENTER = 50  # the box's first frame at the left edge
VIOLATION_PX = 2.0  # content with at least this crossed disparity touching an unmasked edge is a violation


def _picture(image: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(cv2.resize(image, (W, H), interpolation=cv2.INTER_AREA))


def scene(i: int) -> tuple[np.ndarray, np.ndarray]:
    """(frame, relative disparity) of frame ``i``: a flat wall (on the screen after the comfort model) and a near
    box 40 px wide that enters through the left edge, leaves it, then enters and leaves through the right edge;
    after a cut, a shot with the box in the middle only."""
    rgb = _picture(data.astronaut() if i < SHOT_A else data.coffee())
    depth = np.full((H, W), 0.2, np.float32)
    if i < SHOT_A:  # the box enters at frame ENTER, is half in by 60, gone by 80; the right edge 90..130
        if i < 85:
            x0 = -40 + min(max(i - ENTER, 0), 10) * 2 - max(i - 65, 0) * 3
        else:
            x0 = W - min(max(i - 90, 0), 20) * 2 + max(i - 110, 0) * 3
        depth[20:70, max(0, x0):max(0, min(W, x0 + 40))] = 0.9
    else:
        depth[30:60, 140:180] = 0.9
    return rgb, depth


def convert(**overrides):
    """Every output of the scene through the Python API (torch on the CPU with ``backend="torch"``)."""
    frames, maps = zip(*(scene(i) for i in range(SHOT_A + SHOT_B)), strict=True)
    cfg = build_config(overrides={"device": "cpu", **overrides})
    conv = StereoConverter(cfg, depth_source=ArrayDepthSource(maps))
    return [out for out in conv.convert(frames)], conv


def edge_disparity(disparity: np.ndarray) -> tuple[float, float]:
    """Largest crossed disparity on the outermost column of each edge (left-view pixels)."""
    return float(disparity[:, 0].max()), float(disparity[:, -1].max())


def violations(outs) -> int:
    count = 0
    for out in outs:
        widths = window_widths(out.state)
        count += any(d >= VIOLATION_PX and w < d for d, w in zip(edge_disparity(out.disparity), widths, strict=True))
    return count


@pytest.fixture(scope="module")
def auto_run():
    return convert()


def test_the_window_removes_every_edge_violation(auto_run):
    outs, conv = auto_run
    off, _ = convert(window={"floating": "off"})
    before, after = violations(off), violations(outs)
    touching = [i for i, o in enumerate(outs) if max(edge_disparity(o.disparity)) >= VIOLATION_PX]
    print(f"violations without the window {before}, with auto {after}; frames touched {touching[0]}..{touching[-1]}")
    assert before > 20 and after == 0
    assert all(window_widths(o.state) == (0.0, 0.0) for o in off)
    assert not conv.notices()  # the default front limit never needs more than the cap


def test_which_eye_is_masked_and_the_pixels_are_black(auto_run):
    outs, _ = auto_run
    left_only = next(o for o in outs if window_widths(o.state)[0] >= 3 and window_widths(o.state)[1] == 0)
    right_only = next(o for o in outs if window_widths(o.state)[1] >= 3 and window_widths(o.state)[0] == 0)
    wl = int(window_widths(left_only.state)[0])
    # the left edge: a band over the LEFT eye's left edge (the window's edge then has crossed disparity w)
    assert (left_only.left[:, :wl] == 0).all() and left_only.right[:, :wl].max() > 0
    assert left_only.left[:, wl + 1:].max() > 0
    wr = int(window_widths(right_only.state)[1])
    assert (right_only.right[:, W - wr:] == 0).all() and right_only.left[:, W - wr:].max() > 0


def test_no_mask_where_nothing_touches_and_a_bounded_rate(auto_run):
    outs, _ = auto_run
    widths = np.array([window_widths(o.state) for o in outs])
    assert (widths[SHOT_A:] == 0).all()  # the box in the middle: no band at all
    ahead = lookahead_frames(WindowConfig(), StereoConfig(), FPS)
    assert (widths[:ENTER - ahead] == 0).all() and widths[ENTER, 0] > 0  # the band rises ahead of the box
    step = np.abs(np.diff(widths[:SHOT_A], axis=0)).max()
    per_second = step * FPS / W * 100
    print(f"largest width {widths.max():.2f} px; largest change {per_second:.3f} % of the width per second")
    assert per_second <= 1.0 + 1e-9 and widths.max() > VIOLATION_PX
    # released gradually: after the box has left the left edge the band narrows over several frames
    left = widths[:85, 0]
    peak = int(np.flatnonzero(left == left.max())[-1])  # the last frame at the widest
    assert 0 < left[peak + 5] < left[peak]


def test_torch_path_on_the_cpu_equals_numpy_within_one_level(auto_run):
    outs, _ = auto_run
    torch_outs, _ = convert(synthesis={"backend": "torch"})
    widths = np.array([window_widths(o.state) for o in torch_outs])
    assert np.abs(widths - np.array([window_widths(o.state) for o in outs])).max() <= 1e-4
    for a, b in zip(outs, torch_outs, strict=True):
        for x, y in ((a.left, b.left), (a.right, b.right)):
            assert np.abs(x.astype(int) - y.astype(int)).max() <= 1
    masked = next(o for o in torch_outs if window_widths(o.state)[0] >= 3)
    assert (masked.left[:, :3] == 0).all()


def test_resume_from_any_frame_state_is_exact(auto_run):
    """Continuing the stage from a record's state (what a segment stores) gives the uninterrupted widths."""
    outs, _ = auto_run
    cut = 70  # inside the left-edge excursion, the band narrowing
    frames, maps = zip(*(scene(i) for i in range(SHOT_A + SHOT_B)), strict=True)
    from mono2stereo_conv.io.reader import Frame, SourceInfo

    conv = StereoConverter(build_config(overrides={"device": "cpu"}), depth_source=ArrayDepthSource(maps[cut:]))
    conv.start(SourceInfo(path="<frames>", width=W, height=H, frame_count=None, fps=None, time_base=None))
    rest = [o for o in conv.process((Frame(rgb=f, index=cut + i) for i, f in enumerate(frames[cut:])),
                                    outs[cut - 1].state)]
    assert [o.state["window"] for o in rest] == [o.state["window"] for o in outs[cut:]]
    assert all(np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
               for a, b in zip(rest, outs[cut:], strict=True))


@pytest.mark.parametrize("layout", layout_names())
def test_every_layout_carries_the_bands(auto_run, layout):
    outs, _ = auto_run
    out = next(o for o in outs if window_widths(o.state)[0] >= 3)
    unmasked_left = out.left.copy()
    unmasked_left[:, :4] = 255
    plain = get_layout(layout).configured(build_config().output).pack(unmasked_left, out.right)
    packed = get_layout(layout).configured(build_config().output).pack(out.left, out.right)
    assert len(packed) == len(plain)
    assert any(not np.array_equal(p, q) for p, q in zip(packed, plain, strict=True))


def test_fractional_widths_darken_one_column_in_part():
    view = np.full((4, 10, 3), 200, np.uint8)
    left, right = apply_window(view, view, (2.25, 1.5))
    assert (left[:, :2] == 0).all() and (left[:, 2] == 150).all() and (left[:, 3:] == 200).all()
    assert (right[:, 9] == 0).all() and (right[:, 8] == 100).all() and (right[:, :8] == 200).all()
    assert (view == 200).all()  # the input is not changed


def test_m2s_convert_with_default_options_masks_the_left_eye(tmp_path, monkeypatch):
    """The way users run it: `m2s convert IN -o OUT --depth D` with the defaults and the progress bar on; the
    output read back by FFmpeg (PyAV)."""
    from click.testing import CliRunner
    from media import decoded_frames, make_depth_video, make_video

    from mono2stereo_conv.cli import main

    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    n, w, h = 24, 320, 96
    src, depth = tmp_path / "in.mp4", tmp_path / "d.mkv"
    make_video(src, n_frames=n, width=w, height=h, audio=False)
    near_left = np.full((h, w), 50, np.uint8)
    near_left[20:80, :60] = 230  # a near box cut by the left edge in every frame
    make_depth_video(depth, [near_left] * n)
    outs = {}
    for mode in ("auto", "off"):
        args = ["convert", str(src), "-o", str(tmp_path / f"{mode}.mkv"), "--depth", str(depth)]
        result = CliRunner().invoke(main, args + ([] if mode == "auto" else ["--floating-window", "off"]))
        assert result.exit_code == 0, result.output
        outs[mode] = decoded_frames(tmp_path / f"{mode}.mkv")
    auto, off = np.stack(outs["auto"]).astype(int), np.stack(outs["off"]).astype(int)
    assert auto.shape == (n, h, 2 * w, 3)
    band = auto[:, 20:80, :2]  # the left eye's outermost columns beside the box (one 4:2:0 chroma pair)
    print(f"band: mean {band.mean():.2f}, max {band.max()}; without the window {off[:, 20:80, :2].mean():.1f}")
    assert band.mean() < 3 and np.percentile(band, 99) <= 16 and off[:, 20:80, :2].mean() > 60
    # the rest of both eyes differs by the lossy encoding only (crf 18), the right eye's left edge is not masked
    assert np.abs(auto[:, :, 8:w] - off[:, :, 8:w]).mean() < 8 and np.abs(auto[:, :, w:] - off[:, :, w:]).mean() < 8
    assert auto[:, 20:80, w:w + 2].mean() > 60
