"""MPEG-TS files whose corruption reaches the stream parameters: the PMT rewritten with a valid CRC (so the
demuxer believes it: another PID, another stream type, PIDs swapped), every ADTS header of the AAC stream
edited (sample-rate index, channel count), seeded byte flips in the H.264 SPS or in the PAT/PMT."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def crc32_mpeg(data: bytes) -> int:
    """The CRC of MPEG-2 PSI sections (polynomial 0x04C11DB7, initial 0xFFFFFFFF, not reflected)."""
    crc = 0xFFFFFFFF
    for b in data:
        crc ^= b << 24
        for _ in range(8):
            crc = ((crc << 1) ^ 0x04C11DB7) & 0xFFFFFFFF if crc & 0x80000000 else (crc << 1) & 0xFFFFFFFF
    return crc


def _sections(buf: bytes) -> dict[str, tuple[int, int]]:
    """(offset of table_id, section length) of the first PAT and PMT sections."""
    out: dict[str, tuple[int, int]] = {}
    pmt_pid = None
    for off in range(0, len(buf) - 187, 188):
        if buf[off] != 0x47 or not buf[off + 1] & 0x40:  # sync byte, payload unit start
            continue
        pid = ((buf[off + 1] & 0x1F) << 8) | buf[off + 2]
        start = off + 4 + (1 + buf[off + 4] if (buf[off + 3] >> 4) & 2 else 0)
        table = start + 1 + buf[start]  # after the pointer field
        length = 3 + (((buf[table + 1] & 0x0F) << 8) | buf[table + 2])
        if pid == 0 and "pat" not in out:
            out["pat"] = (table, length)
            pmt_pid = ((buf[table + 10] & 0x1F) << 8) | buf[table + 11]
        elif pid == pmt_pid and "pmt" not in out:
            out["pmt"] = (table, length)
    return out


def _es_entries(sec: bytearray) -> list[int]:
    """Offsets of the PMT's elementary-stream entries (stream_type, then the PID in the next two bytes)."""
    i, out = 12 + (((sec[10] & 0x0F) << 8) | sec[11]), []
    while i < len(sec) - 4:
        out.append(i)
        i += 5 + (((sec[i + 3] & 0x0F) << 8) | sec[i + 4])
    return out


def rewrite_psi(data: bytes, which: str, edit: Callable[[bytearray], None]) -> bytes:
    """Every copy of the first ``which`` ("pat" or "pmt") section edited by ``edit``, its CRC made valid."""
    buf = bytearray(data)
    table, length = _sections(buf)[which]
    original = bytes(buf[table:table + length])
    i = buf.find(original)
    while i >= 0:
        sec = bytearray(original)
        edit(sec)
        sec[-4:] = crc32_mpeg(bytes(sec[:-4])).to_bytes(4, "big")
        buf[i:i + length] = sec
        i = buf.find(original, i + length)
    return bytes(buf)


def _stream_type(entry: int, value: int):
    def edit(sec: bytearray) -> None:
        sec[_es_entries(sec)[entry]] = value
    return edit


def _pid(entry: int, pid: int):
    def edit(sec: bytearray) -> None:
        i = _es_entries(sec)[entry]
        sec[i + 1], sec[i + 2] = (sec[i + 1] & 0xE0) | (pid >> 8), pid & 0xFF
    return edit


def _swap_pids(sec: bytearray) -> None:
    a, b = _es_entries(sec)[:2]
    sec[a + 1:a + 3], sec[b + 1:b + 3] = bytes(sec[b + 1:b + 3]), bytes(sec[a + 1:a + 3])


def _adts(data: bytes, edit: Callable[[bytearray, int], None]) -> bytes:
    buf = bytearray(data)
    i = buf.find(b"\xff\xf1")
    while i >= 0:
        edit(buf, i)
        i = buf.find(b"\xff\xf1", i + 7)
    return bytes(buf)


def _rate_index(value: int):
    def edit(buf: bytearray, i: int) -> None:
        buf[i + 2] = (buf[i + 2] & 0xC3) | (value << 2)
    return edit


def _channels(value: int):
    def edit(buf: bytearray, i: int) -> None:
        buf[i + 2] = (buf[i + 2] & 0xFE) | (value >> 2)
        buf[i + 3] = (buf[i + 3] & 0x3F) | ((value & 3) << 6)
    return edit


# seed: H.264 (entry 0) + AAC in ADTS (entry 1), as FFmpeg's mpegts muxer writes them
NAMED: dict[str, Callable[[bytes], bytes]] = {
    "video_pid_empty": lambda d: rewrite_psi(d, "pmt", _pid(0, 0x1FF0)),  # a video stream without packets
    "video_as_mpeg2": lambda d: rewrite_psi(d, "pmt", _stream_type(0, 0x02)),
    "video_as_hevc": lambda d: rewrite_psi(d, "pmt", _stream_type(0, 0x24)),
    "video_as_private": lambda d: rewrite_psi(d, "pmt", _stream_type(0, 0x06)),
    "pids_swapped": lambda d: rewrite_psi(d, "pmt", _swap_pids),
    "audio_as_mp2": lambda d: rewrite_psi(d, "pmt", _stream_type(1, 0x03)),
    "audio_pid_empty": lambda d: rewrite_psi(d, "pmt", _pid(1, 0x1FF1)),
    "adts_rate_reserved": lambda d: _adts(d, _rate_index(15)),
    "adts_rate_7350": lambda d: _adts(d, _rate_index(12)),
    "adts_no_channels": lambda d: _adts(d, _channels(0)),
}


def flipped(data: bytes, where: str, rng: np.random.Generator) -> bytes:
    """1-3 seeded byte flips in the SPS (``"sps"``) or in the PAT/PMT (``"pat"``, ``"pmt"``, CRC made valid)."""
    flips = int(rng.integers(1, 4))
    if where == "sps":
        buf = np.frombuffer(data, dtype=np.uint8).copy()
        start = data.find(b"\x00\x00\x01\x67") + 4
        at = rng.integers(start, start + 16, flips)
        buf[at] ^= rng.integers(1, 256, flips, dtype=np.uint8)
        return buf.tobytes()
    _, length = _sections(data)[where]
    at = rng.integers(3, length - 4, flips)  # past table_id and section_length, before the CRC
    values = rng.integers(1, 256, flips)

    def edit(sec: bytearray) -> None:  # the same flips in every copy of the section
        for i, v in zip(at, values, strict=True):
            sec[i] ^= int(v)
    return rewrite_psi(data, where, edit)
