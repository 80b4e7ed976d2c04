"""What an output keeps of its source: colour, pixel aspect, tags, chapters, attachments, timing; codecs and
containers end to end; failures that leave no debris. Inputs are made with Debian's ffmpeg; outputs are read
back with ffprobe (an independent reader) where it can."""

from __future__ import annotations

import json
import shutil
import subprocess
from fractions import Fraction

import av
import numpy as np
import pytest

from mono2stereo_conv.config import build_config
from mono2stereo_conv.engine import convert_file
from mono2stereo_conv.io.join import read_status
from mono2stereo_conv.io.segments import EncodeSettings, SegmentEncoder
from mono2stereo_conv.io.source_meta import Colour

from media import depth_ramp, make_depth_video, make_video

from mono2stereo_conv.io.reader import open_input

FFMPEG, FFPROBE = shutil.which("ffmpeg"), shutil.which("ffprobe")
pytestmark = pytest.mark.skipif(not (FFMPEG and FFPROBE), reason="needs ffmpeg and ffprobe")


def ffmpeg(*args):
    subprocess.run([FFMPEG, "-hide_banner", "-loglevel", "error", "-y", *map(str, args)], check=True)


def probe(path, entries, *extra):
    out = subprocess.run([FFPROBE, "-v", "error", *extra, "-show_entries", entries, "-of", "json", str(path)],
                         check=True, capture_output=True, text=True).stdout
    data = json.loads(out)
    for s in data.get("streams", []):
        s.pop("side_data_list", None)  # stereo side data, checked elsewhere
    return data


def _decodable_frames(container) -> int:
    n = 0
    try:
        for _ in container.decode(video=0):
            n += 1
    except av.error.FFmpegError:  # a truncated input: the frames before the damage
        pass
    return n


def convert(src, dst, tmp_path, layout="sbs-full", codec="libx264", **output):
    with av.open(str(src)) as c:
        cc = c.streams.video[0].codec_context
        w, h = cc.width, cc.height
        n = _decodable_frames(c)
    with open_input(src) as reader:  # the count the engine checks a depth file against: the stated one when exact
        n = reader.info.frame_count if reader.info.frame_count_exact else n
    depth = tmp_path / f"depth_{w}x{h}_{n}.mkv"  # one map per frame: the engine refuses another length
    if not depth.exists():
        make_depth_video(depth, depth_ramp(w, h, n))
    out = {"codec": codec, "preset": "ultrafast", "crf": 12, "segment_frames": 5, "layout": layout, **output}
    cfg = build_config(overrides={"depth": {"source": "file", "path": str(depth)}, "temporal": {"window": 3},
                                  "output": out, "device": "cpu"})
    return convert_file(src, dst, cfg, progress=False)


def rgb_patch(path, x=8, y=8):
    raw = subprocess.run([FFMPEG, "-v", "error", "-i", str(path), "-frames:v", "1", "-f", "rawvideo",
                          "-pix_fmt", "rgb24", "-"], check=True, capture_output=True).stdout
    with av.open(str(path)) as c:
        w, h = c.streams.video[0].codec_context.width, c.streams.video[0].codec_context.height
    return np.frombuffer(raw[: w * h * 3], np.uint8).reshape(h, w, 3)[y, x].astype(int)


# --- colour ------------------------------------------------------------------------------------------------
def test_bt709_colour_is_kept_and_tagged(tmp_path):
    src = tmp_path / "patch709.mkv"
    ffmpeg("-f", "lavfi", "-i", "color=c=0x2D5DBB:s=64x48:r=24:d=0.25", "-vf",
           "scale=out_color_matrix=bt709:out_range=tv,format=yuv420p", "-c:v", "libx264", "-qp", "0",
           "-colorspace", "bt709", "-color_primaries", "bt709", "-color_trc", "bt709", "-color_range", "tv", src)
    for ext in ("mkv", "mp4"):
        dst = tmp_path / f"out.{ext}"
        rep = convert(src, dst, tmp_path, crf=0)
        assert rep.status == "ok", rep.message
        s = probe(dst, "stream=color_space,color_primaries,color_transfer,color_range", "-select_streams", "v")
        assert s["streams"][0] == {"color_space": "bt709", "color_primaries": "bt709", "color_transfer": "bt709",
                                   "color_range": "tv"}
        # the left eye is the untouched input: decoded as its tags say, it shows the source's colour
        assert np.abs(rgb_patch(dst) - rgb_patch(src)).max() <= 2, (rgb_patch(dst), rgb_patch(src))


