"""Make the README's depth-script and floating-window pictures: a 3-shot film of scikit-image pictures with a
depth video of known depth (a near box entering through the left edge, a deep shot, a box at the right edge),
then `m2s analyze` and one converted frame.

    python docs/depth_script_demo.py OUT_FOLDER
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import av
import cv2
import numpy as np
from skimage import data

W, H, FPS = 640, 360, 24
SHOTS = [(data.astronaut, 96), (data.coffee, 72), (data.chelsea, 96)]


def depth_of(shot: int, i: int) -> np.ndarray:
    """Relative disparity (near = bright) of frame i of a shot."""
    ys = np.linspace(0, 1, H, dtype=np.float32)[:, None]
    depth = np.broadcast_to(0.15 + 0.05 * ys, (H, W)).copy()  # a wall, a little nearer towards the bottom
    if shot == 0:  # a box enters through the left edge at 1 s, stays, leaves at 3 s
        x0 = -120 + min(max(i - 24, 0), 24) * 4 - max(i - 72, 0) * 6
        depth[60:300, max(0, x0):max(0, x0 + 120)] = 0.9
    elif shot == 1:  # a deep shot: a near object in the middle, far background
        depth[:, :] = 0.05 + 0.9 * ys ** 2
        depth[120:260, 260:380] = 1.0
    else:  # a box standing at the right edge
        depth[40:320, W - 90:] = 0.85
    return np.clip(np.rint(depth * 255), 0, 255).astype(np.uint8)


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    film, depth = out / "demo.mp4", out / "demo_depth.mkv"
    with av.open(str(film), "w") as vout, av.open(str(depth), "w") as dout:
        vs = vout.add_stream("libx264", rate=FPS)
        vs.width, vs.height, vs.pix_fmt = W, H, "yuv420p"
        ds = dout.add_stream("ffv1", rate=FPS)
        ds.width, ds.height, ds.pix_fmt = W, H, "gray"
        index = 0
        for shot, (picture, frames) in enumerate(SHOTS):
            base = cv2.resize(picture(), (W + 64, H), interpolation=cv2.INTER_AREA)
            for i in range(frames):
                rgb = np.ascontiguousarray(base[:, i * 64 // frames: i * 64 // frames + W])  # a slow pan
                for stream, container, frame in ((vs, vout, av.VideoFrame.from_ndarray(rgb, format="rgb24")),
                                                 (ds, dout, av.VideoFrame.from_ndarray(depth_of(shot, i), format="gray"))):
                    frame.pts = index
                    for packet in stream.encode(frame):
                        container.mux(packet)
                index += 1
        for stream, container in ((vs, vout), (ds, dout)):
            for packet in stream.encode():
                container.mux(packet)
    m2s = [sys.executable, "-m", "mono2stereo_conv.cli"]
    subprocess.run([*m2s, "analyze", str(film), "--depth", str(depth), "-o", str(out / "script"), "--no-progress"],
                   check=True)
    subprocess.run([*m2s, "preview", str(film), "--depth", str(depth), "--at", "2.0", "-o", str(out / "preview.png")],
                   check=True)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
