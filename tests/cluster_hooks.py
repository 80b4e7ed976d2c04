"""Test-side instrumentation of Ray workers (``worker_process_setup_hook``) and of the test process.

* ``M2S_TEST_HASH_DIR``: every picture handed to the encoder is hashed (sha256 of the packed RGB array) into
  ``<dir>/pictures-<pid>.txt`` as ``output-name pts hash`` lines, so that two runs can be compared picture for picture
  (x264 output is not bit-reproducible across different segment cuts).
* ``<dir>/slow`` present: every frame's depth is delayed 50 ms and its encoding 50 ms (the encoder's delay paces the
  segments even when the look-ahead windows let the depth run ahead), so a test can kill a process mid-unit.
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

from mono2stereo_conv.io import segments
from mono2stereo_conv.stages import depth

_encode = segments.SegmentEncoder.encode
_predict = depth.DepthStage._predict


def hash_dir() -> Path | None:
    value = os.environ.get("M2S_TEST_HASH_DIR")
    return Path(value) if value else None


def _hashing_encode(self, images, pts):
    folder = hash_dir()
    if folder is not None and (folder / "slow").exists():
        time.sleep(0.05)
    if folder is not None:
        digest = hashlib.sha256(b"".join(img.tobytes() for img in images)).hexdigest()
        work = next(p for p in self.path.parents if p.name.endswith(".m2s-work"))
        with open(folder / f"pictures-{os.getpid()}.txt", "a") as fh:
            fh.write(f"{work.name[1:-len('.m2s-work')]} {pts} {digest}\n")
    return _encode(self, images, pts)


def _slow_predict(self, batch):
    folder = hash_dir()
    for record in _predict(self, batch):
        if folder is not None and (folder / "slow").exists():
            time.sleep(0.05)
        yield record


def setup() -> None:
    segments.SegmentEncoder.encode = _hashing_encode
    depth.DepthStage._predict = _slow_predict


def collect(folder: Path) -> list[tuple[tuple[str, int], str]]:
    """Every ((output name, pts), hash) written so far (a re-run unit appears twice), then forget them."""
    lines = []
    for f in sorted(folder.glob("pictures-*.txt")):
        lines += [((n, int(p)), h) for n, p, h in (line.split() for line in f.read_text().splitlines())]
        f.unlink()
    return lines
