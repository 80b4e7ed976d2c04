"""``python tests/slow_convert.py ARGS``: ``m2s ARGS`` with every frame's depth and every frame's encoding delayed, so
that a test can kill the process in the middle of a file (the delay lives here, not in the product). The encoder's
delay paces the segments even when the look-ahead windows have let the depth stage run far ahead."""

import sys
import time

from mono2stereo_conv.cli import main
from mono2stereo_conv.io import segments
from mono2stereo_conv.stages import depth

_predict = depth.DepthStage._predict
_encode = segments.SegmentEncoder.encode


def _slow_predict(self, batch):
    for record in _predict(self, batch):
        time.sleep(0.05)
        yield record


def _slow_encode(self, images, pts):
    time.sleep(0.03)
    return _encode(self, images, pts)


depth.DepthStage._predict = _slow_predict
segments.SegmentEncoder.encode = _slow_encode
sys.exit(main(sys.argv[1:]))
