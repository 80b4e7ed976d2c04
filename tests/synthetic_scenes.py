"""Synthetic stereo video with exact right views: layered scenes textured with scikit-image's photographs.

A scene is a stack of flat layers (far to near), each a photograph (optionally cut to a disc or a rectangle) on a
fronto-parallel plane of constant pixel disparity ``d``. A camera at lateral position ``c`` (in units of the stereo
baseline) sees a layer point of texture column ``u`` at ``x = u + offset - c * d`` (``offset``: the layer's own
motion plus the camera's pan); the right eye is the camera at ``c + 1``, so ``right[y, x - d] = left[y, x]``, the
synthesis convention. Both views are RENDERED from the layers (bilinear resampling of the textures, alpha-
composited far to near, anti-aliased edges): the right view has no holes and is the ground truth of every
disocclusion. The disparity map is that of the nearest layer covering each left-view pixel (alpha >= 0.5).

Used by ``benchmarks/bench_temporal_fill.py`` (at any size) and ``tests/test_temporal_fill.py`` (small sizes).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from skimage import data


@dataclass(frozen=True)
class Layer:
    """One plane: ``texture`` (h, w, 3) uint8 placed with its top-left at (``x0``, ``y0``) in the frame at c = 0,
    offset 0; ``disparity`` in pixels; ``shape`` ``"full"``, ``"rect"`` or ``"disc"``; ``velocity`` its own motion
    (x, y) in pixels per frame."""

    texture: np.ndarray
    disparity: float
    x0: float = 0.0
    y0: float = 0.0
    shape: str = "full"
    velocity: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class Shot:
    layers: list[Layer]
    frames: int
    camera_step: float = 0.0  # lateral camera move per frame, baseline units (c = step * frame)
    pan_step: float = 0.0  # uniform image shift per frame (a pan), pixels


@dataclass
class Sequence:
    """Frames of one synthetic video: ``left``/``right`` (N, H, W, 3) uint8, ``disparity`` (N, H, W) float32 of the
    left views, ``cuts`` the first frame of every shot after the first."""

    name: str
    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    cuts: list[int] = field(default_factory=list)


def _alpha(layer: Layer) -> np.ndarray:
    h, w = layer.texture.shape[:2]
    if layer.shape == "full" or layer.shape == "rect":
        return np.ones((h, w), np.float32)
    if layer.shape == "disc":
        yy, xx = np.mgrid[0:h, 0:w]
        r = min(h, w) / 2.0
        # 1-px anti-aliased rim
        return np.clip(r - np.hypot(yy - (h - 1) / 2, xx - (w - 1) / 2), 0, 1).astype(np.float32)
    raise ValueError(f"shape must be 'full', 'rect' or 'disc', got {layer.shape!r}")


def _place(layer: Layer, alpha: np.ndarray, x: float, y: float, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The layer's texture and alpha resampled (bilinear) into a frame of ``size`` = (H, W) at top-left (x, y)."""
    height, width = size
    m = np.float32([[1, 0, x], [0, 1, y]])
    rgba = np.dstack([layer.texture.astype(np.float32), alpha])
    out = cv2.warpAffine(rgba, m, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=(0, 0, 0, 0))
    return out[..., :3], out[..., 3]


