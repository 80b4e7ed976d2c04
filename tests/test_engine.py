"""End-to-end conversion with the precomputed-depth source: timing, audio, layouts, metadata, errors."""

from __future__ import annotations

import av
import numpy as np
import pytest

from mono2stereo_conv.config import build_config, merge
from mono2stereo_conv.engine import convert_file
from mono2stereo_conv.errors import ConfigError

from media import decoded_frames, depth_ramp, first_times, make_depth_video, make_video, packet_payloads, relative_pts, video_pts

W, H = 64, 48


def _cfg(depth, **output):
    out = {"codec": "libx264", "preset": "ultrafast", "crf": 12, "segment_frames": 5}
    out.update(output)
    return build_config(overrides={"depth": {"source": "file", "path": str(depth)},
                                   "temporal": {"window": 3}, "output": out, "device": "cpu"})


@pytest.fixture()
def clip(tmp_path):
    src = tmp_path / "in.mp4"
    make_video(src, n_frames=12, width=W, height=H, audio=True)
    depth = tmp_path / "depth.mkv"
    make_depth_video(depth, depth_ramp(W, H, 12))
    return src, depth


@pytest.mark.parametrize("ext", [".mkv", ".mp4"])
def test_frames_timestamps_and_audio_preserved(clip, tmp_path, ext):
    src, depth = clip
    dst = tmp_path / f"out{ext}"
    # "medium" uses B-frames: segment joints then start with packets whose DTS precede their PTS
    rep = convert_file(src, dst, _cfg(depth, preset="medium"), progress=False)
    assert rep.status == "ok", rep.message
    assert rep.frames == 12
    assert dst.exists() and not (tmp_path / f".out{ext}.m2s-work").exists()
    assert len(video_pts(dst)) == 12
    np.testing.assert_allclose(relative_pts(dst), relative_pts(src), atol=1e-3)
    (v_out, a_out), (v_src, a_src) = first_times(dst), first_times(src)
    assert abs((v_out - a_out) - (v_src - a_src)) < 1e-3  # audio/video sync kept
    assert packet_payloads(dst, "audio") == packet_payloads(src, "audio")
    with av.open(str(dst)) as c:
        vs = c.streams.video[0]
        assert (vs.codec_context.width, vs.codec_context.height) == (2 * W, H)
    assert abs(_audio_extent(dst) - _audio_extent(src)) < 1 / 24  # the whole soundtrack, as long as the source's


def _audio_extent(path) -> float:
    """Seconds from the first audio packet's start to the last one's end, as demuxed (always known, unlike the
    stream's optional duration field)."""
    with av.open(str(path)) as c:
        packets = [p for p in c.demux(c.streams.audio[0]) if p.pts is not None and p.size]
    assert packets, f"{path}: no audio packets"
    first, last = min(packets, key=lambda p: p.pts), max(packets, key=lambda p: p.pts)
    return float((last.pts + last.duration - first.pts) * last.time_base)

def test_vfr_timestamps_preserved(tmp_path):
    src = tmp_path / "vfr.mkv"
    make_video(src, n_frames=10, width=W, height=H, audio=False, vfr=True)
    depth = tmp_path / "d.mkv"
    make_depth_video(depth, depth_ramp(W, H, 10))
    dst = tmp_path / "out.mkv"
    rep = convert_file(src, dst, _cfg(depth), progress=False)
    assert rep.status == "ok", rep.message
    got, want = video_pts(dst), video_pts(src)
    assert len(got) == len(want) == 10
    assert len(set(np.round(np.diff(want), 3))) > 1  # the source really is variable-rate
    np.testing.assert_allclose(np.array(got) - got[0], np.array(want) - want[0], atol=1e-3)


def test_subtitles_copied_to_mkv_and_reported_for_mp4(tmp_path):
    """--subtitles copy (the 3D tracks of the default are tested in test_subtitles.py)."""
    src = tmp_path / "subs.mkv"
    make_video(src, n_frames=10, width=W, height=H, audio=True, subtitles=True)
    depth = tmp_path / "d.mkv"
    make_depth_video(depth, depth_ramp(W, H, 10))
    dst = tmp_path / "out.mkv"
    rep = convert_file(src, dst, merge(_cfg(depth), {"subtitles": {"mode": "copy"}}), progress=False)
    assert rep.status == "ok", rep.message
    assert packet_payloads(dst, "subtitle") == packet_payloads(src, "subtitle") == [b"Hello", b"World"]
    dst4 = tmp_path / "out.mp4"
    rep = convert_file(src, dst4, _cfg(depth), progress=False)
    assert rep.status == "ok"
    assert any("subtitle" in w and "dropped" in w for w in rep.warnings)
    assert packet_payloads(dst4, "audio") == packet_payloads(src, "audio")


