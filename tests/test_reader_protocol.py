"""Both readers implement :class:`mono2stereo_conv.io.types.Reader`; the types module imports nothing heavy."""

from __future__ import annotations

import json
import subprocess
import sys
from fractions import Fraction

import numpy as np
from media import make_video
from PIL import Image
from skimage import data

from mono2stereo_conv.io.reader import ImageReader, VideoReader, open_input
from mono2stereo_conv.io.types import IMAGE_TIME_BASE, Reader


def _image_folder(folder):
    folder.mkdir()
    picture = data.astronaut()[::4, ::4]
    for i in range(3):
        Image.fromarray(np.roll(picture, 5 * i, axis=1)).save(folder / f"img{i:02d}.png")
    return folder


def _check_protocol(reader, video: bool) -> list:
    assert isinstance(reader, Reader)
    assert reader.is_video is video
    assert reader.lost_frames == 0 and reader.decode_errors == []
    frames = list(reader.frames())
    assert reader.lost_frames == 0
    reader.close()
    return frames


def test_video_reader_is_a_reader(tmp_path):
    path = tmp_path / "clip.mp4"
    make_video(path, n_frames=6, audio=False)
    reader = open_input(path)
    assert type(reader) is VideoReader
    frames = _check_protocol(reader, video=True)
    assert len(frames) == 6 and frames[0].time_base == reader.info.time_base
    assert [f.pts for f in frames] == sorted({f.pts for f in frames})


def test_image_reader_is_a_reader_and_stamps_its_frames(tmp_path):
    reader = open_input(_image_folder(tmp_path / "seq"))
    assert type(reader) is ImageReader
    frames = _check_protocol(reader, video=False)
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.pts for f in frames] == [0, 1, 2]
    assert {f.time_base for f in frames} == {IMAGE_TIME_BASE}
    assert [f.exact_time for f in frames] == [Fraction(0), Fraction(1, 25), Fraction(2, 25)]
    again = list(ImageReader(tmp_path / "seq").frames(start_index=2))
    assert [(f.index, f.pts) for f in again] == [(2, 2)]


def test_an_object_without_the_attributes_is_no_reader():
    class Partial:
        info = None
        decode_errors: list = []

        def frames(self):
            return iter(())

        def close(self):
            pass

    assert not isinstance(Partial(), Reader)


PROBE = """
import json, sys
import mono2stereo_conv.io.types
print(json.dumps(sorted(m for m in ("torch", "av", "cv2", "numba", "PIL", "tifffile", "mono2stereo_conv.io.reader")
                        if m in sys.modules)))
"""


def test_types_module_imports_no_heavy_module():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