def test_hdr10_tags_and_static_metadata_survive_with_x265(tmp_path):
    src = tmp_path / "hdr.mkv"
    ffmpeg("-f", "lavfi", "-i", "testsrc2=s=64x48:r=24:d=0.25", "-c:v", "libx265", "-pix_fmt", "yuv420p10le",
           "-x265-params", "log-level=error:colorprim=bt2020:transfer=smpte2084:colormatrix=bt2020nc:"
           "master-display=G(13250,34500)B(7500,3000)R(34000,16000)WP(15635,16450)L(10000000,1):max-cll=1000,400",
           "-color_primaries", "bt2020", "-color_trc", "smpte2084", "-colorspace", "bt2020nc", src)
    dst = tmp_path / "out.mkv"
    rep = convert(src, dst, tmp_path, codec="libx265")
    assert rep.status == "ok", rep.message
    s = probe(dst, "stream=pix_fmt,color_space,color_primaries,color_transfer", "-select_streams", "v")["streams"][0]
    assert s == {"pix_fmt": "yuv420p10le", "color_space": "bt2020nc", "color_primaries": "bt2020",
                 "color_transfer": "smpte2084"}
    f = probe(dst, "frame_side_data", "-select_streams", "v", "-read_intervals", "%+#1", "-show_frames")
    side = {d["side_data_type"]: d for d in f["frames"][0]["side_data_list"]}
    md = side["Mastering display metadata"]
    assert md["red_x"] == "34000/50000" and md["green_y"] == "34500/50000" and md["max_luminance"] == "10000000/10000"
    assert side["Content light level metadata"]["max_content"] == 1000
    assert side["Content light level metadata"]["max_average"] == 400


def test_ten_bit_pictures_keep_more_than_256_levels(tmp_path):
    ramp = np.repeat(np.linspace(0, 65535, 1024).astype(np.uint16)[None, :, None], 16, axis=0)
    img = np.repeat(ramp, 3, axis=2)  # (16, 1024, 3) uint16 grey ramp
    settings = EncodeSettings(codec="libx265", crf=0, preset="ultrafast", pix_fmt="yuv420p10le", width=1024,
                              height=16, time_base=Fraction(1, 24), rate=Fraction(24), colour=Colour(1, 1, 1, 1))
    enc = SegmentEncoder(tmp_path / "seg.mkv", settings)
    for i in range(2):
        enc.encode([img], i)
    enc.close()
    with av.open(str(tmp_path / "seg.mkv")) as c:
        frame = next(c.decode(video=0))
        assert frame.format.name == "yuv420p10le"
        luma = frame.to_ndarray()[:16]  # the Y plane of yuv420p10le: (16, 1024) uint16
    assert len(np.unique(luma[8])) > 256
    # 8-bit pictures on the 8-bit path: at most 256 levels (an 8-bit Y plane), and the ramp's levels are all there
    settings8 = EncodeSettings(codec="libx265", crf=0, preset="ultrafast", pix_fmt="yuv420p", width=1024,
                               height=16, time_base=Fraction(1, 24), rate=Fraction(24), colour=Colour(1, 1, 1, 1))
    enc = SegmentEncoder(tmp_path / "seg8.mkv", settings8)
    for i in range(2):
        enc.encode([(img >> 8).astype(np.uint8)], i)
    enc.close()
    with av.open(str(tmp_path / "seg8.mkv")) as c:
        frame = next(c.decode(video=0))
        assert frame.format.name == "yuv420p"
        luma8 = frame.to_ndarray()[:16]
    assert luma8.dtype == np.uint8 and 200 < len(np.unique(luma8[8])) <= 256  # limited range: 220 levels
    with pytest.raises(ValueError, match="uint8 or uint16"):
        SegmentEncoder(tmp_path / "b.mkv", settings).encode([img.astype(np.float32)], 0)