@pytest.mark.parametrize(
    "layout,size",
    [("sbs-full", (2 * W, H)), ("sbs-half", (W, H)), ("tb-full", (W, 2 * H)), ("tb-half", (W, H)),
     ("anaglyph", (W, H))],
)
def test_layout_dimensions_and_left_eye_placement(clip, tmp_path, layout, size):
    src, depth = clip
    dst = tmp_path / f"{layout}.mkv"
    rep = convert_file(src, dst, _cfg(depth, layout=layout), progress=False)
    assert rep.status == "ok", rep.message
    with av.open(str(dst)) as c:
        frame = next(c.decode(video=0)).to_ndarray(format="rgb24")
        tag = c.streams.video[0].metadata.get("stereo_mode")
    assert (frame.shape[1], frame.shape[0]) == size
    with av.open(str(src)) as c:
        first = next(c.decode(video=0)).to_ndarray(format="rgb24").astype(np.float32)
    if layout == "sbs-full":  # left eye is the untouched input
        assert np.abs(frame[:, :W].astype(np.float32) - first).mean() < 6
    if layout == "tb-full":
        assert np.abs(frame[:H].astype(np.float32) - first).mean() < 6
    expected_tag = {"sbs-full": "left_right", "sbs-half": "left_right", "tb-full": "top_bottom",
                    "tb-half": "top_bottom", "anaglyph": "anaglyph_cyan_red"}[layout]
    assert tag == expected_tag


def test_mp4_st3d_written(clip, tmp_path):
    src, depth = clip
    dst = tmp_path / "out.mp4"
    rep = convert_file(src, dst, _cfg(depth, layout="tb-full"), progress=False)
    assert rep.status == "ok", rep.message
    data = dst.read_bytes()
    at = data.find(b"st3d")
    assert at > 0
    assert data[at + 8] == 1  # st3d: version/flags (4 bytes), then stereo_mode 1 = top-bottom
    with av.open(str(dst)) as c:
        frame = next(c.decode(video=0))
        kinds = [str(k) for k in frame.side_data.keys()]
    assert any("STEREO3D" in k.upper() for k in kinds)


def test_two_stream_mkv_and_split_files(clip, tmp_path):
    src, depth = clip
    dst = tmp_path / "two.mkv"
    rep = convert_file(src, dst, _cfg(depth, layout="two-stream"), progress=False)
    assert rep.status == "ok", rep.message
    with av.open(str(dst)) as c:
        assert len(c.streams.video) == 2
        assert len(c.streams.audio) == 1
    assert len(video_pts(dst, 0)) == len(video_pts(dst, 1)) == 12
    dst4 = tmp_path / "two.mp4"
    rep = convert_file(src, dst4, _cfg(depth, layout="two-stream"), progress=False)
    assert rep.status == "ok", rep.message
    left, right = tmp_path / "two_L.mp4", tmp_path / "two_R.mp4"
    assert left.exists() and right.exists() and not dst4.exists()
    assert len(video_pts(left)) == len(video_pts(right)) == 12


@pytest.mark.parametrize(("layout", "size"), [("sbs-full", (130, 50)), ("tb-full", (66, 98)),
                                              ("sbs-half", (64, 50)), ("anaglyph", (66, 50))])
def test_odd_dimensions_are_padded_not_cropped(tmp_path, layout, size):
    """A 65x49 source (4:4:4, as odd sizes are encoded) into 4:2:0: one replicated row/column pads each odd side of
    the packed picture; every source row and column is kept (the left eye is the input)."""
    src = tmp_path / "odd.mkv"
    make_video(src, n_frames=6, width=65, height=49, audio=False, pix_fmt="yuv444p")
    depth = tmp_path / "d.mkv"
    make_depth_video(depth, depth_ramp(63, 47, 6))  # any depth resolution is accepted
    dst = tmp_path / "out.mkv"
    rep = convert_file(src, dst, _cfg(depth, layout=layout), progress=False)
    assert rep.status == "ok", rep.message
    with av.open(str(dst)) as c:
        vs = c.streams.video[0]
        assert (vs.width, vs.height) == size
        assert vs.sample_aspect_ratio in (None, 1)  # square pixels kept: padding, no rescale
    out, source = _luma(dst), _luma(src)
    assert out.shape[0] == source.shape[0] == 6
    if layout in ("sbs-full", "tb-full"):  # the left eye at full resolution, from (0, 0)
        left = out[:, :49, :65]
        error = np.abs(left - source).mean()
        # a crop, or a shift by one row/column (a pad before the picture), would be far off
        assert error < 2 and error < 0.5 * np.abs(left[:, :, 1:] - source[:, :, :-1]).mean()
        assert error < 0.5 * np.abs(left[:, 1:] - source[:, :-1]).mean()
    if size[1] % 49:
        assert np.abs(out[:, -1] - out[:, -2]).mean() < 1  # the padded row repeats the last one
    if size[0] % 65 and layout != "sbs-half":
        assert np.abs(out[:, :, -1] - out[:, :, -2]).mean() < 1  # the padded column repeats the last one


