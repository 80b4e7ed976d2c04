"""The Mono2Stereo diffusion hole filler: the release's SD2 generator, used for the holes of the warped view only.

Per frame (``Mono2StereoInpainter.__call__``):

1. No hole pixel: the warped view is returned unchanged, the model does not run.
2. Temporal reuse: hole regions that persist with an unchanged neighbourhood (hole mask equal, valid warped pixels
   within ``FillConfig.reuse_tolerance`` levels, within ``reuse_context`` px) since the last generated frame of the
   shot take that frame's fill (no flicker on static shots); if every region is reusable the model does not run.
   Two references are kept, so that symmetric stereo (the filler called for both eyes in turn) reuses per eye.
3. Otherwise the generator runs once on the whole frame: left and warped view (holes mid grey, as in the release)
   are brought to at most ``FillConfig.max_side`` on the long side, padded at the bottom/right to multiples of 8
   (reflection, never cropped), encoded by the SD2 VAE (posterior mean x 0.18215), and the right latent is denoised
   from the shot's fixed initial noise with DDIM v-prediction for ``FillConfig.steps`` steps, the UNet input being
   ``cat([left latent, warped latent, noisy right latent])``, the text condition the empty-prompt embedding. The
   decoded right view is resized back to the frame size and taken **inside the holes only**, feathered on the hole
   side of the seam, so every valid pixel equals the warped pixel bit for bit.

Large frames: reduced resolution rather than diffusion on hole-bounding tiles. Disocclusion
holes lie along every foreground edge plus the frame border, so the tiles holding holes cover most of a 1080p frame
(``benchmarks/bench_inpaint.py`` measures the fraction) and tiling costs *more* than one reduced pass, loses the
global context the generator conditions on, and adds tile seams inside holes. The generator was trained on
960x540 views, so ``max_side=1024`` also keeps the disparities and hole widths at the scale it learned; the
upsampling blur stays inside holes that are a few pixels to a few tens of pixels wide.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch

from .components import LATENT_SCALE, Mono2StereoComponents, load_components_from_weights_dir
from .compose import (
    check_frame_inputs,
    composite_holes,
    conditioning_images,
    pad_amounts,
    pad_image,
    reduced_size,
    reusable_hole_mask,
)
from ..config import FillConfig


def _to(module: torch.nn.Module, device: torch.device, dtype: torch.dtype) -> torch.nn.Module:
    """Move a module, casting only when its dtype differs (diffusers warns on every dtype cast)."""
    module = module.to(device)
    if next(module.parameters()).dtype != dtype:
        module = module.to(dtype=dtype)
    return module.eval()


#: Reference frames kept per shot: one per view the filler is called for (symmetric stereo fills both eyes).
MAX_REFERENCES = 2


@dataclass
class _Reference:
    """A frame of the shot on which the generator ran."""

    warped: np.ndarray  # its warped view (H, W, 3) uint8
    holes: np.ndarray  # its hole mask (H, W) bool
    fill: np.ndarray  # its full-size fill image (H, W, 3) float32 [0, 255]
    output: np.ndarray  # its result (H, W, 3) uint8


@dataclass
class _ShotState:
    """What the filler remembers within one shot."""

    noise: torch.Tensor | None = None  # (1, 4, h/8, w/8) float32 CPU, the shot's initial noise
    references: list[_Reference] = field(default_factory=list)  # most recently generated first


class Mono2StereoInpainter:
    """Fill the holes of a warped right view with the Mono2Stereo generator.

    Args:
        components: UNet / VAE / scheduler / empty-prompt embedding (see :mod:`.components`).
        fill: steps, seed, feather, max_side, reuse settings.
        device: where the models run; the components are moved there.
        dtype: model dtype (None: float32; bfloat16 is the usual GPU choice).

    Call it as ``inpainter(left, warped, holes, new_shot=...)`` with the left view (H, W, 3) uint8, the warped right
    view (H, W, 3) uint8, its hole mask (H, W) bool; it returns the filled right view (H, W, 3) uint8.
    """

    def __init__(
        self,
        components: Mono2StereoComponents,
        fill: FillConfig | None = None,
        *,
        device: str | torch.device = "cpu",
        dtype: torch.dtype | None = None,
    ) -> None:
        self.fill = fill if fill is not None else FillConfig(method="mono2stereo")
        self.device = torch.device(device)
        self.dtype = dtype if dtype is not None else torch.float32
        self.unet = _to(components.unet, self.device, self.dtype)
        self.vae = _to(components.vae, self.device, self.dtype)
        self.scheduler = components.scheduler
        self.text_embedding = components.text_embedding.to(self.device, self.dtype)
        self._state = _ShotState()
        #: How the last call produced its output: "no-holes", "reused" or "generated" (for logs and benchmarks).
        self.last_action = ""

    @classmethod
    def from_pretrained(
        cls,
        weights_dir: str | os.PathLike | None = None,
        fill: FillConfig | None = None,
        device: str | torch.device = "cpu",
        dtype: torch.dtype | None = None,
        *,
        allow_download: bool | None = None,
        progress: bool = True,
        text_embedding: torch.Tensor | str | os.PathLike | None = None,
        cache_dir: str | os.PathLike | None = None,
        revisions: Mapping[str, str] | None = None,
    ) -> Mono2StereoInpainter:
        """Resolve the release UNet and the SD2 files through :mod:`mono2stereo_conv.weights` and build the filler.

        Args:
            weights_dir: folder of offline copies (see :func:`mono2stereo_conv.weights.resolve`).
            fill: filler settings (default ``FillConfig(method="mono2stereo")``).
            device, dtype: where and in which dtype the networks run.
            allow_download, progress: passed to ``resolve``.
            revisions: {weights key: revision} used instead of the pins (``DepthConfig.revisions``).
            text_embedding: a precomputed empty-prompt embedding (tensor or safetensors file); when None it is read
                from the cache (``cache_dir``, default :func:`mono2stereo_conv.weights.cache_root`) or computed once with
                the SD2 text encoder.

        Raises:
            WeightsError: a file is missing (the message says how to get it) or does not match.
        """
        components = load_components_from_weights_dir(
            weights_dir, allow_download=allow_download, progress=progress, text_embedding=text_embedding,
            cache_dir=cache_dir, revisions=revisions,
        )
        return cls(components, fill, device=device, dtype=dtype)

    def reset(self) -> None:
        """Forget the shot: the next frame regenerates with fresh (re-seeded, hence identical) initial noise."""
        self._state = _ShotState()

    # ------------------------------------------------------------------------------------------------ frame API

    def __call__(self, left: np.ndarray, warped: np.ndarray, holes: np.ndarray, *, new_shot: bool) -> np.ndarray:
        """Fill ``holes`` of ``warped``; every non-hole pixel of the result equals ``warped`` exactly.

        Args:
            left: (H, W, 3) uint8 RGB left view (the input frame).
            warped: (H, W, 3) uint8 RGB forward-warped right view; hole pixels hold anything.
            holes: (H, W) bool, True where ``warped`` has no pixel.
            new_shot: True on the first frame of a shot: the noise generator is re-seeded and the previous
                frame's fill is forgotten.

        Returns:
            (H, W, 3) uint8 RGB right view.
        """
        check_frame_inputs(left, warped, holes)
        if new_shot:
            self.reset()
        state = self._state
        if not holes.any():
            self.last_action = "no-holes"
            return warped.copy()

        # References are the last frames the generator ran on (one per view); reused frames do not move them, so
        # slow drift (codec noise, a fade) is measured against what the fill was made for and ends in a
        # regeneration. The reference with the largest reusable area is used.
        best: _Reference | None = None
        best_reuse: np.ndarray | None = None
        for reference in state.references:
            if reference.warped.shape != warped.shape:
                continue
            if np.array_equal(holes, reference.holes) and np.array_equal(warped, reference.warped):
                self.last_action = "reused"  # bit-identical to a reference (still image, frozen shot)
                return reference.output.copy()
            reuse = reusable_hole_mask(
                warped, holes, reference.warped, reference.holes,
                context=self.fill.reuse_context, tolerance=self.fill.reuse_tolerance,
            )
            if best_reuse is None or reuse.sum() > best_reuse.sum():
                best, best_reuse = reference, reuse
        if best is not None and np.array_equal(best_reuse, holes):
            self.last_action = "reused"
            return composite_holes(warped, best.fill, holes, self.fill.feather)

        self.last_action = "generated"
        fill_image = self.generate(left, warped, holes)
        matched = best is not None and bool(best_reuse.any())
        if matched:
            fill_image[best_reuse] = best.fill[best_reuse]
            state.references.remove(best)  # this frame supersedes the reference it continues
        output = composite_holes(warped, fill_image, holes, self.fill.feather)
        state.references.insert(0, _Reference(warped.copy(), holes.copy(), fill_image, output.copy()))
        del state.references[MAX_REFERENCES:]
        return output

    # ------------------------------------------------------------------------------------------------ generator

    def _initial_noise(self, latent_shape: tuple[int, ...]) -> torch.Tensor:
        """The shot's initial noise: drawn on CPU from ``torch.Generator().manual_seed(seed)`` (device independent);
        redrawn from the same seed when the latent size changes."""
        state = self._state
        if state.noise is None or tuple(state.noise.shape) != latent_shape:
            generator = torch.Generator(device="cpu").manual_seed(self.fill.seed)
            state.noise = torch.randn(latent_shape, generator=generator, dtype=torch.float32)
        return state.noise

    def _encode(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, h, w) in [-1, 1] -> (B, 4, h/8, w/8): VAE posterior mean x 0.18215 (the release's ``encode_rgb``)."""
        return self.vae.encode(images).latent_dist.mode() * LATENT_SCALE

    def _decode(self, latents: torch.Tensor) -> torch.Tensor:
        return self.vae.decode(latents / LATENT_SCALE).sample

    @torch.no_grad()
    def denoise(self, left_latent: torch.Tensor, warped_latent: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """DDIM v-prediction loop from ``noise``; UNet input is ``cat([left, warped, right])`` (this order).

        Args:
            left_latent, warped_latent: (1, 4, h, w) conditions in the model dtype.
            noise: (1, 4, h, w) initial right latent.

        Returns:
            (1, 4, h, w) float32 final right latent. The scheduler updates run in float32 whatever the model dtype
            (a bfloat16 latent would lose the small per-step updates); only the UNet sees the model dtype.
        """
        self.scheduler.set_timesteps(self.fill.steps, device=self.device)
        right = noise.float()
        condition = torch.cat([left_latent, warped_latent], dim=1).to(self.dtype)
        for timestep in self.scheduler.timesteps:
            velocity = self.unet(
                torch.cat([condition, right.to(self.dtype)], dim=1), timestep, encoder_hidden_states=self.text_embedding
            ).sample
            right = self.scheduler.step(velocity.float(), timestep, right).prev_sample
        return right

    @torch.no_grad()
    def generate(self, left: np.ndarray, warped: np.ndarray, holes: np.ndarray) -> np.ndarray:
        """Run the generator on the whole frame and return the full-size generated right view.

        Returns:
            (H, W, 3) float32 in [0, 255] (the caller takes only hole pixels of it).
        """
        height, width = warped.shape[:2]
        work_h, work_w = reduced_size(height, width, self.fill.max_side)
        left_f, warped_f = conditioning_images(left, warped, holes, (work_h, work_w))
        pad_bottom, pad_right = pad_amounts(work_h, work_w, 8)
        pair = np.stack([pad_image(left_f, pad_bottom, pad_right), pad_image(warped_f, pad_bottom, pad_right)])
        pair_t = torch.from_numpy(pair).permute(0, 3, 1, 2).to(self.device, self.dtype)
        latents = self._encode(pair_t)
        noise = self._initial_noise((1, 4, *latents.shape[-2:])).to(self.device)
        right_latent = self.denoise(latents[:1], latents[1:], noise)
        right = self._decode(right_latent.to(self.dtype))[0, :, :work_h, :work_w]
        right = ((right.float().clamp(-1.0, 1.0) + 1.0) * 127.5).permute(1, 2, 0).cpu().numpy()
        if (work_h, work_w) != (height, width):
            right = np.clip(cv2.resize(right, (width, height), interpolation=cv2.INTER_CUBIC), 0.0, 255.0)
        return np.ascontiguousarray(right, dtype=np.float32)
