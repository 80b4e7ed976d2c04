"""The ``stereovggt`` depth source: StereoVGGT depth and focal -> the paper's disparity prior ``d = f·B/z``.

Per batch of frames (RGB uint8 (H, W, 3), all of one size): convert to float [0, 1], make the network input inside
the model (the MoGe-2 token grid of ``DepthConfig.num_tokens``, or VGGT's own 518 px crop/pad for a spec with
``[model] input_rule = "vggt-crop"``), predict depth ``z`` and the horizontal focal ``f_net`` in network pixels, map
the depth onto the resized frame's grid (h', w') (:func:`~mono2stereo_conv.models.stereovggt.to_frame_grid`: padding
cut away, cropped rows extended), rescale the focal to the frame width ``f = f_net · W / w'``, and return ``DisparityFrame(disparity = f·B/z, metric=True, focal_px=f, depth=z)``
with the disparity **in output-frame pixels**, stored at model resolution (``output_size="model"``, the engine
resizes it) or resized to the frame (``output_size="frame"``, bilinear).

Weights: the pipeline spec (``DepthConfig.pipeline``, see :mod:`mono2stereo_conv.pipeline_spec`) names the VGGT and
MoGe-2 checkpoints; :meth:`StereoVGGTSource.load` resolves them with :mod:`mono2stereo_conv.weights` (weights
folder, HF cache, or download when allowed), merges the encoders once (cached, :mod:`mono2stereo_conv.models.merge`)
and builds the model. Nothing is loaded at construction time.

Precision: fp32 on CPU; on CUDA the trunk runs under bf16 autocast (fp16 below compute capability 8), the tokens
the heads read stay in that dtype, and the heads compute in fp32. ``dtype=torch.float32`` forces fp32 everywhere.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import WeightsError
from ..devices import low_precision_dtype, resolve_device
from ..io.types import SourceInfo
from ..models.stereovggt import to_frame_grid
from .base import DepthSource, DisparityFrame

__all__ = ["DeviceDisparityFrame", "StereoVGGTSource"]

_OUTPUT_SIZES = ("model", "frame")


def _autocast_dtype(device: torch.device, dtype: torch.dtype | None) -> torch.dtype | None:
    """None = fp32; else the autocast dtype of the trunk."""
    if dtype is not None:
        if dtype not in (torch.float32, torch.bfloat16, torch.float16):
            raise ValueError(f"dtype must be torch.float32, torch.bfloat16 or torch.float16, got {dtype}")
        return None if dtype == torch.float32 else dtype
    return low_precision_dtype(device)


@dataclass
class DeviceDisparityFrame(DisparityFrame):
    """A :class:`DisparityFrame` (numpy contract unchanged) whose ``device_disparity`` is set: the same map on the
    model's device, (H, W) float32, read by the torch path instead of uploading ``disparity`` again."""