def _luma(path) -> np.ndarray:
    """The Y planes of every frame (4:2:0 blurs the chroma edges; the luma keeps the source's pixels)."""
    with av.open(str(path)) as c:
        return np.array([f.to_ndarray(format="gray") for f in c.decode(c.streams.video[0])], dtype=float)

def test_image_folder_input(tmp_path):
    import cv2

    from media import pattern

    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(4):
        cv2.imwrite(str(frames / f"{i:03d}.png"), pattern(i, W, H)[:, :, ::-1])
    depth = tmp_path / "depth"
    depth.mkdir()
    for i, m in enumerate(depth_ramp(W, H, 4, bits=16)):
        cv2.imwrite(str(depth / f"{i:03d}.png"), m)
    dst = tmp_path / "out.mkv"
    rep = convert_file(frames, dst, _cfg(depth), progress=False)
    assert rep.status == "ok", rep.message
    assert len(video_pts(dst)) == 4
    # the left eye of frame i is image i (name order), not another one of the folder
    lefts = np.array(decoded_frames(dst), dtype=int)[:, :, :W]
    images = [pattern(i, W, H).astype(int) for i in range(4)]
    errors = np.array([[np.abs(left - image).mean() for image in images] for left in lefts])
    assert np.all(np.diag(errors) < 10), errors  # 4:2:0 chroma on the blocks
    assert np.all(np.diag(errors)[:, None] < 0.7 * (errors + 1e9 * np.eye(4))), errors


# --- bad input -----------------------------------------------------------------------------------------
def test_errors_are_clear(clip, tmp_path):
    src, depth = clip
    cfg = _cfg(depth)
    rep = convert_file(tmp_path / "missing.mp4", tmp_path / "o.mkv", cfg, progress=False)
    assert rep.status == "failed" and "no such file" in rep.message
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video" * 100)
    rep = convert_file(junk, tmp_path / "o.mkv", cfg, progress=False)
    assert rep.status == "failed" and "junk.mp4" in rep.message and "not a video" in rep.message
    rep = convert_file(src, src, cfg, progress=False)
    assert rep.status == "failed" and "output is the input" in rep.message
    rep = convert_file(src, tmp_path / "o.avi", cfg, progress=False)
    assert rep.status == "failed" and "unsupported output extension" in rep.message
    rep = convert_file(src, tmp_path / "o.webm", cfg, progress=False)
    assert rep.status == "failed" and ".webm" in rep.message
    # audio only
    aud = tmp_path / "audio.mka"
    out = av.open(str(aud), "w")
    a = out.add_stream("aac", rate=48000)
    a.layout = "stereo"
    af = av.AudioFrame.from_ndarray(np.zeros((2, 1024), np.float32), format="fltp", layout="stereo")
    af.sample_rate, af.pts = 48000, 0
    for p in a.encode(af):
        out.mux(p)
    for p in a.encode():
        out.mux(p)
    out.close()
    rep = convert_file(aud, tmp_path / "o.mkv", cfg, progress=False)
    assert rep.status == "failed" and "no video stream" in rep.message
    tiny = tmp_path / "tiny.mkv"
    make_video(tiny, n_frames=3, width=8, height=8, audio=False)
    rep = convert_file(tiny, tmp_path / "o.mkv", cfg, progress=False)
    assert rep.status == "failed" and "too small" in rep.message


def test_output_under_a_file_is_refused(clip, tmp_path):
    src, depth = clip
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rep = convert_file(src, blocker / "sub" / "o.mkv", _cfg(depth), progress=False)
    assert rep.status == "failed" and "cannot create output folder" in rep.message
    assert blocker.read_text() == "x"


