"""The segment encoder repairs an impossible DTS from the encoder (libx265's short-flush bug, x265 issue #781)."""

from __future__ import annotations

import json
from fractions import Fraction

import av
import numpy as np
import pytest

from mono2stereo_conv.io.segments import EncodeSettings, SegmentEncoder, repaired_dts, timestamps_path
from mono2stereo_conv.io.source_meta import Colour


@pytest.mark.parametrize("pts, dts, previous, expected", [
    (208, 206, None, 206),                  # a valid DTS is kept
    (208, 3096267693031626, None, 208),     # after the PTS (the garbage seen from libx265): the PTS
    (208, -3096267693031418, None, 208),    # far before the PTS: the PTS
    (250, 240, 240, 241),                   # not after the previous DTS: the next tick
    (240, 240, 240, 240),                   # no valid value fits: left for the muxer to report
    (208, None, None, None),                # no DTS: nothing to repair
])
def test_repaired_dts(pts, dts, previous, expected):
    assert repaired_dts(pts, dts, previous, max_lag=32 * 42) == expected


class _GarbageDts:
    """A stream whose encoder returns packets with libx265's uninitialised DTS (PTS + 3.1e15)."""

    def __init__(self, stream):
        self._stream = stream

    def encode(self, frame=None):
        packets = self._stream.encode(frame)
        for packet in packets:
            packet.dts = packet.pts + 3096267693031418
        return packets


def test_a_one_frame_x265_segment_with_a_garbage_dts_is_written(tmp_path):
    settings = EncodeSettings(codec="libx265", crf=28, preset="ultrafast", pix_fmt="yuv420p", width=64, height=48,
                              time_base=Fraction(1, 1000), rate=Fraction(24), colour=Colour(1, 1, 1, 1))
    path = tmp_path / "seg_00001.mkv"
    enc = SegmentEncoder(path, settings)
    enc._streams = [_GarbageDts(st) for st in enc._streams]  # noqa: SLF001 - the encoder's misbehaviour, simulated
    enc.encode([np.full((48, 64, 3), 128, np.uint8)], 208)
    enc.close()
    packets = json.loads(timestamps_path(path).read_text())["packets"]
    assert [(k, pts, dts) for k, pts, dts, _ in packets] == [(0, 208, 208)]
    with av.open(str(path)) as c:
        assert len(list(c.decode(video=0))) == 1
