"""Seeded byte flips of tiny MP4, MKV, AVI and TS files: the reader raises InputError or reads on, never
anything else, and never hangs.

Each variant is opened and read to the end in a worker process (a pool of two) with a time limit, so that a
hang or a crash in FFmpeg shows as a failure instead of stopping the suite.
"""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import numpy as np
import pytest
from corpus import ffmpeg, lavfi_audio, lavfi_video

VARIANTS_PER_FILE = 55  # x 4 containers = 220 variants
TIME_LIMIT_S = 20.0  # per variant; a clean read of these files takes ~20 ms


def _warm_up(_: int) -> None:
    import mono2stereo_conv.io.reader  # noqa: F401 - the import is the warm-up


def _read(path: str) -> str:
    """Open and fully read one file; 'ok' / 'InputError' / the unexpected exception."""
    import av.logging

    from mono2stereo_conv.errors import InputError
    from mono2stereo_conv.io.reader import VideoReader

    av.logging.set_level(av.logging.PANIC)
    try:
        with VideoReader(path) as reader:
            n = sum(1 for _ in reader.frames())
            if n:
                list(reader.frames(start_pts=0, start_index=0))  # the resume path reads the same
        return "ok"
    except InputError:
        return "InputError"
    except Exception as exc:  # noqa: BLE001 - what the test counts
        return f"{type(exc).__name__}: {exc}"


def _sources(root: Path) -> list[Path]:
    out = []
    for ext, extra in ((".mp4", []), (".mkv", []), (".avi", ["-c:v", "mpeg4", "-bf", "1"]),
                       (".ts", ["-f", "mpegts"])):
        path = root / f"seed{ext}"
        codec = extra if ext == ".avi" else ["-c:v", "libx264", "-preset", "ultrafast", "-g", "6", "-bf", "1"]
        ffmpeg(*lavfi_video(size="64x48", rate="12", duration=1), *lavfi_audio(1, rate=8000), *codec,
               "-pix_fmt", "yuv420p", "-c:a", "mp2" if ext == ".ts" else "pcm_s16le" if ext == ".avi" else "aac",
               *(extra if ext == ".ts" else []), str(path))
        out.append(path)
    return out


def _variants(src: Path, n: int, rng: np.random.Generator) -> list[Path]:
    data = np.frombuffer(src.read_bytes(), dtype=np.uint8)
    out = []
    for i in range(n):
        buf = data.copy()
        flips = int(rng.integers(1, 24))
        # Half the variants hit the first 4 KiB (headers, indexes), half anywhere.
        hi = min(len(buf), 4096) if i % 2 == 0 else len(buf)
        where = rng.integers(0, hi, flips)
        buf[where] ^= rng.integers(1, 256, flips, dtype=np.uint8)
        if i % 11 == 10:  # a truncated file too
            buf = buf[: int(rng.integers(16, len(buf)))]
        path = src.with_name(f"{src.stem}_{i:03d}{src.suffix}")
        path.write_bytes(buf.tobytes())
        out.append(path)
    return out