def test_unwritable_output_folder(clip, tmp_path):
    """A folder the converting user may not write: one clear message, nothing written there. Root (as on CI) may
    write anywhere, so there the conversion runs in a forked child that has dropped to ``nobody`` (after one
    conversion in this process, so that every lazy import is already loaded)."""
    import os
    import shutil
    import tempfile
    from pathlib import Path

    src, depth = clip
    work = Path(tempfile.mkdtemp(prefix="m2s-perm-"))  # pytest's folder is root-only: nobody could not read it
    try:
        work.chmod(0o755)
        for f in (src, depth):
            shutil.copy(f, work / f.name)
            (work / f.name).chmod(0o644)
        ro = work / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        cfg = _cfg(work / depth.name)
        assert convert_file(work / src.name, tmp_path / "warm.mkv", cfg, progress=False).status == "ok"

        def attempt():
            rep = convert_file(work / src.name, ro / "o.mkv", cfg, progress=False)
            return {"status": rep.status, "message": rep.message, "listing": sorted(os.listdir(ro))}

        got = _as_nobody(attempt) if os.geteuid() == 0 else attempt()
        assert got == {"status": "failed", "message": f"{ro}: output folder is not writable", "listing": []}, got
    finally:
        shutil.rmtree(work)


def _as_nobody(fn):
    """``fn()`` (a JSON-able result) in a forked child running as the user ``nobody``."""
    import json
    import os
    import pwd

    nobody = pwd.getpwnam("nobody")
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: drop privileges for good, run, report, leave without pytest's teardown
        code = 0
        try:
            os.close(read)
            os.setgroups([])
            os.setgid(nobody.pw_gid)
            os.setuid(nobody.pw_uid)
            payload = json.dumps(fn())
        except BaseException as exc:  # noqa: BLE001 - reported to the parent
            payload, code = json.dumps({"child error": repr(exc)}), 1
        os.write(write, payload.encode())
        os._exit(code)
    os.close(write)
    with os.fdopen(read, "rb") as pipe:
        data = pipe.read()
    os.waitpid(pid, 0)
    return json.loads(data)


def test_truncated_input_converts_what_decodes(tmp_path):
    src = tmp_path / "full.mkv"
    make_video(src, n_frames=40, width=W, height=H, audio=False)
    data = src.read_bytes()
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(data[: len(data) * 6 // 10])
    depth = tmp_path / "d.mkv"
    make_depth_video(depth, depth_ramp(W, H, 40))
    dst = tmp_path / "out.mkv"
    rep = convert_file(cut, dst, _cfg(depth), progress=False)
    assert rep.status in ("ok", "partial"), rep.message
    n = len(video_pts(dst))
    assert 0 < n < 40
    assert n == rep.frames


def test_depth_shorter_than_video_is_an_error(clip, tmp_path):
    src, _ = clip
    depth = tmp_path / "short.mkv"
    make_depth_video(depth, depth_ramp(W, H, 5))
    rep = convert_file(src, tmp_path / "o.mkv", _cfg(depth), progress=False)
    assert rep.status == "failed" and "depth holds 5 maps" in rep.message  # refused before any work
    assert not (tmp_path / "o.mkv").exists()


def test_unknown_config_keys_rejected():
    with pytest.raises(ConfigError, match="output.bogus"):
        build_config(overrides={"output": {"bogus": 1}})


def test_rotation_metadata_is_honoured(tmp_path):
    src = tmp_path / "rot.mp4"
    make_video(src, n_frames=4, width=W, height=H, audio=False, rotation=90)
    depth = tmp_path / "d.mkv"
    make_depth_video(depth, depth_ramp(H, W, 4))
    dst = tmp_path / "out.mkv"
    rep = convert_file(src, dst, _cfg(depth, layout="sbs-full"), progress=False)
    assert rep.status == "ok", rep.message
    with av.open(str(dst)) as c:
        vs = c.streams.video[0]
        assert (vs.codec_context.width, vs.codec_context.height) == (2 * H, W)  # upright portrait eyes


def test_ten_bit_source_keeps_ten_bits_with_x265(tmp_path):
    src = tmp_path / "ten.mkv"
    make_video(src, n_frames=4, width=W, height=H, audio=False, codec="libx265", pix_fmt="yuv420p10le")
    depth = tmp_path / "d.mkv"
    make_depth_video(depth, depth_ramp(W, H, 4))
    dst = tmp_path / "out.mkv"
    rep = convert_file(src, dst, _cfg(depth, codec="libx265"), progress=False)
    assert rep.status == "ok", rep.message
    with av.open(str(dst)) as c:
        assert c.streams.video[0].codec_context.pix_fmt == "yuv420p10le"
