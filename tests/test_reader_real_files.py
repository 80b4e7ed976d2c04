"""The video reader on real-world-like files (tests/corpus.py), checked against FFmpeg's own decode."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from corpus import (CORRUPT_FRAMES, PATCH_RGB, ffmpeg_rgb_frames, ffprobe_count_frames,
                    ffprobe_frames)

from mono2stereo_conv.errors import InputError
from mono2stereo_conv.io.reader import VideoReader

PLAIN_KINDS = ["packed_b_avi", "mpeg4_avi", "h264_ts_offset", "mpeg2_ts", "h264_mkv", "h264_mp4", "vfr_mkv",
               "mkv_long_audio", "mp4_editlist", "dvd_anamorphic", "hdv_anamorphic", "bt709_patch",
               "latin1_title", "undecodable_streams", "mov_timecode", "corrupt_packet", "tagged_mkv", "tagged_mp4"]
BWDIF = "bwdif=mode=send_frame:parity=auto:deint=interlaced"
FFMPEG_VF: dict[str, str] = {}


def read_all(path, **kw):
    reader = VideoReader(path, **kw.pop("reader_kw", {}))
    frames = list(reader.frames(**kw))
    return reader, frames


def assert_same_pictures(ours, theirs, tol_mean=0.6, tol_max=12):
    assert len(ours) == len(theirs)
    for i, (a, b) in enumerate(zip(ours, theirs)):
        diff = np.abs(a.astype(np.int16) - b.astype(np.int16))
        assert diff.mean() <= tol_mean and diff.max() <= tol_max, (i, diff.mean(), diff.max())


@pytest.mark.parametrize("kind", PLAIN_KINDS)
def test_every_frame_in_display_order_as_ffmpeg_decodes_it(corpus, kind):
    path = corpus.path(kind)
    reader, frames = read_all(path)
    ff = ffmpeg_rgb_frames(path, reader.info.width, reader.info.height, vf=FFMPEG_VF.get(kind))
    assert_same_pictures([f.rgb for f in frames], ff)
    assert [f.index for f in frames] == list(range(len(frames)))
    pts = [f.pts for f in frames]
    assert all(b > a for a, b in zip(pts, pts[1:])), "timestamps must increase"
    probe = [d.get("best_effort_timestamp") for d in ffprobe_frames(path)]
    assert len(probe) == len(pts)
    known = [(ours, int(p)) for ours, p in zip(pts, probe) if p not in (None, "N/A")]
    assert len(known) >= len(pts) - 1
    assert [a for a, _ in known] == [b for _, b in known]


def test_packed_b_frames_come_out_in_display_order(corpus):
    reader, frames = read_all(corpus.path("packed_b_avi"))
    pts = [f.pts for f in frames]
    assert pts == list(range(pts[0], pts[0] + len(pts)))  # AVI: one tick per frame, no gaps, no swaps
    assert reader.info.frame_count_exact is False  # its index counts the packed placeholders


def test_ts_keeps_its_real_start_time(corpus):
    reader, frames = read_all(corpus.path("h264_ts_offset"))
    assert reader.info.start_time == pytest.approx(11.4, abs=0.05)
    assert frames[0].time == pytest.approx(reader.info.start_time)
    assert frames[-1].time == pytest.approx(11.4 + 74 / 25, abs=0.05)


@pytest.mark.parametrize("kind,exact", [("h264_mp4", True), ("mp4_editlist", True), ("bt709_patch", True),
                                        ("vfr_mkv", False), ("mkv_long_audio", False), ("packed_b_avi", False),
                                        ("h264_ts_offset", False)])
def test_frame_count_is_exact_only_where_the_container_says_it(corpus, kind, exact):
    reader, frames = read_all(corpus.path(kind))
    assert reader.info.frame_count_exact is exact
    if exact:
        assert reader.info.frame_count == len(frames)
    assert reader.lost_frames == 0 and reader.decode_errors == []


def test_edit_list_count_excludes_the_hidden_frames(corpus):
    reader, frames = read_all(corpus.path("mp4_editlist"))
    assert reader.info.frame_count == len(frames) == ffprobe_count_frames(corpus.path("mp4_editlist")) < 50


def test_bt709_patch_decodes_with_the_bt709_matrix(corpus):
    path = corpus.path("bt709_patch")
    reader, frames = read_all(path)
    assert (reader.info.color_primaries, reader.info.color_transfer, reader.info.color_matrix,
            reader.info.color_range) == ("bt709", "bt709", "bt709", "tv")
    ours = frames[0].rgb[40:80, 50:110].reshape(-1, 3).mean(axis=0)
    assert np.all(np.abs(ours - PATCH_RGB) <= 2), ours
    ff709 = ffmpeg_rgb_frames(path, 160, 120, vf="scale=in_color_matrix=bt709:in_range=tv,format=rgb24")[0]
    assert np.all(np.abs(ours - ff709[40:80, 50:110].reshape(-1, 3).mean(axis=0)) <= 2)
    ff601 = ffmpeg_rgb_frames(path, 160, 120, vf="scale=in_color_matrix=bt601:in_range=tv,format=rgb24")[0]
    assert np.abs(ff601[60, 80].astype(int) - PATCH_RGB).max() > 2  # the test tells the matrices apart


def test_hdr10_tags_and_side_data_are_recorded(corpus):
    reader, frames = read_all(corpus.path("hdr10_hevc"), high_bit_depth=True)
    info = reader.info
    assert (info.color_primaries, info.color_transfer, info.color_matrix) == ("bt2020", "smpte2084", "bt2020nc")
    assert info.bit_depth == 10 and frames[0].rgb.dtype == np.uint16
    md = info.mastering_display
    assert md["green"] == pytest.approx((0.265, 0.69)) and md["red"] == pytest.approx((0.68, 0.32))
    assert md["blue"] == pytest.approx((0.15, 0.06)) and md["white_point"] == pytest.approx((0.3127, 0.329))
    assert md["max_luminance"] == pytest.approx(1000) and md["min_luminance"] == pytest.approx(0.0001)
    assert info.content_light == {"max_cll": 1000, "max_fall": 400}
    assert info.mastering_display_x265 == "G(13250,34500)B(7500,3000)R(34000,16000)WP(15635,16450)L(10000000,1)"


def test_hdr10_pictures_use_the_bt2020_matrix(corpus):
    # swscale 5.1 (ffmpeg here) and 8.1 (PyAV) upsample 10-bit chroma differently at saturated edges, so the
    # pictures are compared by which of FFmpeg's conversions they are closest to.
    path = corpus.path("hdr10_hevc")
    _, frames = read_all(path)
    ours = np.stack([f.rgb for f in frames]).astype(np.int16)
    dist = {m: np.abs(ours - ffmpeg_rgb_frames(path, 128, 96, vf=f"scale=in_color_matrix={m}:in_range=tv,"
                                                               "format=rgb24")).mean()
            for m in ("bt2020", "bt709", "bt601")}
    assert min(dist, key=dist.get) == "bt2020" and dist["bt2020"] < 5, dist


def test_ten_bit_ramp_keeps_its_levels(corpus):
    path = corpus.path("ramp_10bit")
    reader, frames = read_all(path, high_bit_depth=True)
    rgb = frames[0].rgb
    assert rgb.dtype == np.uint16 and reader.info.bit_depth == 10
    for c in range(3):
        assert len(np.unique(rgb[..., c])) > 256
    ff = ffmpeg_rgb_frames(path, 128, 64, pix_fmt="rgb48le")[0]
    assert np.abs(rgb.astype(np.int32) - ff).max() <= 256  # within one 8-bit step of FFmpeg's conversion
    _, low = read_all(path)
    assert low[0].rgb.dtype == np.uint8
    _, eight = read_all(corpus.path("h264_mkv"), high_bit_depth=True)
    assert eight[0].rgb.dtype == np.uint8  # 8-bit sources stay on the uint8 path


@pytest.mark.parametrize("kind,sar,dar", [("dvd_anamorphic", Fraction(32, 27), Fraction(16, 9)),
                                          ("hdv_anamorphic", Fraction(4, 3), Fraction(16, 9)),
                                          ("h264_mkv", Fraction(1), Fraction(4, 3))])
def test_sample_and_display_aspect_are_recorded(corpus, kind, sar, dar):
    info = VideoReader(corpus.path(kind)).info
    assert info.sample_aspect_ratio == sar and info.display_aspect_ratio == dar


@pytest.mark.parametrize("kind", ["interlaced_h264", "interlaced_mpeg2"])
def test_interlaced_sources_are_detected_and_deinterlaced(corpus, kind):
    path = corpus.path(kind)
    reader, frames = read_all(path)
    assert reader.info.interlaced and reader.info.deinterlaced and reader.info.field_order == "tt"
    assert any("deinterlaced" in w for w in reader.info.warnings)
    ff = ffmpeg_rgb_frames(path, 160, 120, vf=BWDIF)
    assert_same_pictures([f.rgb for f in frames], ff)
    raw_reader, raw = read_all(path, reader_kw={"deinterlace": "off"})
    assert not raw_reader.info.deinterlaced and raw_reader.info.warnings == []
    # Raw interlaced frames: chroma converted field by field, as FFmpeg's scale=interl=-1 does.
    assert_same_pictures([f.rgb for f in raw], ffmpeg_rgb_frames(path, 160, 120, vf="scale=interl=-1,format=rgb24"))
    assert [f.pts for f in raw] == [f.pts for f in frames]  # one frame per frame, rate kept
    diff = [np.abs(a.rgb.astype(int) - b.rgb).mean() for a, b in zip(frames, raw)]
    assert max(diff) > 1.0  # deinterlacing changed the pictures


def test_progressive_sources_are_not_deinterlaced(corpus):
    info = VideoReader(corpus.path("h264_mkv")).info
    assert not info.interlaced and not info.deinterlaced and info.field_order == "progressive"
    forced = VideoReader(corpus.path("h264_mkv"), deinterlace="on").info
    assert forced.deinterlaced
    with pytest.raises(ValueError):
        VideoReader(corpus.path("h264_mkv"), deinterlace="maybe")


RESUME_KINDS = ["packed_b_avi", "mpeg4_avi", "h264_ts_offset", "mpeg2_ts", "h264_mkv", "h264_mp4", "vfr_mkv",
                "mp4_editlist", "dvd_anamorphic", "hdv_anamorphic", "interlaced_mpeg2", "corrupt_packet"]


@pytest.mark.parametrize("kind", RESUME_KINDS)
def test_resume_is_exact_at_every_start(corpus, kind):
    reader, full = read_all(corpus.path(kind))
    n = len(full)
    for start in sorted({1, 5, 12, 13, n // 2, n - 1}):
        got = list(reader.frames(start_pts=full[start - 1].pts + 1, start_index=start))
        assert [(f.index, f.pts) for f in got] == [(f.index, f.pts) for f in full[start:]], start
        assert all(np.array_equal(a.rgb, b.rgb) for a, b in zip(got, full[start:])), start


@pytest.mark.parametrize("kind", ["h264_ts_offset", "mpeg2_ts", "h264_mkv", "h264_mp4", "packed_b_avi"])
def test_resume_in_the_middle_seeks(corpus, kind):
    reader, full = read_all(corpus.path(kind))
    start = len(full) * 2 // 3
    got = list(reader.frames(start_pts=full[start - 1].pts + 1, start_index=start))
    assert reader.resume_method == "seek" and len(got) == len(full) - start


def test_corrupt_packet_loses_what_ffmpeg_loses(corpus):
    path = corpus.path("corrupt_packet")
    reader, frames = read_all(path)
    assert len(frames) == ffprobe_count_frames(path) == CORRUPT_FRAMES - 1
    assert reader.lost_frames == 1 and len(reader.decode_errors) == 1
    assert "could not be decoded" in reader.decode_errors[0]
    clean, _ = read_all(corpus.path("h264_mkv"))
    assert clean.lost_frames == 0 and clean.decode_errors == []


def test_video_without_decoder_is_a_one_line_input_error(corpus):
    with pytest.raises(InputError, match="cannot decode") as err:
        VideoReader(corpus.path("unknown_video_codec"))
    assert "\n" not in str(err.value)


def test_streams_without_decoder_are_recorded_not_fatal(corpus):
    reader, frames = read_all(corpus.path("undecodable_streams"))
    assert [(i, t) for i, t, _ in reader.info.undecodable_streams] == [(1, "audio"), (2, "subtitle")]
    assert len(frames) == 25
    tc, _ = read_all(corpus.path("mov_timecode"))
    assert [t for _, t, _ in tc.info.undecodable_streams] == ["data"]


def test_latin1_metadata_opens(corpus):
    reader, frames = read_all(corpus.path("latin1_title"))
    assert len(frames) == 25
    # the two Latin-1 bytes (not UTF-8) become U+FFFD each; the rest of the title is kept, in order
    assert reader._container.metadata["title"] == "Cafe \ufffd Noe \ufffd"


@pytest.mark.parametrize("kind", ["tagged_mkv", "tagged_mp4"])
def test_cover_art_is_not_the_video(corpus, kind):
    reader, frames = read_all(corpus.path(kind))
    assert reader.info.video_stream_index == 0 and reader.info.width == 160 and len(frames) == 50