# --- pixel aspect ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("layout,ext,size,dar", [
    ("sbs-full", "mkv", (1440, 480), "32:9"), ("sbs-half", "mkv", (720, 480), "16:9"),
    ("tb-full", "mkv", (720, 960), "8:9"), ("tb-half", "mkv", (720, 480), "16:9"),
    ("sbs-full", "mp4", (1440, 480), "32:9"), ("anaglyph", "mkv", (720, 480), "16:9")])
def test_anamorphic_source_keeps_its_aspect_in_every_layout(tmp_path, layout, ext, size, dar):
    src = tmp_path / "dvd.mkv"
    ffmpeg("-f", "lavfi", "-i", "testsrc2=s=720x480:r=30000/1001:d=0.1", "-vf", "setsar=32/27",
           "-c:v", "libx264", "-preset", "ultrafast", src)
    dst = tmp_path / f"out.{ext}"
    rep = convert(src, dst, tmp_path, layout=layout)
    assert rep.status == "ok", rep.message
    s = probe(dst, "stream=width,height,sample_aspect_ratio,display_aspect_ratio", "-select_streams", "v")
    s = s["streams"][0]
    assert (s["width"], s["height"]) == size
    assert s["sample_aspect_ratio"] == "32:27" and s["display_aspect_ratio"] == dar


# --- tags, chapters, attachments -----------------------------------------------------------------------------
@pytest.fixture()
def rich(tmp_path):
    meta = tmp_path / "meta.txt"
    meta.write_text(";FFMETADATA1\ntitle=Chaptered\n[CHAPTER]\nTIMEBASE=1/1000\nSTART=0\nEND=200\ntitle=Intro\n"
                    "[CHAPTER]\nTIMEBASE=1/1000\nSTART=200\nEND=500\ntitle=Main\n")
    ass = tmp_path / "s.ass"
    ass.write_text("[Script Info]\nScriptType: v4.00+\n\n[V4+ Styles]\nFormat: Name, Fontname, Fontsize\n"
                   "Style: Default,Arial,20\n\n[Events]\nFormat: Layer, Start, End, Style, Text\n"
                   "Dialogue: 0,0:00:00.00,0:00:00.40,Default,Hi\n")
    font, cover = tmp_path / "font.ttf", tmp_path / "cover.jpg"
    font.write_bytes(bytes(range(256)) * 4)
    ffmpeg("-f", "lavfi", "-i", "color=c=red:s=32x32", "-frames:v", "1", cover)
    src = tmp_path / "rich.mkv"
    ffmpeg("-f", "lavfi", "-i", "testsrc2=s=64x48:r=24:d=0.5", "-f", "lavfi", "-i", "sine=d=0.5", "-i", ass,
           "-i", meta, "-map", "0", "-map", "1", "-map", "2", "-map_metadata", "3", "-map_chapters", "3",
           "-c:v", "libx264", "-preset", "ultrafast", "-c:a", "aac", "-c:s", "copy",
           "-metadata:s:a:0", "language=ger", "-metadata:s:a:0", "title=Deutsch", "-metadata:s:s:0", "language=eng",
           "-metadata:s:s:0", "title=Signs", "-disposition:s:0", "forced", "-disposition:a:0", "0",
           "-attach", font, "-metadata:s:t:0", "mimetype=application/x-truetype-font",
           "-attach", cover, "-metadata:s:t:1", "mimetype=image/jpeg", "-metadata:s:t:1", "filename=cover.jpg", src)
    return src


