"""The torch path equals the numpy/numba path: warp, fast fill, mapping, packing, whole converter runs (CPU)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from skimage import data

from mono2stereo_conv import StereoConverter, build_config
from mono2stereo_conv.backend import NumpyBackend, TorchBackend
from mono2stereo_conv.config import StereoConfig
from mono2stereo_conv.depth.file_source import ArrayDepthSource
from mono2stereo_conv.layouts import get as get_layout
from mono2stereo_conv.layouts import names as layout_names
from mono2stereo_conv.synthesis import fast_fill, forward_warp, synthesize_view
from mono2stereo_conv.synthesis.strength import ScaleStats, StereoMapper
from mono2stereo_conv.torchpath import pack as torch_pack
from mono2stereo_conv.torchpath.fast_fill import fast_fill_batch
from mono2stereo_conv.torchpath.stages import batch_filler, map_disparity, warp_batch


@pytest.fixture(scope="module")
def motorcycle():
    """The Middlebury pair (left view, its disparity with the invalid pixels set to 0), cropped for speed."""
    left, _, disparity = data.stereo_motorcycle()
    disparity = np.nan_to_num(disparity.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    return np.ascontiguousarray(left[100:260, 150:450]), np.ascontiguousarray(disparity[100:260, 150:450])


def _scene(height=40, width=56, seed=0, shift=0):
    """Textured background at disparity 2 with a near square at 9 (wide disocclusions) and a slanted floor."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    disparity = np.full((height, width), 2.0, np.float32)
    disparity[height * 2 // 3:] = np.linspace(2, 6, width, dtype=np.float32)[None]
    disparity[8:22, 12 + shift:28 + shift] = 9.0
    return image, disparity


def _t(*arrays):
    return [torch.from_numpy(np.ascontiguousarray(a))[None] for a in arrays]


def _reads(reads, image, disparity):
    """The optional fill inputs: none, the left view, or the left view and its disparity."""
    return {"left": image if reads != "warped" else None, "disparity": disparity if reads == "disparity" else None}


def _t_reads(kwargs):
    return {k: None if v is None else _t(v)[0] for k, v in kwargs.items()}


READS = ["warped", "left", "disparity"]


@pytest.mark.parametrize("reads", READS)
@pytest.mark.parametrize("scene", ["synthetic", "motorcycle"])
def test_warp_and_fast_fill_equal_numpy(scene, reads, motorcycle):
    image, disparity = _scene() if scene == "synthetic" else motorcycle
    warped, holes, depth = forward_warp(image, disparity, return_depth_order=True)  # numba kernel on the CPU
    t_warped, t_holes, t_depth = warp_batch(*_t(image, disparity))
    assert holes.mean() > 0.01  # the scene has disocclusions to fill
    np.testing.assert_array_equal(t_holes[0].numpy(), holes)
    np.testing.assert_array_equal(t_warped[0].numpy(), warped)
    np.testing.assert_array_equal(t_depth[0].numpy(), depth)
    kwargs = _reads(reads, image, disparity)
    filled = fast_fill(warped, holes, depth, **kwargs)
    t_filled = fast_fill_batch(*_t(warped, holes, depth), **_t_reads(kwargs))[0].numpy()
    np.testing.assert_array_equal(t_filled, filled)  # the numpy fill is an exact copy
    assert (t_filled != warped)[holes].any()  # the holes were filled, not left black
    if scene == "synthetic" and reads == "disparity":
        return  # one flat background behind a square: the disparity reads the columns the left view alone gives
    # each optional input changes the fill: reading it is a real input of the port, not ignored
    fewer = {"warped": _reads("left", image, disparity), "left": _reads("warped", image, disparity),
             "disparity": _reads("left", image, disparity)}[reads]
    other = fast_fill(warped, holes, depth, **fewer)
    assert np.abs(other.astype(int) - filled).max() > 1


def test_warp_batch_joins_with_the_warp_default_threshold():
    """A 1.25-px step stays one surface at the warp's default join threshold (1.5 px): no hole opens behind it,
    where a 1-px threshold would leave one."""
    image = np.random.default_rng(0).integers(0, 256, (3, 24, 3), dtype=np.uint8)
    disparity = np.zeros((3, 24), np.float32)
    disparity[:, :12] = 1.25
    t_warped, t_holes, _ = warp_batch(*_t(image, disparity))
    warped, holes = forward_warp(image, disparity)
    np.testing.assert_array_equal(t_holes[0].numpy(), holes)
    np.testing.assert_array_equal(t_warped[0].numpy(), warped)
    assert not holes.any()
    assert forward_warp(image, disparity, edge_threshold=1.0)[1][:, 11].all()  # the check can fail


@pytest.mark.parametrize("options", [{"edge_erosion": 2}, {"edge_erosion": 0, "background_margin": 0},
                                     {"window": 1}, {"window": 9, "background_margin": 3},
                                     {"vertical_smooth": 1}, {"vertical_smooth": 5, "same_surface_px": 1.0}])
@pytest.mark.parametrize("reads", READS)
def test_fast_fill_options_equal_numpy(options, reads, motorcycle):
    warped, holes, depth = forward_warp(*motorcycle, return_depth_order=True)
    kwargs = _reads(reads, *motorcycle)
    expected = fast_fill(warped, holes, depth, **kwargs, **options)
    got = fast_fill_batch(*_t(warped, holes, depth), **_t_reads(kwargs), **options)[0].numpy()
    np.testing.assert_array_equal(got, expected)


def test_fast_fill_batch_keeps_frames_apart_and_inpaints_empty_rows():
    """Vertical smoothing must not reach into the next frame of the stack; an all-hole row goes to Telea."""
    scenes = [_scene(seed=s, shift=3 * s) for s in range(3)]
    frames = [forward_warp(*scene, return_depth_order=True) for scene in scenes]
    warped, holes, depth = (np.stack(x) for x in zip(*frames, strict=True))
    lefts = np.stack([scene[0] for scene in scenes])
    disparities = np.stack([scene[1] for scene in scenes])
    holes[1, 5] = True  # an empty row in the middle frame
    warped[1, 5] = 0
    for reads in READS:
        kwargs = _reads(reads, lefts, disparities)
        got = fast_fill_batch(*(torch.from_numpy(x) for x in (warped, holes, depth)),
                              **{k: None if v is None else torch.from_numpy(v) for k, v in kwargs.items()}).numpy()
        for i in range(3):
            expected = fast_fill(warped[i], holes[i], depth[i], **{k: None if v is None else v[i]
                                                                   for k, v in kwargs.items()})
            np.testing.assert_array_equal(got[i], expected)
        assert got[1, 5].any()


@pytest.mark.parametrize("scene", ["synthetic", "motorcycle"])
def test_torch_fast_filler_equals_synthesize_view(scene, motorcycle):
    """The torch path's "fast" filler is wired as synthesize_view's: fed the left views and their disparity."""
    image, disparity = _scene() if scene == "synthetic" else motorcycle
    expected, holes = synthesize_view(image, disparity, "fast")
    left, t_disparity = _t(image, disparity)
    warped, t_holes, depth = warp_batch(left, t_disparity)
    got = batch_filler("fast")(left, t_disparity, warped, t_holes, depth, [False])[0].numpy()
    assert holes.mean() > 0.01
    np.testing.assert_array_equal(got, expected)


def test_fast_fill_batch_rejects_bad_input():
    image = torch.zeros(1, 4, 4, 3, dtype=torch.uint8)
    holes, depth = torch.zeros(1, 4, 4, dtype=torch.bool), torch.zeros(1, 4, 4)
    with pytest.raises(ValueError, match="holes must be"):
        fast_fill_batch(image, torch.zeros(1, 4, 4), depth)
    with pytest.raises(ValueError, match="left must be"):
        fast_fill_batch(image, holes, depth, left=torch.zeros(1, 4, 5, 3, dtype=torch.uint8))
    with pytest.raises(ValueError, match="window must be"):
        fast_fill_batch(image, holes, depth, window=0)
    with pytest.raises(ValueError, match="disparity must be .* without left"):
        fast_fill_batch(image, holes, depth, disparity=depth)
    with pytest.raises(ValueError, match="disparity must be"):
        fast_fill_batch(image, holes, depth, left=image, disparity=depth[:, :3])


@pytest.mark.parametrize("mode", ["prior", "divergence"])
def test_mapping_equals_stereo_mapper(mode, motorcycle):
    raw = motorcycle[1] / 40.0 + 0.1
    strength = {"baseline": 0.05} if mode == "prior" else {"divergence": 3.0}
    stereo = StereoConfig(mode=mode, convergence=0.3, parallax_front_pct=2.0, parallax_behind_pct=2.5, **strength)
    mapper = StereoMapper(stereo, raw.shape[1])
    stats = ScaleStats(scale=float(np.median(raw)), low=0.4, high=2.2, focal_px=280.0)
    plan = mapper.comfort(stats, metric=True)
    expected = mapper(raw, stats, metric=True, plan=plan)
    got = map_disparity(torch.from_numpy(raw), stats, mapper, plan).numpy()
    assert expected.min() < 0 < expected.max()  # both sides of the convergence plane
    np.testing.assert_array_equal(got, expected)
    # the one implementation against the module docstring's formula, in float64
    n = np.maximum(raw.astype(np.float64), 0) / stats.scale
    shape = n if mode == "prior" else np.clip((n - stats.low) / (stats.high - stats.low), 0, 1)
    formula = np.clip(plan.gain * (mapper.shape_scale(mode, stats) * shape - plan.s0), -plan.behind_px, plan.front_px)
    np.testing.assert_allclose(got, formula, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("layout", [n for n in layout_names() if torch_pack.can_pack(get_layout(n))])
@pytest.mark.parametrize("size", [(40, 56), (33, 47)])
def test_packing_equals_numpy(layout, size):
    left, _ = _scene(*size, seed=1)
    right, _ = _scene(*size, seed=2)
    chosen = get_layout(layout)
    methods = ["dubois", "color", "half-color", "gray"] if layout == "anaglyph" else ["dubois"]
    for method in methods:
        expected = chosen.pack(left, right, anaglyph_method=method)
        got = torch_pack.pack(chosen, torch.from_numpy(left), torch.from_numpy(right), anaglyph_method=method)
        assert len(got) == len(expected)
        for g, e in zip(got, expected, strict=True):
            assert g.shape == e.shape
            assert np.abs(g.numpy().astype(int) - e).max() <= 1, (layout, method)


def test_layouts_without_torch_packing_say_so():
    """Layouts packed on the host (device_pictures downloads for them) are refused by name, not mispacked."""
    host_only = [n for n in layout_names() if not torch_pack.can_pack(get_layout(n))]
    view = torch.zeros(4, 4, 3, dtype=torch.uint8)
    for name in host_only:
        with pytest.raises(ValueError, match="no torch packing"):
            torch_pack.pack(get_layout(name), view, view)


def test_pack_rejects_mismatched_views():
    with pytest.raises(ValueError, match="same shape"):
        torch_pack.pack(get_layout("sbs-full"), torch.zeros(4, 4, 3, dtype=torch.uint8),
                        torch.zeros(4, 6, 3, dtype=torch.uint8))


def _clip(n=7, height=48, width=64):
    rng = np.random.default_rng(0)
    frames, maps = [], []
    for t in range(n):
        img = np.zeros((height, width, 3), np.uint8)
        img[..., 0] = (np.arange(width) * 4)[None]
        img[..., 1] = (np.arange(height) * 5)[:, None]
        img[..., 2] = rng.integers(0, 255, (height, width))
        d = np.ones((height // 2, width // 2), np.float32)  # model resolution: the converter resizes it
        d[6:18, 8 + t:20 + t] = 4.0
        if t == 4:
            img = 255 - img  # a cut: shot state and statistics restart
        frames.append(img)
        maps.append(d)
    return frames, maps


@pytest.mark.parametrize("symmetric", [False, True])
@pytest.mark.parametrize("mode", ["prior", "divergence"])
def test_converter_torch_backend_equals_numpy(symmetric, mode):
    frames, maps = _clip()
    outs = {}
    for backend in ("numpy", "torch"):
        cfg = build_config(overrides={"synthesis": {"backend": backend}, "device": "cpu", "temporal": {"window": 3},
                                      "stereo": {"symmetric": symmetric, "mode": mode}})
        conv = StereoConverter(cfg, depth_source=ArrayDepthSource(maps, metric=mode == "prior"))
        assert conv.uses_torch_path == (backend == "torch")
        outs[backend] = list(conv.convert(frames))
    assert len(outs["torch"]) == len(outs["numpy"]) == len(frames)
    for a, b in zip(outs["numpy"], outs["torch"], strict=True):
        assert isinstance(b.right, np.ndarray) and b.state == a.state and b.index == a.index
        np.testing.assert_allclose(b.disparity, a.disparity, rtol=1e-6, atol=1e-5)
        assert np.abs(b.right.astype(int) - a.right).max() <= 1
        assert np.abs(b.left.astype(int) - a.left).max() <= 1
    if symmetric:
        assert not np.array_equal(outs["torch"][0].left, frames[0])  # both eyes were synthesised


def test_torch_path_calls_a_frame_filler_in_numpy_order():
    """A temporal filler sees (right eye, mirrored left eye) per frame, new_shot on the first eye only."""
    frames, maps = _clip(n=5)
    calls = {}
    for backend in ("numpy", "torch"):
        seen = []

        def filler(left, warped, holes, *, new_shot, seen=seen):
            seen.append((int(left.sum()) % 100003, bool(new_shot), int(holes.sum())))
            return warped

        cfg = build_config(overrides={"synthesis": {"backend": backend}, "device": "cpu", "temporal": {"window": 2},
                                      "stereo": {"symmetric": True}})
        list(StereoConverter(cfg, depth_source=ArrayDepthSource(maps), filler=filler).convert(frames))
        calls[backend] = seen
    assert len(calls["torch"]) == 2 * len(frames)
    assert calls["torch"] == calls["numpy"]
    assert [c[1] for c in calls["torch"]][:2] == [True, False]


def test_auto_backend_follows_the_device():
    assert not StereoConverter(build_config(overrides={"device": "cpu"})).uses_torch_path
    assert StereoConverter(build_config(overrides={"device": "cpu", "synthesis": {"backend": "torch"}})).uses_torch_path


@pytest.mark.parametrize("backend, kind", [("numpy", NumpyBackend), ("torch", TorchBackend), ("auto", NumpyBackend)])
def test_the_backend_is_chosen_once_and_owns_the_stages(backend, kind, monkeypatch):
    """The device is resolved once per converter (auto on a CPU machine: numpy); every stage is the backend's."""
    import mono2stereo_conv.devices as devices

    calls = []
    resolve = devices.resolve_device
    monkeypatch.setattr(devices, "resolve_device", lambda device: calls.append(device) or resolve("cpu"))
    frames, maps = _clip(n=4)
    conv = StereoConverter(build_config(overrides={"synthesis": {"backend": backend}, "temporal": {"window": 2}}),
                           depth_source=ArrayDepthSource(maps))
    outs = list(conv.convert(frames))
    assert type(conv.backend) is kind and conv.backend.device == torch.device("cpu")
    assert conv.uses_torch_path == (kind is TorchBackend) == conv.backend.on_device
    assert calls == ["auto"]  # the config's default device, resolved once for all the stages
    assert len(outs) == 4 and all(isinstance(o.right, np.ndarray) for o in outs)
    stage = conv.backend.synthesis_stage(StereoConfig(), "fast")
    assert type(stage).__name__ == ("TorchViewSynthesis" if kind is TorchBackend else "ViewSynthesis")


def test_depth_sources_declare_what_they_accept_and_keep(tiny_stereovggt):
    """The torch path reads declared DepthSource attributes, not probes: a file source takes numpy frames only;
    StereoVGGT takes the upload and, on the torch backend, keeps its maps on the device."""
    array = ArrayDepthSource([np.ones((4, 4), np.float32)])
    assert (array.accepts_tensors, array.can_keep_on_device, array.keep_on_device, array.device) == (
        False, False, False, None)
    assert TorchBackend(torch.device("cpu")).prepare_source(array).keep_on_device is False
    source = tiny_stereovggt()
    assert source.accepts_tensors and source.can_keep_on_device and not source.keep_on_device
    assert NumpyBackend(torch.device("cpu")).prepare_source(source).keep_on_device is False
    assert TorchBackend(torch.device("cpu")).prepare_source(source).keep_on_device is True


@pytest.fixture(scope="module")
def tiny_stereovggt():
    from mono2stereo_conv.depth.stereovggt_source import StereoVGGTSource
    from mono2stereo_conv.models.stereovggt import StereoVGGT, StereoVGGTConfig

    torch.manual_seed(0)
    model = StereoVGGT(StereoVGGTConfig.tiny())
    with torch.no_grad():
        model.vggt.camera_head.pose_branch.fc2.bias[7:9] = 1.0  # a sane FoV from random weights

    def make(keep_on_device=False):
        source = StereoVGGTSource(num_tokens=64, batch_size=2, device="cpu", keep_on_device=keep_on_device)
        source.model = model.eval()
        return source

    return make


def test_stereovggt_takes_uploaded_frames_and_keeps_maps_on_device(tiny_stereovggt):
    from mono2stereo_conv.depth.stereovggt_source import DeviceDisparityFrame

    frames, _ = _clip(n=3)
    plain = tiny_stereovggt().predict(frames, [0, 1, 2])
    kept = tiny_stereovggt(keep_on_device=True).predict(torch.from_numpy(np.stack(frames)), [0, 1, 2])
    assert not isinstance(plain[0], DeviceDisparityFrame)
    for a, b in zip(plain, kept, strict=True):
        assert isinstance(b, DeviceDisparityFrame) and isinstance(b.disparity, np.ndarray)
        np.testing.assert_allclose(b.disparity, a.disparity, rtol=1e-5)
        np.testing.assert_array_equal(b.device_disparity.numpy(), b.disparity)
        assert b.focal_px == pytest.approx(a.focal_px, rel=1e-5)
    with pytest.raises(ValueError, match="uint8"):
        tiny_stereovggt().predict(torch.zeros(1, 8, 8, 3), [0])


def test_converter_torch_path_with_stereovggt_shares_the_upload(tiny_stereovggt, monkeypatch):
    from mono2stereo_conv.torchpath import stages

    frames, _ = _clip(n=5)
    shared = []
    original = stages.DeviceDepthStage._predict

    def spy(self, batch):
        shared.append(self.share_upload)
        return original(self, batch)

    monkeypatch.setattr(stages.DeviceDepthStage, "_predict", spy)
    outs = {}
    for backend in ("numpy", "torch"):
        cfg = build_config(overrides={"synthesis": {"backend": backend}, "device": "cpu", "temporal": {"window": 2}})
        outs[backend] = list(StereoConverter(cfg, depth_source=tiny_stereovggt()).convert(frames))
    assert shared and all(shared)  # the depth model read the torch path's upload
    for a, b in zip(outs["numpy"], outs["torch"], strict=True):
        np.testing.assert_allclose(b.disparity, a.disparity, rtol=1e-4, atol=1e-4)
        assert np.mean(np.abs(b.right.astype(int) - a.right) > 1) < 0.001