class StereoVGGTSource(DepthSource):
    """StereoVGGT depth as a metric disparity prior.

    Args:
        pipeline: a spec name or ``.toml`` path (see :mod:`mono2stereo_conv.pipeline_spec`).
        num_tokens: token budget of the model input (``DepthConfig.num_tokens``).
        batch_size: frames per model call.
        weights_dir: folder of offline checkpoint copies (``DepthConfig.weights_dir``; default ``$M2S_WEIGHTS_DIR``).
        revisions: {weights key: revision} used instead of the pins (``DepthConfig.revisions``; a key not named
            falls back to ``$M2S_REVISION_<KEY>``, then the pin).
        device: ``"auto"``, ``"cpu"``, ``"cuda[:N]"``...
        dtype: None = automatic (fp32 on CPU, bf16/fp16 autocast on CUDA), or force ``torch.float32`` /
            ``torch.bfloat16`` / ``torch.float16``.
        baseline: B of ``d = f·B/z`` in the model's scene units (1.0 = disparity in units of f/z, the stereo stage
            normalises the scale over time).
        output_size: ``"model"`` (disparity at network resolution) or ``"frame"`` (resized to the frame).
        allow_download: passed to :func:`mono2stereo_conv.weights.resolve` (None = unless HF_HUB_OFFLINE).
        merge_cache_dir: where merged encoders are cached (default ``weights.cache_root()/merged``).
        model_config: the :class:`~mono2stereo_conv.models.stereovggt.StereoVGGTConfig` to build instead of the
            spec's own (``spec.model_config(base)`` with another base architecture, e.g. small test checkpoints).
        keep_on_device: also return each map on the device (:class:`DeviceDisparityFrame`), for the torch path.

    ``predict`` takes numpy frames, or (the torch path, ``accepts_tensors``) a (B, H, W, 3) uint8 tensor / a list
    of (H, W, 3) uint8 tensors already uploaded, which is then not copied again.
    """

    name = "stereovggt"
    metric = True
    accepts_tensors = True
    can_keep_on_device = True

    def __init__(
        self,
        pipeline: str | Path = "stereovggt",
        *,
        num_tokens: int = 1200,
        batch_size: int = 4,
        weights_dir: str | Path | None = None,
        revisions: Mapping[str, str] | None = None,
        device: str | torch.device | None = "auto",
        dtype: torch.dtype | None = None,
        baseline: float = 1.0,
        output_size: str = "model",
        allow_download: bool | None = None,
        merge_cache_dir: str | Path | None = None,
        model_config: Any = None,
        keep_on_device: bool = False,
    ) -> None:
        from ..pipeline_spec import load_pipeline

        if not 64 <= int(num_tokens) <= 10000:
            raise ValueError(f"num_tokens must be in [64, 10000], got {num_tokens}")
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if not baseline > 0:
            raise ValueError(f"baseline must be > 0, got {baseline}")
        if output_size not in _OUTPUT_SIZES:
            raise ValueError(f"output_size must be one of {_OUTPUT_SIZES}, got {output_size!r}")
        self.spec = load_pipeline(pipeline)
        self.num_tokens = int(num_tokens)
        self.batch_size = int(batch_size)
        self.weights_dir = weights_dir
        self.revisions = dict(revisions or {})
        self.device = resolve_device(device)
        self.autocast_dtype = _autocast_dtype(self.device, dtype)
        self.baseline = float(baseline)
        self.output_size = output_size
        self.allow_download = allow_download
        self.merge_cache_dir = merge_cache_dir
        self.model_config = model_config if model_config is not None else self.spec.model_config()
        self.keep_on_device = bool(keep_on_device)
        self.model = None
        self.merge_report: dict[str, Any] | None = None
        self.weight_paths: dict[str, Path] = {}

    @classmethod
    def from_config(cls, depth_cfg, device: str | torch.device | None = "auto", dtype: torch.dtype | None = None,
                    **kwargs: Any) -> StereoVGGTSource:
        """Build from a :class:`~mono2stereo_conv.config.DepthConfig` (pipeline, num_tokens, batch_size,
        weights_dir); extra keyword arguments go to the constructor (e.g. ``baseline``)."""
        return cls(
            depth_cfg.pipeline,
            num_tokens=depth_cfg.num_tokens,
            batch_size=depth_cfg.batch_size,
            weights_dir=depth_cfg.weights_dir,
            revisions=dict(depth_cfg.revisions),
            device=device,
            dtype=dtype,
            **kwargs,
        )

    # ------------------------------------------------------------------------------------------------ loading

    def _resolve_weights(self) -> dict[str, Path]:
        from .. import weights

        paths: dict[str, Path] = {}
        problems: list[WeightsError] = []
        for role in ("vggt", "moge"):
            key = self.spec.weights[role]
            try:
                paths[role] = weights.resolve(key, weights_dir=self.weights_dir, allow_download=self.allow_download,
                                              revision=self.revisions.get(weights.get(key).key))
            except WeightsError as exc:
                problems.append(exc)
        if problems:
            missing = [p for p in problems if isinstance(p, weights.MissingWeights)]
            other = [str(p) for p in problems if not isinstance(p, weights.MissingWeights)]
            needed_by = f"the stereovggt depth source (pipeline {self.spec.name!r})"
            alternative = ("Or, without these files: the `file` depth source works offline, with a precomputed "
                           "depth video or image folder: --depth PATH")
            raise WeightsError("\n".join(other + ([weights.missing_block(missing, needed_by=needed_by,
                                                                           alternative=alternative)] if missing
                                                   else [f"{needed_by}: {alternative}"])))
        return paths

    def load(self) -> None:
        """Resolve the weights, merge the encoders (cached) and build the model. Idempotent.

        Raises:
            WeightsError: missing/corrupt weights (names the files, says how to get them and that ``--depth PATH``
                works offline).
        """
        if self.model is not None:
            return
        from ..models.stereovggt import build_stereovggt

        self.weight_paths = self._resolve_weights()
        model, merged = build_stereovggt(
            self.weight_paths["vggt"], self.weight_paths["moge"], self.model_config, self.spec.merge_config(),
            device=self.device, cache_dir=self.merge_cache_dir,
        )
        self.model = model
        self.merge_report = merged.report

    def start(self, info: SourceInfo) -> None:
        """Load lazily if the engine did not call :meth:`load`."""
        self.load()

    def close(self) -> None:
        """Nothing per video; the model stays loaded until the source is dropped."""

    def release(self) -> None:
        """Free the model (and GPU memory)."""
        self.model = None
        if self.device.type == "cuda":
            torch.cuda.empty_cache()

    # ------------------------------------------------------------------------------------------------ inference

    def _to_tensor(self, frames: Sequence[np.ndarray] | torch.Tensor) -> torch.Tensor:
        if isinstance(frames, torch.Tensor) or isinstance(frames[0], torch.Tensor):
            batch = frames if isinstance(frames, torch.Tensor) else torch.stack(list(frames))
            if batch.ndim != 4 or batch.shape[-1] != 3 or batch.dtype != torch.uint8:
                raise ValueError(f"frame tensors must be (B, H, W, 3) uint8 RGB, got {tuple(batch.shape)} "
                                 f"{batch.dtype}")
            return batch.to(self.device).permute(0, 3, 1, 2).float().div_(255.0)
        first = frames[0]
        for i, frame in enumerate(frames):
            if not isinstance(frame, np.ndarray) or frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
                raise ValueError(f"frames[{i}] must be an (H, W, 3) uint8 RGB array, got "
                                 f"{getattr(frame, 'shape', None)} {getattr(frame, 'dtype', type(frame).__name__)}")
            if frame.shape != first.shape:
                raise ValueError(f"frames of one batch must share a size: frames[0] {first.shape}, frames[{i}] "
                                 f"{frame.shape}")
        batch = torch.from_numpy(np.stack(frames)).to(self.device)
        return batch.permute(0, 3, 1, 2).float().div_(255.0)

    @torch.inference_mode()
    def predict(self, frames: Sequence[np.ndarray] | torch.Tensor, indices: Sequence[int]) -> list[DisparityFrame]:
        """One :class:`DisparityFrame` per frame (``metric=True``; disparity in output-frame pixels).

        Args:
            frames: (H, W, 3) uint8 RGB frames of one size (numpy, or tensors: see the class); any count
                (processed ``batch_size`` at a time).
            indices: their display indices (unused: every frame is predicted on its own).
        """
        if len(frames) != len(indices):
            raise ValueError(f"got {len(frames)} frames but {len(indices)} indices")
        if len(frames) == 0:
            return []
        self.load()
        out: list[DisparityFrame] = []
        for start in range(0, len(frames), self.batch_size):
            chunk = frames[start:start + self.batch_size]
            images = self._to_tensor(chunk)
            height, width = images.shape[-2:]
            result = self.model(images, self.num_tokens, autocast_dtype=self.autocast_dtype)
            depth = to_frame_grid(result.depth.float(), result.geometry).clamp_min(1e-6)
            focal = result.focal_px.float() * (width / result.geometry.resized_hw[1])  # output-frame pixels
            disparity = focal[:, None, None] * self.baseline / depth
            if self.output_size == "frame":
                disparity = F.interpolate(disparity[:, None], (height, width), mode="bilinear",
                                          align_corners=False)[:, 0]
                depth = F.interpolate(depth[:, None], (height, width), mode="bilinear", align_corners=False)[:, 0]
            disparity = torch.nan_to_num(disparity, nan=0.0, posinf=0.0).clamp_min(0.0)
            disp_np = disparity.cpu().numpy().astype(np.float32)
            depth_np = depth.cpu().numpy().astype(np.float32)
            focal_np = focal.cpu().numpy()
            for i in range(len(chunk)):
                fields = {"disparity": np.ascontiguousarray(disp_np[i]), "metric": True,
                          "focal_px": float(focal_np[i]), "depth": np.ascontiguousarray(depth_np[i])}
                out.append(DeviceDisparityFrame(**fields, device_disparity=disparity[i].float())
                           if self.keep_on_device else DisparityFrame(**fields))
        return out

    @torch.inference_mode()
    def predict_fov(self, frames: Sequence[np.ndarray]) -> list[tuple[float, float]]:
        """The model's own (FoV_x, FoV_y) in degrees of each frame (the camera head, or the spec's fixed FoV).

        The camera sees the network image; its focal lengths in network pixels are those of the resized frame
        (w', h'), so ``FoV_x = 2·atan(w' / 2f_x)`` and ``FoV_y = 2·atan(h' / 2f_y)`` with
        ``f_y = (H_net/2) / tan(fov_y_net/2)``.
        """
        self.load()
        out: list[tuple[float, float]] = []
        for start in range(0, len(frames), self.batch_size):
            images = self._to_tensor(frames[start:start + self.batch_size])
            result = self.model(images, self.num_tokens, autocast_dtype=self.autocast_dtype)
            resized_h, resized_w = result.geometry.resized_hw
            focal_y = (result.network_hw[0] / 2) / torch.tan(result.fov_y.float() / 2)
            fov_x = torch.rad2deg(2 * torch.atan(resized_w / (2 * result.focal_px.float())))
            fov_y = torch.rad2deg(2 * torch.atan(resized_h / (2 * focal_y)))
            out.extend(zip(fov_x.cpu().tolist(), fov_y.cpu().tolist(), strict=True))
        return out

    @torch.inference_mode()
    def encoder_tokens(self, frames: Sequence[np.ndarray]) -> list[np.ndarray]:
        """The merged encoder's final patch tokens of each frame, (h, w, C) float32 numpy (the token grid of the
        network input)."""
        self.load()
        out: list[np.ndarray] = []
        for start in range(0, len(frames), self.batch_size):
            tokens = self.model.encoder_tokens(self._to_tensor(frames[start:start + self.batch_size]), self.num_tokens)
            out.extend(np.ascontiguousarray(t) for t in tokens.float().cpu().numpy())
        return out