def test_tags_chapters_dispositions_attachments_and_cover_are_kept_in_mkv(rich, tmp_path):
    dst = tmp_path / "out.mkv"
    rep = convert(rich, dst, tmp_path)
    assert rep.status == "ok", rep.message
    p = probe(dst, "stream=codec_type,codec_name:stream_tags:stream_disposition=default,forced,attached_pic:"
                   "format_tags=title:chapter=start_time,end_time:chapter_tags=title", "-show_chapters")
    by_type = {}
    for s in p["streams"]:
        by_type.setdefault(s["codec_type"], []).append(s)
    audio, sub = by_type["audio"][0], by_type["subtitle"][0]
    assert audio["tags"]["language"] == "ger" and audio["tags"]["title"] == "Deutsch"
    assert audio["disposition"]["default"] == 0
    assert sub["tags"]["language"] == "eng" and sub["tags"]["title"] == "Signs" and sub["disposition"]["forced"] == 1
    assert by_type["attachment"][0]["tags"]["filename"] == "font.ttf"
    cover = [s for s in by_type["video"] if s["disposition"]["attached_pic"]]
    assert cover and cover[0]["tags"]["filename"] == "cover.jpg"
    assert p["format"]["tags"]["title"] == "Chaptered"
    assert [(c["tags"]["title"], float(c["start_time"]), float(c["end_time"])) for c in p["chapters"]] == \
        [("Intro", 0.0, 0.2), ("Main", 0.2, 0.5)]


def test_mp4_keeps_chapters_tags_and_cover_and_reports_what_it_cannot_hold(rich, tmp_path):
    dst = tmp_path / "out.mp4"
    rep = convert(rich, dst, tmp_path)
    assert rep.status == "ok", rep.message
    assert any("attachments (font.ttf)" in w for w in rep.warnings)
    p = probe(dst, "stream=codec_type:stream_tags=language:stream_disposition=attached_pic:format_tags=title:"
                   "chapter_tags=title", "-show_chapters")
    assert p["format"]["tags"]["title"] == "Chaptered"
    assert [c["tags"]["title"] for c in p["chapters"]] == ["Intro", "Main"]
    assert any(s["codec_type"] == "audio" and s["tags"]["language"] == "ger" for s in p["streams"])
    assert any(s["disposition"]["attached_pic"] for s in p["streams"])


# --- timing ------------------------------------------------------------------------------------------------
def _first_pts(path):
    p = probe(path, "packet=codec_type,pts_time", "-show_packets")
    first = {}
    for pk in p["packets"]:
        if "pts_time" in pk:
            first[pk["codec_type"]] = min(first.get(pk["codec_type"], 1e9), float(pk["pts_time"]))
    return first["video"], first["audio"]


@pytest.mark.parametrize("ext", ["mkv", "mp4"])
def test_late_starting_source_gives_output_starting_at_zero_in_sync(tmp_path, ext):
    src = tmp_path / "late.ts"
    ffmpeg("-f", "lavfi", "-i", "testsrc2=s=64x48:r=24000/1001:d=0.5", "-f", "lavfi", "-i", "sine=d=0.5",
           "-c:v", "libx264", "-preset", "ultrafast", "-c:a", "aac", "-output_ts_offset", "11.4", src)
    dst = tmp_path / f"out.{ext}"
    rep = convert(src, dst, tmp_path)
    assert rep.status == "ok", rep.message
    (v, a), (sv, sa) = _first_pts(dst), _first_pts(src)
    assert sv > 11 and min(v, a) == pytest.approx(0, abs=1e-3)  # the shift is gone
    assert (v - a) == pytest.approx(sv - sa, abs=2e-3)  # A/V sync kept
    fmt = probe(dst, "format=duration")["format"]
    assert float(fmt["duration"]) < 0.6


def test_frame_rate_exact_in_mp4_and_reported_in_mkv(tmp_path):
    src = tmp_path / "ntsc.mp4"
    ffmpeg("-f", "lavfi", "-i", "testsrc2=s=64x48:r=24000/1001:d=0.5", "-c:v", "libx264", "-preset", "ultrafast",
           src)
    for ext in ("mp4", "mkv"):
        dst = tmp_path / f"out.{ext}"
        rep = convert(src, dst, tmp_path)
        assert rep.status == "ok", rep.message
        s = probe(dst, "stream=avg_frame_rate,nb_frames", "-select_streams", "v")["streams"][0]
        assert s["avg_frame_rate"] == "24000/1001"
    rep = convert(src, tmp_path / "b.mp4", tmp_path, preset="medium")  # B-frames: reordered timestamps
    assert rep.status == "ok", rep.message
    with av.open(str(tmp_path / "b.mp4")) as c, av.open(str(src)) as s:
        assert sorted(p.pts for p in c.demux(c.streams.video[0]) if p.size) == \
            sorted(p.pts for p in s.demux(s.streams.video[0]) if p.size)


