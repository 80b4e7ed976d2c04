"""3D subtitles, end to end: a corpus muxed by FFmpeg converts through ``m2s convert``; Debian's ffmpeg (libass)
renders the output's tracks and ffprobe reads them back.

The scene: static noise (so the picture's disparity can be measured by correlation), a depth file with a
mid-near rectangle under the bottom subtitles, a small nearest square in a corner and far background elsewhere.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pysubs2
import pytest
from click.testing import CliRunner
from media import make_depth_video

from mono2stereo_conv.cli import main

pytestmark = pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="needs the ffmpeg command")

W, H, N, FPS = 320, 180, 12, 24
FAST = ["--codec", "libx264", "--encoder-preset", "ultrafast", "--device", "cpu", "--no-progress"]
FONT = Path("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf")
STYLED = r"""[Script Info]
ScriptType: v4.00+
PlayResX: 640
PlayResY: 360
ScaledBorderAndShadow: yes

[V4+ Styles]
Format: Name, Fontname, Fontsize, PrimaryColour, SecondaryColour, OutlineColour, BackColour, Bold, Italic, Underline, StrikeOut, ScaleX, ScaleY, Spacing, Angle, BorderStyle, Outline, Shadow, Alignment, MarginL, MarginR, MarginV, Encoding
Style: Default,DejaVu Sans,28,&H00FFFFFF,&H000000FF,&H00000000,&H00000000,0,0,0,0,100,100,0,0,1,2,0,2,10,10,20,1
Style: Sign,DejaVu Sans,24,&H0000FFFF,&H000000FF,&H00000000,&H00000000,-1,0,0,0,100,100,0,0,1,2,0,8,10,10,20,1

[Events]
Format: Layer, Start, End, Style, Name, MarginL, MarginR, MarginV, Effect, Text
Dialogue: 0,0:00:00.00,0:00:00.25,Default,,0,0,0,,Hello there
Dialogue: 0,0:00:00.25,0:00:00.50,Sign,,0,0,0,,{\pos(320,60)}Far sign
"""
SRT = "1\n00:00:00,000 --> 00:00:00,250\nBonjour\n\n2\n00:00:00,250 --> 00:00:00,480\nDeux\nlignes\n\n"
VTT = "WEBVTT\n\n00:00:00.000 --> 00:00:00.250\nHallo\n\n00:00:00.250 --> 00:00:00.500\nZwei\n"
EDGE = STYLED.replace(r"{\pos(320,60)}Far sign", r"{\pos(600,200)\an4}Edge of the picture")


def ffmpeg(*args: str) -> bytes:
    return subprocess.run(["ffmpeg", "-v", "error", "-y", *args], check=True, capture_output=True).stdout


def scene_depth() -> np.ndarray:
    d = np.full((H, W), 0.2, np.float32)
    d[115:H, 50:270] = 0.55  # under the bottom line
    d[4:30, 4:40] = 1.0  # the nearest thing, away from every subtitle
    return np.rint(d * 255).astype(np.uint8)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("subs")
    noise = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    noise = cv2.GaussianBlur(noise, (3, 3), 0)
    cv2.imwrite(str(root / "noise.png"), noise[..., ::-1])
    (root / "styled.ass").write_text(STYLED)
    (root / "edge.ass").write_text(EDGE)
    (root / "a.srt").write_text(SRT)
    (root / "a.vtt").write_text(VTT)
    video = ["-loop", "1", "-framerate", str(FPS), "-i", str(root / "noise.png")]
    enc = ["-frames:v", str(N), "-c:v", "libx264", "-preset", "ultrafast", "-pix_fmt", "yuv444p", "-qp", "0"]
    ffmpeg(*video, "-i", str(root / "styled.ass"), "-i", str(root / "a.srt"), "-i", str(root / "a.vtt"),
           "-attach", str(FONT), "-map", "0:v", "-map", "1", "-map", "2", "-map", "3", *enc, "-c:s", "copy",
           "-metadata:s:s:0", "language=eng", "-metadata:s:s:0", "title=Styled",
           "-metadata:s:s:1", "language=fre", "-disposition:s:1", "forced",
           "-metadata:s:s:2", "language=ger", "-disposition:s:0", "default",
           "-metadata:s:t", "mimetype=application/x-truetype-font", str(root / "film.mkv"))
    ffmpeg(*video, "-i", str(root / "a.srt"), "-map", "0:v", "-map", "1", *enc, "-c:s", "mov_text",
           "-metadata:s:s:0", "language=eng", str(root / "film.mp4"))
    ffmpeg(*video, "-i", str(root / "edge.ass"), "-map", "0:v", "-map", "1", *enc, "-c:s", "copy",
           str(root / "edge.mkv"))
    side = root / "side"
    side.mkdir()
    ffmpeg(*video, *enc, str(side / "movie.mkv"))
    shutil.copy(root / "a.srt", side / "movie.en.srt")
    shutil.copy(root / "a.srt", side / "movie.en.forced.srt")
    shutil.copy(root / "styled.ass", side / "movie.eng.ass")
    shutil.copy(root / "a.vtt", side / "movie.vtt")
    make_depth_video(root / "depth.mkv", [scene_depth()] * N)
    return root


def convert(src: Path, dst: Path, depth: Path, *extra: str) -> None:
    r = CliRunner().invoke(main, ["convert", str(src), "-o", str(dst), "--depth", str(depth), *FAST, *extra])
    assert r.exit_code == 0, r.output
    assert "OK" in r.output, r.output


def frame_at(path: Path, t: float, size: tuple[int, int], subtitles: int | None = None) -> np.ndarray:
    """One RGB frame at ``t`` s, with subtitle track ``subtitles`` drawn by FFmpeg's libass filter."""
    vf = ["-vf", f"subtitles=filename={path}:si={subtitles}"] if subtitles is not None else []
    raw = ffmpeg("-i", str(path), *vf, "-ss", f"{t}", "-frames:v", "1", "-f", "rawvideo", "-pix_fmt", "rgb24", "-")
    return np.frombuffer(raw, np.uint8).reshape(size[1], size[0], 3)


