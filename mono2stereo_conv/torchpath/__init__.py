"""The torch path: the per-frame work after decoding as batched torch operations on one device.

Chosen once per converter by :func:`mono2stereo_conv.backend.choose_backend` from
``ConvertConfig.synthesis.backend`` (``"auto"``: when the device is CUDA; ``"torch"``: on any device, the CPU
included, where it equals the numpy path within one level). Frames are uploaded once per depth batch, the depth
model reads that upload, the disparity map stays on the device, and warp, fill, packing and the RGB -> YUV
conversion run there; one device-to-host copy per packed frame reaches the encoder (NVENC on CUDA when it opens).

Modules: :mod:`.stages` (depth upload, mapping, synthesis), :mod:`.fast_fill` (the ``fast`` fill: the reference,
of which ``synthesis/fill.py`` is the numpy copy), :mod:`.pack` (checks, then each layout's ``pack_tensors``),
:mod:`.colour` (yuv420p), :mod:`.output` (encoder pictures, NVENC choice). The shot and statistics stages are
shared with the numpy path (they read small numpy arrays).
"""