@pytest.fixture(scope="module")
def fuzz_files(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("fuzz")
    rng = np.random.default_rng(20240611)
    files = []
    for src in _sources(root):
        assert _read(str(src)) == "ok"  # the clean file reads
        files += _variants(src, VARIANTS_PER_FILE, rng)
    return files


def test_byte_flips_give_input_errors_or_frames_never_crashes_or_hangs(fuzz_files):
    assert len(fuzz_files) >= 200
    ctx = mp.get_context("spawn")
    outcomes: dict[str, str] = {}
    with ctx.Pool(2, maxtasksperchild=60) as pool:
        pool.map(_warm_up, range(2))  # the workers' start-up (imports) is not part of any variant's time limit
        pending = [(f, pool.apply_async(_read, (str(f),))) for f in fuzz_files]
        for f, res in pending:
            try:
                outcomes[f.name] = res.get(timeout=TIME_LIMIT_S)
            except mp.TimeoutError:
                outcomes[f.name] = "hang"
                pool.terminate()
                break
    bad = {k: v for k, v in outcomes.items() if v not in ("ok", "InputError")}
    assert not bad, f"{len(bad)} of {len(outcomes)} variants failed: {dict(list(bad.items())[:8])}"
    assert len(outcomes) == len(fuzz_files)
    assert 0 < sum(v == "InputError" for v in outcomes.values()) < len(outcomes)  # the flips did something


def test_a_batch_with_damaged_files_converts_every_good_file(fuzz_files, tmp_path):
    """End to end through the CLI: damaged files are reported one line each, the good ones convert, nothing
    escapes as a traceback."""
    import shutil

    from click.testing import CliRunner
    from media import depth_ramp, make_depth_video

    from mono2stereo_conv.cli import main

    batch = tmp_path / "batch"
    batch.mkdir()
    chosen = fuzz_files[:: len(fuzz_files) // 24][:24]  # every container, headers and payload hits, truncations
    for f in chosen:
        shutil.copy(f, batch / f.name)
    good = [p for p in fuzz_files[0].parent.glob("seed.*")]
    for f in good:
        shutil.copy(f, batch / f"good_{f.suffix[1:]}{f.suffix}")
    depth = tmp_path / "depth.mkv"
    make_depth_video(depth, depth_ramp(64, 48, 12))  # the seeds: 12 frames of 64x48
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["convert", str(batch), "-o", str(out), "--depth", str(depth), "--codec",
                                       "libx264", "--encoder-preset", "ultrafast", "--device", "cpu",
                                       "--no-progress", "--name-style", "none"])
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    assert result.exit_code in (0, 1), result.output
    for f in good:
        line = next(ln for ln in result.output.splitlines() if f"good_{f.suffix[1:]}{f.suffix}" in ln)
        assert line.startswith("OK"), line
        assert (out / f"good_{f.suffix[1:]}.mkv").exists()
    assert f"of {len(chosen) + len(good)} file(s) converted" in result.output, result.output[-2000:]
    assert not list(out.rglob(".*.m2s-work")), "a failed input must not leave its work folder"


# -- MPEG-TS whose corruption reaches the stream parameters (PAT/PMT, SPS, ADTS headers) ---------------------
TS_FLIPS_PER_TARGET = 10  # x 3 targets (SPS, PAT, PMT), plus the named header edits of ts_headers.NAMED


def _open_and_plan(path: str, depth: str) -> str:
    """What a conversion does with a file before and while decoding: open it, check a --depth against it, plan
    the output, read every frame; 'ok' / 'InputError' / the unexpected exception."""
    import av.logging

    from mono2stereo_conv.config import build_config
    from mono2stereo_conv.depth.file_source import validate_depth_input
    from mono2stereo_conv.errors import InputError
    from mono2stereo_conv.io.reader import open_input
    from mono2stereo_conv.planner import plan_output

    av.logging.set_level(av.logging.PANIC)
    try:
        with open_input(path) as reader:
            try:
                validate_depth_input(depth, reader.info)
            except InputError:
                pass  # a depth of another shape is refused; the reader's info still had to be possible
            plan_output(reader.info, Path(path).with_suffix(".mkv"), build_config())
            sum(1 for _ in reader.frames())
        return "ok"
    except InputError:
        return "InputError"
    except Exception as exc:  # noqa: BLE001 - what the test counts
        return f"{type(exc).__name__}: {exc}"


@pytest.fixture(scope="module")
def ts_header_files(tmp_path_factory) -> tuple[list[Path], Path]:
    from media import depth_ramp, make_depth_video
    from ts_headers import NAMED, flipped

    root = tmp_path_factory.mktemp("ts_headers")
    seed = root / "seed.ts"
    ffmpeg(*lavfi_video(size="64x48", rate="12", duration=1), *lavfi_audio(1, rate=8000), "-c:v", "libx264",
           "-preset", "ultrafast", "-g", "6", "-bf", "1", "-pix_fmt", "yuv420p", "-c:a", "aac", "-f", "mpegts",
           str(seed))
    data = seed.read_bytes()
    files = []
    for name, make in NAMED.items():
        files.append(root / f"{name}.ts")
        files[-1].write_bytes(make(data))
    rng = np.random.default_rng(20261221)
    for where in ("sps", "pat", "pmt"):
        for i in range(TS_FLIPS_PER_TARGET):
            files.append(root / f"{where}_{i:02d}.ts")
            files[-1].write_bytes(flipped(data, where, rng))
    depth = root / "depth.mkv"
    make_depth_video(depth, depth_ramp(64, 48, 12))
    return files, depth


def _ffprobe_video_size(path: Path) -> str:
    import subprocess

    from corpus import ffprobe_exe

    return subprocess.run([ffprobe_exe(), "-v", "error", "-select_streams", "v:0", "-show_entries",
                           "stream=width,height", "-of", "csv=p=0", str(path)], capture_output=True,
                          text=True).stdout.split()[0]


def test_ts_header_corruption_reaches_the_stream_parameters_and_never_crashes(ts_header_files):
    files, depth = ts_header_files
    # the corruption reaches what the container says: FFmpeg's own prober sees a 0x0 video stream
    assert _ffprobe_video_size(files[0]) == "0,0" and files[0].name == "video_pid_empty.ts"
    ctx = mp.get_context("spawn")
    outcomes: dict[str, str] = {}
    with ctx.Pool(2, maxtasksperchild=60) as pool:
        pool.map(_warm_up, range(2))
        pending = [(f, pool.apply_async(_open_and_plan, (str(f), str(depth)))) for f in files]
        for f, res in pending:
            try:
                outcomes[f.name] = res.get(timeout=TIME_LIMIT_S)
            except mp.TimeoutError:
                outcomes[f.name] = "hang"
                pool.terminate()
                break
    bad = {k: v for k, v in outcomes.items() if v not in ("ok", "InputError")}
    assert not bad, f"{len(bad)} of {len(outcomes)} variants failed: {dict(list(bad.items())[:8])}"
    assert len(outcomes) == len(files)
    # a video stream that decodes nothing (no packets, or declared as another codec) is refused, not read as 0x0
    assert all(outcomes[f"{n}.ts"] == "InputError" for n in ("video_pid_empty", "video_as_mpeg2", "pids_swapped"))


def test_a_batch_of_ts_with_damaged_headers_with_default_options(ts_header_files, tmp_path, monkeypatch):
    """`m2s convert FOLDER -o OUT --depth D`, progress bars on: one line per file, no traceback; damaged audio
    headers cost the sound that does not decode, not the file."""
    import shutil

    from click.testing import CliRunner
    from ts_headers import NAMED

    from mono2stereo_conv.cli import main

    files, depth = ts_header_files
    batch = tmp_path / "batch"
    batch.mkdir()
    for f in files[:len(NAMED)]:
        shutil.copy(f, batch / f.name)
    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    r = CliRunner().invoke(main, ["convert", str(batch), "-o", str(tmp_path / "out"), "--depth", str(depth)])
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output and "unexpected" not in r.output and r.exit_code == 1, r.output
    refused = ("video_pid_empty", "video_as_mpeg2", "video_as_hevc", "pids_swapped")  # no video frame decodes
    for name in NAMED:
        line = next(ln for ln in r.output.splitlines() if f"{batch / name}.ts" in ln and ("OK" in ln or "FAILED" in ln))
        assert ("FAILED" in line) == (name in refused), line
    for name in ("adts_rate_reserved", "adts_no_channels", "audio_as_mp2"):
        assert (tmp_path / "out" / f"{name}_LRF_Full_SBS.mkv").exists()
    assert "no sample rate in its header" in r.output and "could not be decoded; their sound is missing" in r.output


def test_a_picture_size_change_mid_stream_is_scaled_to_the_first_size(tmp_path):
    """A broadcast recording that switches resolution (two MPEG-TS joined, as a channel change gives): every
    frame has the first frame's size, as FFmpeg's own conversion gives it, with a warning."""
    from mono2stereo_conv.io.reader import VideoReader

    parts = []
    for size in ("64x48", "96x64"):
        parts.append(tmp_path / f"{size}.ts")
        ffmpeg(*lavfi_video(size=size, rate="12", duration=0.5), "-c:v", "libx264", "-preset", "ultrafast",
               "-pix_fmt", "yuv420p", "-f", "mpegts", str(parts[-1]))
    joined = tmp_path / "joined.ts"
    joined.write_bytes(b"".join(p.read_bytes() for p in parts))
    with VideoReader(joined) as reader:
        shapes = {f.rgb.shape for f in reader.frames()}
        assert (reader.info.width, reader.info.height) == (64, 48) and shapes == {(48, 64, 3)}
        assert any("size changes from 64x48 to 96x64" in w for w in reader.decode_errors), reader.decode_errors


def test_an_impossible_container_frame_rate_gives_way_to_the_decoded_timestamps():
    from fractions import Fraction
    from types import SimpleNamespace

    from mono2stereo_conv.io.reader import _frame_rate

    peek = [SimpleNamespace(best_effort_timestamp=3600 * i) for i in (0, 2, 1, 3)]  # 25 fps at 1/90000
    for header in (Fraction(5, 3533), Fraction(90000), Fraction(250)):  # damaged, > 1 frame per tick, 10x off
        fps, note = _frame_rate(SimpleNamespace(average_rate=header, guessed_rate=None,
                                                time_base=Fraction(1, 90000)), peek)
        assert fps == 25.0 and "impossible" in note and str(header) in note
    fine = SimpleNamespace(average_rate=Fraction(24000, 1001), guessed_rate=None, time_base=Fraction(1, 90000))
    assert _frame_rate(fine, peek) == (24000 / 1001, "")  # within the agreement: the container's own rate


def test_a_depth_file_whose_header_says_0x0_is_refused_in_one_line(ts_header_files):
    from mono2stereo_conv.depth.file_source import validate_depth_input
    from mono2stereo_conv.errors import InputError
    from mono2stereo_conv.io.reader import VideoReader

    files, _ = ts_header_files
    with VideoReader(files[0].with_name("seed.ts")) as reader:
        info = reader.info
    with pytest.raises(InputError, match="no depth map could be decoded"):
        validate_depth_input(files[0], info)  # video_pid_empty.ts: a 0x0 video stream without packets
