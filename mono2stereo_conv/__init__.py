"""mono2stereo_conv: turn 2D video into stereo 3D.

Public API (imported lazily so that ``import mono2stereo_conv`` stays cheap and never loads a model):

* :func:`synthesize_view` - left frame + disparity -> right view and hole mask.
* :class:`ConvertConfig`, :func:`build_config` - validated settings, presets.
* :class:`StereoConverter` - frames in, stereo frames out, no file I/O.
* :func:`convert_file` - one video file to a stereo video file.
* :func:`convert_photo` - one photo to a stereo photo (any layout, or an MPO).
"""

from __future__ import annotations

__version__ = "0.1.0"

_LAZY = {
    "ConvertConfig": ("mono2stereo_conv.config", "ConvertConfig"),
    "build_config": ("mono2stereo_conv.config", "build_config"),
    "synthesize_view": ("mono2stereo_conv.synthesis", "synthesize_view"),
    "StereoConverter": ("mono2stereo_conv.converter", "StereoConverter"),
    "convert_file": ("mono2stereo_conv.engine", "convert_file"),
    "convert_photo": ("mono2stereo_conv.photo", "convert_photo"),
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'mono2stereo_conv' has no attribute {name!r}")