def text_mask(path: Path, t: float, size: tuple[int, int], track: int) -> np.ndarray:
    drawn = frame_at(path, t, size, track).astype(np.int16)
    plain = frame_at(path, t, size).astype(np.int16)
    return (np.abs(drawn - plain).max(axis=2) > 40).astype(np.float32)


def bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    assert len(xs), "no text drawn"
    return xs.min(), ys.min(), xs.max(), ys.max()


def eyes(packed: np.ndarray, layout: str) -> tuple[np.ndarray, np.ndarray]:
    """Unpack into two eyes of the source's size (half layouts stretched back, as players do)."""
    h, w = packed.shape[:2]
    if layout.startswith("sbs"):
        left, right = packed[:, : w // 2], packed[:, w // 2:]
    else:
        left, right = packed[: h // 2], packed[h // 2:]
    return tuple(cv2.resize(e, (W, H), interpolation=cv2.INTER_LINEAR) for e in (left, right))


def shift(a: np.ndarray, b: np.ndarray) -> float:
    """The horizontal offset of ``b`` against ``a`` (b[y, x - d] = a[y, x]: returns d), by phase correlation."""
    (dx, dy), _ = cv2.phaseCorrelate(a.astype(np.float64), b.astype(np.float64))
    assert abs(dy) < 1
    return -dx


def events(path: Path, track: int) -> list[tuple[float, float, str]]:
    """(start, end, plain text) of a subtitle track, read back by ffprobe (times) and ffmpeg (text)."""
    probe = subprocess.run(["ffprobe", "-v", "error", "-select_streams", f"s:{track}", "-show_packets",
                            "-show_entries", "packet=pts_time,duration_time", "-of", "json", str(path)],
                           check=True, capture_output=True, text=True)
    times = sorted((round(float(p["pts_time"]), 3), round(float(p["pts_time"]) + float(p["duration_time"]), 3))
                   for p in json.loads(probe.stdout)["packets"])
    doc = pysubs2.SSAFile.from_string(ffmpeg("-i", str(path), "-map", f"0:s:{track}", "-f", "ass", "-").decode())
    texts = sorted(e.plaintext.replace("\n", " ") for e in doc.events)
    return times, texts


def tracks(path: Path) -> list[dict]:
    r = subprocess.run(["ffprobe", "-v", "error", "-show_streams", "-of", "json", str(path)], check=True,
                       capture_output=True, text=True)
    return json.loads(r.stdout)["streams"]


PACKED = {"sbs-full": (2 * W, H), "sbs-half": (W, H), "tb-full": (W, 2 * H), "tb-half": (W, H)}


@pytest.mark.parametrize("layout", list(PACKED))
def test_every_packed_layout_draws_each_event_once_per_eye_at_its_place(corpus, tmp_path, layout):
    out = tmp_path / "out.mkv"
    convert(corpus / "film.mkv", out, corpus / "depth.mkv", "--layout", layout)
    src_streams = [s for s in tracks(corpus / "film.mkv") if s["codec_type"] == "subtitle"]
    out_streams = [s for s in tracks(out) if s["codec_type"] == "subtitle"]
    assert [s["codec_name"] for s in out_streams] == ["ass"] * 3
    for s, o in zip(src_streams, out_streams, strict=True):  # languages, titles, dispositions kept
        assert o["tags"].get("language") == s["tags"].get("language")
        assert o["tags"].get("title") == s["tags"].get("title")
        assert {k: o["disposition"][k] for k in ("default", "forced")} == \
               {k: s["disposition"][k] for k in ("default", "forced")}
    fonts = [s for s in tracks(out) if s["codec_type"] == "attachment"]
    assert [f["tags"]["filename"] for f in fonts] == [FONT.name]
    for k in range(3):  # every event kept, in both eyes: count, start, end, text
        (src_times, src_texts), (out_times, out_texts) = events(corpus / "film.mkv", k), events(out, k)
        assert out_times == sorted(src_times * 2) and out_texts == sorted(src_texts * 2)
    for track, t in ((0, 0.1), (0, 0.35), (1, 0.1), (1, 0.35), (2, 0.1)):
        source = text_mask(corpus / "film.mkv", t, (W, H), track)
        left, right = eyes(text_mask(out, t, PACKED[layout], track), layout)
        assert np.abs(np.subtract(bbox(left > 0.5), bbox(source > 0))).max() <= 2, (track, t)
        d = shift(left, right)
        assert d > -1  # in front of the screen or on it, never behind


def test_depth_follows_what_the_subtitle_covers(corpus, tmp_path):
    """The bottom line over the mid-near rectangle sits in front of it by the margin; the sign over far
    background sits on the screen; the picture's own disparity is measured in the output's two eyes."""
    preset = tmp_path / "p.toml"
    # step_pct: the two events are less than a second apart; a large step lets each take its own depth
    preset.write_text("[subtitles]\nmargin_pct = 1.5\nstep_pct = 5\n\n[stereo]\nparallax_front_pct = 4.0\n")
    out = tmp_path / "out.mkv"
    convert(corpus / "film.mkv", out, corpus / "depth.mkv", "--preset", str(preset), "--layout", "sbs-full")
    plain_l, plain_r = eyes(frame_at(out, 0.1, PACKED["sbs-full"]).mean(axis=2), "sbs-full")
    rect = (slice(120, 175), slice(60, 260))
    near = shift(plain_l[rect], plain_r[rect])  # the picture's disparity of the rectangle
    margin, front = 1.5 / 100 * W, 4.0 / 100 * W
    assert near + margin < front - 1, "the test needs content under the limit"
    left, right = eyes(text_mask(out, 0.1, PACKED["sbs-full"], 0), "sbs-full")
    assert abs(shift(left, right) - (near + margin)) <= 1
    bg = (slice(40, 100), slice(120, 300))
    far = shift(plain_l[bg], plain_r[bg])  # the convergence puts the background on the screen
    left, right = eyes(text_mask(out, 0.35, PACKED["sbs-full"], 0), "sbs-full")
    assert abs(shift(left, right) - max(0.0, far + margin)) <= 1
    assert far + margin < near - 1


def test_fixed_depth_and_nothing_crosses_the_seam(corpus, tmp_path):
    out = tmp_path / "edge.mkv"
    convert(corpus / "edge.mkv", out, corpus / "depth.mkv", "--layout", "sbs-half", "--subtitle-depth", "2",
            "--parallax-front", "3", "--symmetric")
    left, right = eyes(text_mask(out, 0.35, PACKED["sbs-half"], 0), "sbs-half")
    x0 = bbox(text_mask(corpus / "edge.mkv", 0.35, (W, H), 0))[0]  # the line runs off the picture's right edge
    d = 0.02 * W  # symmetric: the left copy at x + d/2, the right one at x - d/2
    assert abs(bbox(left > 0.5)[0] - (x0 + d / 2)) <= 2 and abs(bbox(right > 0.5)[0] - (x0 - d / 2)) <= 2
    assert not (right[:, : int(x0 - d / 2) - 3] > 0.5).any(), "the left copy crossed the seam into the right eye"
    assert bbox(left > 0.5)[2] <= W - 1


def test_mov_text_and_sidecars(corpus, tmp_path):
    out = tmp_path / "mp4.mkv"
    convert(corpus / "film.mp4", out, corpus / "depth.mkv", "--layout", "tb-half")
    assert events(out, 0) == tuple([sorted(x * 2) for x in events(corpus / "film.mp4", 0)])
    out = tmp_path / "side.mkv"
    convert(corpus / "side" / "movie.mkv", out, corpus / "depth.mkv", "--layout", "sbs-half")
    subs = [s for s in tracks(out) if s["codec_type"] == "subtitle"]
    got = [(s["tags"].get("language"), s["disposition"]["forced"]) for s in subs]
    # sorted names: movie.en.forced.srt, movie.en.srt, movie.eng.ass, movie.vtt
    assert got == [("eng", 1), ("eng", 0), ("eng", 0), (None, 0)]
    assert events(out, 2)[1] == sorted(events(corpus / "film.mkv", 0)[1] * 2)


def test_copy_none_and_mp4(corpus, tmp_path):
    out = tmp_path / "copy.mkv"
    convert(corpus / "film.mkv", out, corpus / "depth.mkv", "--subtitles", "copy")
    assert [s["codec_name"] for s in tracks(out) if s["codec_type"] == "subtitle"] == ["ass", "subrip", "webvtt"]
    out = tmp_path / "none.mkv"
    convert(corpus / "film.mkv", out, corpus / "depth.mkv", "--subtitles", "none")
    assert not [s for s in tracks(out) if s["codec_type"] == "subtitle"]
    r = CliRunner().invoke(main, ["convert", str(corpus / "film.mp4"), "-o", str(tmp_path / "o.mp4"), "--depth",
                                  str(corpus / "depth.mkv"), "--subtitles", "3d", *FAST])
    assert r.exit_code == 0 and "subtitles copied as they are" in r.output, r.output
    assert [s["codec_name"] for s in tracks(tmp_path / "o.mp4") if s["codec_type"] == "subtitle"] == ["mov_text"]


def test_default_options_with_progress_bars(corpus, tmp_path, monkeypatch):
    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    out = tmp_path / "default.mkv"
    r = subprocess.run([sys.executable, "-m", "mono2stereo_conv.cli", "convert", str(corpus / "film.mkv"), "-o",
                        str(out), "--depth", str(corpus / "depth.mkv")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "frame" in r.stderr  # the bar
    left, right = eyes(text_mask(out, 0.1, PACKED["sbs-full"], 0), "sbs-full")
    source = text_mask(corpus / "film.mkv", 0.1, (W, H), 0)
    assert np.abs(np.subtract(bbox(left > 0.5), bbox(source > 0))).max() <= 2
    assert shift(left, right) > 0.5  # over the mid-near rectangle: in front of the screen


def subtitle_packets(path: Path) -> list[tuple[str, str, str]]:
    probe = subprocess.run(["ffprobe", "-v", "error", "-select_streams", "s", "-show_packets", "-show_data",
                            "-show_entries", "packet=stream_index,pts,duration,data", "-of", "json", str(path)],
                           check=True, capture_output=True, text=True)
    return [(p["stream_index"], p["pts"], p["data"]) for p in json.loads(probe.stdout)["packets"]]


def test_resume_after_kill_gives_the_identical_subtitle_track(corpus, tmp_path):
    """A near square moves under the bottom line: one depth per event, from every frame it is shown, also when
    the run was killed (-9) between segments and resumed."""
    n = 48
    maps = []
    for i in range(n):
        d = scene_depth()
        d[115:H, 50:270] = 50
        d[125:170, 40 + 5 * i: 80 + 5 * i] = 150 + i  # moving, and nearer as it goes
        maps.append(d)
    depth = tmp_path / "moving.mkv"
    make_depth_video(depth, maps)
    script = tmp_path / "long.ass"
    script.write_text(STYLED.split("[Events]")[0] + "[Events]\nFormat: Layer, Start, End, Style, Name, MarginL, "
                      "MarginR, MarginV, Effect, Text\n" + "".join(
                          f"Dialogue: 0,0:00:00.{k * 40:02d},0:00:00.{k * 40 + 35:02d},Default,,0,0,0,,Line {k}\n"
                          for k in range(3)) + "Dialogue: 0,0:00:01.20,0:00:01.90,Default,,0,0,0,,Long line\n")
    src = tmp_path / "long.mkv"
    ffmpeg("-loop", "1", "-framerate", str(FPS), "-i", str(corpus / "noise.png"), "-i", str(script), "-map", "0:v",
           "-map", "1", "-frames:v", str(n), "-c:v", "libx264", "-preset", "ultrafast", "-c:s", "copy", str(src))
    cmd = ["convert", str(src), "--depth", str(depth), "--segment-frames", "4", "--layout", "sbs-half", *FAST]
    ref = tmp_path / "ref.mkv"
    subprocess.run([sys.executable, "-m", "mono2stereo_conv.cli", *cmd, "-o", str(ref)], check=True,
                   capture_output=True)
    dst = tmp_path / "out.mkv"
    slow = [sys.executable, str(Path(__file__).with_name("slow_convert.py")), *cmd, "-o", str(dst)]
    proc = subprocess.Popen(slow, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    manifest = tmp_path / ".out.mkv.m2s-work" / "manifest.json"
    for _ in range(3000):
        try:
            if len(json.loads(manifest.read_text())["segments"]) >= 3:
                break
        except (OSError, json.JSONDecodeError, KeyError):
            pass
        proc.poll()
        assert proc.returncode is None, proc.stderr.read().decode()
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not dst.exists()
    r = subprocess.run([sys.executable, "-m", "mono2stereo_conv.cli", *cmd, "-o", str(dst), "--resume"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "resumed at frame" in r.stdout, r.stdout + r.stderr
    assert subtitle_packets(dst) == subtitle_packets(ref)
    # the long line (frames 29-45) is placed for the square's nearest frame, and holds that depth throughout
    first, last = (eyes(text_mask(ref, t, PACKED["sbs-half"], 0), "sbs-half") for t in (1.25, 1.85))
    assert abs(shift(*first) - shift(*last)) <= 0.5
    plain_l, plain_r = eyes(frame_at(ref, 1.85, PACKED["sbs-half"]).mean(axis=2), "sbs-half")
    x = 40 + 5 * 44
    nearest = shift(plain_l[130:165, x + 5: x + 35], plain_r[130:165, x + 5: x + 35])
    assert abs(shift(*last) - min(nearest + 0.002 * W, 0.01 * W)) <= 1


def test_preview_draws_the_subtitle_shown_at_that_time(corpus, tmp_path):
    from mono2stereo_conv.config import build_config
    from mono2stereo_conv.preview import render_frame

    cfg = build_config(overrides={"depth": {"source": "file", "path": str(corpus / "depth.mkv")}, "device": "cpu"})
    frame = render_frame(corpus / "film.mkv", cfg, 0.3)
    [(text, box, d)] = frame.subtitles  # the forced track (French), its second event
    assert text == "Deux\nlignes" and box.y1 > 150 and d > 0  # over the mid-near rectangle: in front
    pngs = []
    for mode in ("3d", "none"):
        png = tmp_path / f"{mode}.png"
        r = CliRunner().invoke(main, ["preview", str(corpus / "film.mkv"), "--at", "0.3", "--depth",
                                      str(corpus / "depth.mkv"), "--device", "cpu", "--subtitles", mode,
                                      "-o", str(png)])
        assert r.exit_code == 0, r.output
        pngs.append(cv2.imread(str(png)))
    assert pngs[0].shape == pngs[1].shape and (pngs[0] != pngs[1]).any()


def test_events_close_in_time_change_depth_by_a_bounded_step():
    from mono2stereo_conv.subtitles.placement import bounded_steps

    events = [pysubs2.SSAEvent(start=s, end=e) for s, e in ((0, 900), (1200, 2000), (2500, 3000), (9000, 9500))]
    # 0.3 s gaps between the first three: the far ones are raised to within the step of the near one; the
    # fourth, 6 s later, keeps its own depth; nothing is lowered
    assert bounded_steps(events, [1.0, 9.0, 2.0, 0.0], 2.0) == [7.0, 9.0, 7.0, 0.0]


def test_a_broken_sidecar_is_skipped_with_a_warning(tmp_path):
    from mono2stereo_conv.subtitles.sources import read_sources

    ffmpeg("-f", "lavfi", "-i", "color=black:size=64x48:duration=0.2", "-c:v", "libx264", str(tmp_path / "m.mkv"))
    (tmp_path / "m.en.srt").write_bytes(b"\x00\xff garbage, not a subtitle file \x00")
    (tmp_path / "m.fr.srt").write_text(SRT)
    found = read_sources(tmp_path / "m.mkv")
    assert [t.language for t in found.tracks] == ["fre"]
    assert len(found.warnings) == 1 and "m.en.srt" in found.warnings[0]


def test_the_torch_path_records_the_same_depths(corpus, tmp_path):
    """The device path's frames carry tensors: the probe reads them the same way (identical subtitle track)."""
    tracks_of = {}
    for backend in ("numpy", "torch"):
        out = tmp_path / f"{backend}.mkv"
        convert(corpus / "film.mkv", out, corpus / "depth.mkv", "--layout", "sbs-half", "--backend", backend)
        tracks_of[backend] = subtitle_packets(out)
    assert tracks_of["torch"] == tracks_of["numpy"]
    assert len(tracks_of["torch"]) == 2 * (2 + 2 + 2)