def test_edit_list_preroll_is_not_copied_into_mkv(tmp_path):
    base, src = tmp_path / "base.mp4", tmp_path / "cut.mp4"
    ffmpeg("-f", "lavfi", "-i", "testsrc2=s=64x48:r=24:d=1.5", "-f", "lavfi", "-i", "sine=d=1.5", "-c:v", "libx264",
           "-preset", "ultrafast", "-c:a", "aac", base)
    ffmpeg("-ss", "0.5", "-i", base, "-c", "copy", src)  # an edit list that starts 0.5 s into the media
    dst = tmp_path / "out.mkv"
    rep = convert(src, dst, tmp_path)
    assert rep.status == "ok", rep.message  # the edit list's hidden frames are not "lost frames"
    v, a = _first_pts(dst)
    assert abs(v - a) < 0.05  # at most one packet of decoder pre-roll, not 0.5 s
    assert float(probe(dst, "format=duration")["format"]["duration"]) < 1.1


# --- codecs and containers -------------------------------------------------------------------------------------
def test_hevc_in_mp4_is_tagged_hvc1(tmp_path):
    src = tmp_path / "in.mkv"
    make_video(src, n_frames=6, width=64, height=48, audio=False)
    dst = tmp_path / "out.mp4"
    rep = convert(src, dst, tmp_path, codec="libx265")
    assert rep.status == "ok", rep.message
    assert probe(dst, "stream=codec_tag_string", "-select_streams", "v")["streams"][0]["codec_tag_string"] == "hvc1"


@pytest.mark.parametrize("ext", ["webm", "mkv"])
def test_svtav1_end_to_end(tmp_path, ext):
    src = tmp_path / "in.mkv"
    make_video(src, n_frames=6, width=64, height=48, audio=True)
    dst = tmp_path / f"out.{ext}"
    rep = convert(src, dst, tmp_path, codec="libsvtav1")
    assert rep.status == "ok", rep.message
    streams = probe(dst, "stream=codec_name")["streams"]
    assert streams[0]["codec_name"] == "av1" and len(streams) == 2
    subprocess.run([FFMPEG, "-v", "error", "-xerror", "-i", str(dst), "-f", "null", "-"], check=True)
    with av.open(str(dst)) as c:
        assert sum(1 for _ in c.decode(video=0)) == 6


def test_mov_carries_stereo_metadata_that_ffmpeg_reads(tmp_path):
    src = tmp_path / "in.mkv"
    make_video(src, n_frames=6, width=64, height=48, audio=False)
    dst = tmp_path / "out.mov"
    assert convert(src, dst, tmp_path).status == "ok"
    assert b"vexu" in dst.read_bytes()  # Apple's stereo box: the only one the mov muxer writes for .mov
    with av.open(str(dst)) as c:
        assert any("STEREO3D" in str(k) for k in next(c.decode(video=0)).side_data.keys())


def test_8k_full_sbs_warns(tmp_path):
    from mono2stereo_conv.io.reader import SourceInfo
    from mono2stereo_conv.planner import plan_output

    info = SourceInfo(path="x", width=3840, height=2160, frame_count=10, fps=24.0, time_base=Fraction(1, 24))
    cfg = build_config(overrides={"output": {"layout": "sbs-full", "codec": "libx264"}})
    plan = plan_output(info, tmp_path / "o.mkv", cfg)
    assert len(plan.warnings) == 1 and "7680x2160" in plan.warnings[0] and "sbs-half" in plan.warnings[0]
    cfg = build_config(overrides={"output": {"layout": "sbs-half", "codec": "libx264"}})
    assert plan_output(info, tmp_path / "o.mkv", cfg).warnings == []


# --- failures and status -----------------------------------------------------------------------------------
def test_input_failure_leaves_no_work_folder(tmp_path):
    src = tmp_path / "in.mkv"
    make_video(src, n_frames=12, width=64, height=48, audio=False)
    depth = tmp_path / "short.mkv"
    make_depth_video(depth, depth_ramp(64, 48, 7))  # fails after the first segment was written
    cfg = build_config(overrides={"depth": {"source": "file", "path": str(depth)}, "temporal": {"window": 3},
                                  "output": {"preset": "ultrafast", "segment_frames": 5}, "device": "cpu"})
    rep = convert_file(src, tmp_path / "out" / "o.mkv", cfg, progress=False)
    assert rep.status == "failed" and "depth ends" in rep.message
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == []


def test_interruption_keeps_work_and_resume_finishes(tmp_path, monkeypatch):
    from mono2stereo_conv.io import segments

    src = tmp_path / "in.mkv"
    make_video(src, n_frames=12, width=64, height=48, audio=False)
    dst = tmp_path / "o.mkv"
    real_write, calls = segments.SegmentWriter.write, []

    def interrupted(self, *a, **k):
        calls.append(1)
        if len(calls) == 8:
            raise KeyboardInterrupt
        return real_write(self, *a, **k)

    monkeypatch.setattr(segments.SegmentWriter, "write", interrupted)
    with pytest.raises(KeyboardInterrupt):
        convert(src, dst, tmp_path)
    work = tmp_path / ".o.mkv.m2s-work"
    assert work.is_dir() and (work / "seg_00000.mkv").exists() and not dst.exists()
    monkeypatch.setattr(segments.SegmentWriter, "write", real_write)
    with av.open(str(src)) as c:
        w, h = c.streams.video[0].codec_context.width, c.streams.video[0].codec_context.height
    cfg = build_config(overrides={"depth": {"source": "file", "path": str(tmp_path / f"depth_{w}x{h}_12.mkv")},
                                  "temporal": {"window": 3}, "device": "cpu",
                                  "output": {"codec": "libx264", "preset": "ultrafast", "crf": 12,
                                             "segment_frames": 5, "layout": "sbs-full"}})
    rep = convert_file(src, dst, cfg, progress=False, resume=True)
    assert rep.status == "ok" and rep.resumed_from == 5 and not work.exists()


def test_interrupt_message_names_resume(tmp_path, monkeypatch):
    from mono2stereo_conv import engine

    dst = tmp_path / "o.mkv"
    (tmp_path / ".o.mkv.m2s-work").mkdir()
    assert "--resume" in engine._resume_hint(dst)
    exc = OSError(28, "No space left on device")
    assert engine._is_out_of_space(exc) and "free some space" in engine.describe_failure(exc)
    assert "returned" not in engine.describe_failure(av.error.FFmpegError(22, "Invalid argument"))


def test_partial_output_is_marked_and_not_skipped(tmp_path):
    from mono2stereo_conv.batch import run_batch

    full = tmp_path / "full.mkv"
    make_video(full, n_frames=40, width=64, height=48, audio=False)
    cut = tmp_path / "cut.mp4"
    moov_first = tmp_path / "faststart.mp4"  # the header (which states 40 frames) comes first
    ffmpeg("-i", full, "-c", "copy", "-movflags", "faststart", moov_first)
    data = moov_first.read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])  # the header states 40 frames; fewer remain
    dst = tmp_path / "out.mkv"
    rep = convert(cut, dst, tmp_path)
    assert rep.status == "partial", rep.message
    assert "lost" in rep.message and read_status(dst) == "partial"
    with av.open(str(cut)) as c:
        w, h = c.streams.video[0].codec_context.width, c.streams.video[0].codec_context.height
    cfg = build_config(overrides={"depth": {"source": "file", "path": str(tmp_path / f"depth_{w}x{h}_40.mkv")},
                                  "temporal": {"window": 3}, "device": "cpu",
                                  "output": {"preset": "ultrafast", "segment_frames": 5}})
    before = dst.stat().st_mtime_ns
    run_batch(cfg, [(cut, dst)], skip_existing=True, resume=False, progress=False)
    assert dst.stat().st_mtime_ns != before  # converted again, not skipped
    ok = tmp_path / "ok.mkv"
    assert convert(full, ok, tmp_path).status == "ok" and read_status(ok) == "ok"
    before = ok.stat().st_mtime_ns
    run_batch(cfg, [(full, ok)], skip_existing=True, resume=False, progress=False)
    assert ok.stat().st_mtime_ns == before  # a complete output is skipped