def render(layers: list[Layer], frame: int, camera: float, pan: float, size: tuple[int, int]
           ) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 view and (H, W) float32 disparity of the layers at ``frame`` for a camera at ``camera``."""
    height, width = size
    colour = np.zeros((height, width, 3), np.float32)
    disparity = np.zeros((height, width), np.float32)
    for layer in sorted(layers, key=lambda la: la.disparity):
        x = layer.x0 + layer.velocity[0] * frame + pan - camera * layer.disparity
        y = layer.y0 + layer.velocity[1] * frame
        rgb, a = _place(layer, _alpha(layer), x, y, size)
        colour = colour * (1 - a[..., None]) + rgb * a[..., None]
        disparity[a >= 0.5] = layer.disparity
    return np.clip(np.rint(colour), 0, 255).astype(np.uint8), disparity


def render_shots(name: str, shots: list[Shot], size: tuple[int, int]) -> Sequence:
    lefts, rights, disps, cuts, start = [], [], [], [], 0
    for k, shot in enumerate(shots):
        if k:
            cuts.append(start)
        for i in range(shot.frames):
            camera, pan = shot.camera_step * i, shot.pan_step * i
            left, d = render(shot.layers, i, camera, pan, size)
            right, _ = render(shot.layers, i, camera + 1.0, pan, size)
            lefts.append(left)
            rights.append(right)
            disps.append(d)
        start += shot.frames
    return Sequence(name, np.stack(lefts), np.stack(rights), np.stack(disps), cuts)


def _texture(image: np.ndarray, height: int, width: int) -> np.ndarray:
    if image.ndim == 2:
        image = np.dstack([image] * 3)
    return cv2.resize(np.ascontiguousarray(image[..., :3]), (width, height), interpolation=cv2.INTER_AREA)


def scenes(size: tuple[int, int] = (180, 320), frames: int = 12) -> dict[str, Sequence]:
    """The benchmark's sequences at ``size`` = (H, W): ``lateral`` (camera moves right past a near disc and a mid
    rectangle), ``crossing`` (a near object crosses a still textured background), ``static`` (nothing moves),
    ``cut`` (a lateral move, then a cut to a green-tinted crossing). Disparities scale with the width."""
    height, width = size
    s = width / 320.0
    wide = _texture(data.astronaut(), height + 8, int(width * 1.6))
    coffee = _texture(data.coffee(), int(height * 0.55), int(width * 0.3))
    cat = _texture(data.chelsea(), int(height * 0.6), int(width * 0.28))
    rocket = _texture(data.rocket(), int(height * 0.5), int(width * 0.22))
    far, mid, near = 2.0 * s, 6.0 * s, 14.0 * s
    lateral = Shot([Layer(wide, far, -0.2 * width, -4),
                    Layer(coffee, mid, 0.55 * width, 0.1 * height, "rect"),
                    Layer(cat, near, 0.25 * width, 0.3 * height, "disc")], frames, camera_step=0.25)
    crossing = Shot([Layer(wide, far, -0.1 * width, -4),
                     Layer(rocket, near, 0.15 * width, 0.25 * height, "rect", velocity=(2.5 * s, 0.0))], frames)
    static = Shot([Layer(wide, far, -0.3 * width, -4),
                   Layer(cat, near, 0.35 * width, 0.2 * height, "disc")], frames)
    green = wide.copy()
    green[..., 0::2] //= 4  # the second shot is distinctly green: any pixel of it in the first shot is a leak
    second = Shot([Layer(green, far, -0.5 * width, -4),
                   Layer(coffee, near, 0.2 * width, 0.2 * height, "rect", velocity=(3.0 * s, 0.0))], frames // 2)
    first = Shot(lateral.layers, frames // 2, camera_step=0.25, pan_step=1.0 * s)
    return {
        "lateral": render_shots("lateral", [lateral], size),
        "crossing": render_shots("crossing", [crossing], size),
        "static": render_shots("static", [static], size),
        "cut": render_shots("cut", [first, second], size),
    }


def write_clip(seq: Sequence, video: Path, depth: Path) -> None:
    """``seq``'s left views as an H.264 video (24 fps, yuv420p) and its disparity as an 8-bit lossless depth video
    (near = bright, the disparity over the sequence's largest), both written with PyAV."""
    import av

    from media import make_depth_video

    with av.open(str(video), "w") as out:
        vs = out.add_stream("libx264", rate=24)
        vs.height, vs.width = seq.left.shape[1:3]
        vs.pix_fmt = "yuv420p"
        vs.options = {"crf": "12"}
        for i, img in enumerate(seq.left):
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            frame.pts = i
            for p in vs.encode(frame):
                out.mux(p)
        for p in vs.encode():
            out.mux(p)
    top = float(seq.disparity.max())
    make_depth_video(depth, [np.rint(d / top * 255).astype(np.uint8) for d in seq.disparity])
