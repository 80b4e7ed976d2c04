"""Photos in, stereo photos out (issue 24): `m2s convert photo -o photo_3d.<png|jpg|webp|tif|mpo>` and photo folders.

Real photographs (scikit-image's data images) saved by the tests as a camera saves them: EXIF with an orientation
(the stored pixels turned, the tag saying how to show them) and an ICC profile. Every output is read back with
Pillow and with Debian's ffprobe; the MPO's MP attributes are parsed from its APP2 segments with Pillow's TIFF IFD
reader. Middlebury motorcycle and Aloe (``tests/data/aloe``, as in test_steadiness) with
its GT disparity: the written right eye is ``synthesize_view`` bit for bit.
"""

from __future__ import annotations

import functools
import io
import json
import re
import struct
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image, ImageCms, ImageOps, TiffImagePlugin
from skimage import data

from mono2stereo_conv.cli import main

MAKE = "M2S test camera"
ALOE_DIR = Path(__file__).resolve().parent / "data" / "aloe"  # OpenCV's samples/data copies


@functools.cache
def srgb_icc() -> bytes:
    """An sRGB profile made once (lcms stamps its creation time in it)."""
    return ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()


def camera_exif(orientation: int) -> Image.Exif:
    exif = Image.Exif()
    exif[0x010F] = MAKE  # Make
    exif[0x0132] = "2026:12:21 12:00:00"  # DateTime
    exif[0x0112] = orientation
    sub = exif.get_ifd(0x8769)  # the Exif IFD
    sub[0x9003] = "2026:12:21 11:59:58"  # DateTimeOriginal
    sub[0xA002], sub[0xA003] = 4000, 3000  # PixelXDimension, PixelYDimension (set to the picture's when written)
    return exif


def save_as_camera(upright: np.ndarray, path: Path, **options) -> Path:
    """``upright`` stored turned 90° counter-clockwise with EXIF orientation 6 (show it turned 90° clockwise), the
    way a phone held upright stores a portrait photo; with an sRGB ICC profile."""
    stored = np.ascontiguousarray(np.rot90(upright, 1))
    Image.fromarray(stored).save(path, exif=camera_exif(6), icc_profile=srgb_icc(), **options)
    return path


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def ffprobe(path: Path) -> dict:
    out = subprocess.run(["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries",
                          "stream=width,height,pix_fmt,codec_name", "-of", "json", str(path)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout)["streams"][0]


def disparity_png(disparity: np.ndarray, path: Path) -> Path:
    """A disparity map as a 16-bit PNG, near = bright (the --depth file a user exports from a depth tool)."""
    d = np.where(np.isfinite(disparity), disparity, 0.0)
    cv2.imwrite(str(path), np.round(d / d.max() * 65535).astype(np.uint16))
    return path


def run_m2s(args: list[str], monkeypatch=None):
    if monkeypatch is not None:
        monkeypatch.delenv("TQDM_DISABLE", raising=False)  # the default path, progress bars on
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def coffee() -> np.ndarray:
    return data.coffee()  # 600x400


@pytest.fixture()
def camera_photo(tmp_path, coffee):
    """coffee as a camera JPEG (turned + orientation 6, ICC) and a depth map for its upright view."""
    photo = save_as_camera(coffee, tmp_path / "coffee.jpg", quality=95)
    height, width = coffee.shape[:2]
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    depth = disparity_png(1.0 + np.sin(xx / 40.0) * np.cos(yy / 55.0) + yy / height, tmp_path / "coffee_depth.png")
    return photo, depth


def test_exif_orientations_are_applied_as_pillow_applies_them(tmp_path, coffee):
    from mono2stereo_conv.io.reader import load_image

    small = np.ascontiguousarray(coffee[:40, :60])
    for orientation in range(1, 9):
        path = tmp_path / f"o{orientation}.png"
        Image.fromarray(small).save(path, exif=camera_exif(orientation))
        expected = np.asarray(ImageOps.exif_transpose(Image.open(path)).convert("RGB"))
        np.testing.assert_array_equal(load_image(path), expected, err_msg=f"orientation {orientation}")


def check_metadata(im: Image.Image, icc: bytes) -> None:
    assert im.info.get("icc_profile") == icc
    exif = im.getexif()
    assert exif.get(0x010F) == MAKE and exif.get(0x0112) == 1  # kept, orientation reset: the eyes are upright
    sub = exif.get_ifd(0x8769)
    assert sub[0x9003] == "2026:12:21 11:59:58" and (sub[0xA002], sub[0xA003]) == im.size


LAYOUT_CASES = [  # (layout, extension, size of the picture for 600x400 eyes)
    ("sbs-full", ".png", (1200, 400)), ("sbs-half", ".png", (600, 400)), ("tb-full", ".png", (600, 800)),
    ("tb-half", ".png", (600, 400)), ("anaglyph", ".png", (600, 400)), ("sbs-full", ".jpg", (1200, 400)),
    ("tb-half", ".webp", (600, 400)), ("sbs-half", ".tif", (600, 400)),
]


@pytest.mark.parametrize(("layout", "ext", "size"), LAYOUT_CASES)
def test_each_layout_opens_upright_with_its_metadata(tmp_path, camera_photo, coffee, monkeypatch, layout, ext, size):
    from mono2stereo_conv.io.reader import load_image

    photo, depth = camera_photo
    out = tmp_path / f"coffee_3d{ext}"
    result = run_m2s(["convert", photo, "-o", out, "--depth", depth, "--layout", layout], monkeypatch)
    assert result.exit_code == 0, result.output
    assert f"OK      {photo} -> {out}" in result.output
    with Image.open(out) as im:
        assert im.size == size
        check_metadata(im, srgb_icc())
        picture = np.asarray(im.convert("RGB"))
    probe = ffprobe(out)
    assert (probe["width"], probe["height"]) == size
    if layout in ("sbs-full", "tb-full"):  # the left eye is the photo, upright (the original, through JPEG)
        assert psnr(picture[:400, :600], coffee) > 35
        if ext == ".png":
            np.testing.assert_array_equal(picture[:400, :600], load_image(photo))


def test_two_stream_writes_upright_eyes_and_vr180_the_half_spheres(tmp_path, camera_photo, coffee, monkeypatch):
    from mono2stereo_conv.layouts import get

    photo, depth = camera_photo
    result = run_m2s(["convert", photo, "-o", tmp_path / "pair.png", "--depth", depth, "--layout", "two-stream"],
                     monkeypatch)
    assert result.exit_code == 0, result.output
    for eye in ("L", "R"):
        with Image.open(tmp_path / f"pair_{eye}.png") as im:
            assert im.size == (600, 400)
            check_metadata(im, srgb_icc())
            if eye == "L":
                assert psnr(np.asarray(im.convert("RGB")), coffee) > 35
        assert (ffprobe(tmp_path / f"pair_{eye}.png")["width"]) == 600
    result = run_m2s(["convert", photo, "-o", tmp_path / "vr", "--depth", depth, "--layout", "vr180",
                      "--image-format", "jpg"], monkeypatch)
    assert result.exit_code == 0, result.output
    out = tmp_path / "vr" / "coffee_180x180_LR.jpg"  # the tag VR players detect: image files have no sv3d
    expected = get("vr180").packed_size(600, 400)
    with Image.open(out) as im:
        assert im.size == expected
        check_metadata(im, srgb_icc())
    assert (ffprobe(out)["width"], ffprobe(out)["height"]) == expected


def read_ifds(tiff: bytes) -> list[dict]:
    """Every IFD of a little/big-endian TIFF structure (the MPF payload), following the next-IFD chain."""
    ifds, head = [], tiff[:8]
    ifd = TiffImagePlugin.ImageFileDirectory_v2(head)
    offset = ifd.next
    while offset:
        ifd = TiffImagePlugin.ImageFileDirectory_v2(head)
        stream = io.BytesIO(tiff)
        stream.seek(offset)
        ifd.load(stream)
        ifds.append(dict(ifd))
        offset = ifd.next
    return ifds


def mpf_payloads(path: Path) -> list[bytes]:
    blob, out, at = path.read_bytes(), [], 0
    while (at := blob.find(b"\xff\xe2", at)) >= 0:
        length = struct.unpack(">H", blob[at + 2:at + 4])[0]
        if blob[at + 4:at + 8] == b"MPF\0":
            out.append(blob[at + 8:at + 2 + length])
        at += 2
    return out


def test_mpo_holds_the_two_eyes_with_the_mp_attributes_of_a_stereo_camera(tmp_path, camera_photo, monkeypatch):
    photo, depth = camera_photo
    result = run_m2s(["convert", photo, "-o", tmp_path / "coffee.mpo", "--depth", depth], monkeypatch)
    assert result.exit_code == 0, result.output
    result = run_m2s(["convert", photo, "-o", tmp_path / "lossless.png", "--depth", depth, "--layout", "two-stream"])
    assert result.exit_code == 0, result.output
    with Image.open(tmp_path / "coffee.mpo") as im:
        assert im.format == "MPO" and im.n_frames == 2
        entries = im.mpinfo[0xB002]
        assert [e["Attribute"]["MPType"] for e in entries] == ["Multi-Frame Image: (Disparity)"] * 2
        assert [e["Attribute"]["RepresentativeImageFlag"] for e in entries] == [True, False]
        for frame, eye in enumerate("LR"):
            im.seek(frame)
            assert im.size == (600, 400)
            check_metadata(im, srgb_icc())
            lossless = np.asarray(Image.open(tmp_path / f"lossless_{eye}.png").convert("RGB"))
            assert psnr(np.asarray(im.convert("RGB")), lossless) >= 40
    payloads = mpf_payloads(tmp_path / "coffee.mpo")
    assert len(payloads) == 2  # one MP segment in each image
    index, first = read_ifds(payloads[0])
    (second,) = read_ifds(payloads[1])
    assert index[0xB000] == b"0100" and index[0xB001] == 2
    attribute = struct.unpack("<I", index[0xB002][:4])[0]
    assert attribute == 0x20020002  # representative | JPEG | multi-frame disparity
    for number, ifd in ((1, first), (2, second)):
        assert ifd[0xB101] == number and ifd[0xB204] == 1  # individual image number, base viewpoint
        assert float(ifd[0xB205]) == 0.0  # convergence angle: parallel virtual cameras
    probe = ffprobe(tmp_path / "coffee.mpo")
    assert (probe["codec_name"], probe["width"], probe["height"]) == ("mjpeg", 600, 400)


def test_16_bit_png_in_gives_16_bit_png_out(tmp_path, monkeypatch):
    from mono2stereo_conv.io.reader import load_image

    chelsea = data.chelsea()
    rng = np.random.default_rng(0)
    deep = (chelsea.astype(np.uint16) * 257 + rng.integers(0, 256, chelsea.shape, dtype=np.uint16) - 128).clip(0)
    src = tmp_path / "chelsea16.png"
    cv2.imwrite(str(src), np.ascontiguousarray(deep.astype(np.uint16)[:, :, ::-1]))
    height, width = chelsea.shape[:2]
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    depth = disparity_png(1 + xx / width + yy / height, tmp_path / "depth.png")
    result = run_m2s(["convert", src, "-o", tmp_path / "out", "--depth", depth], monkeypatch)
    assert result.exit_code == 0, result.output
    out = tmp_path / "out" / "chelsea16_LRF_Full_SBS.png"
    pixels = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert pixels.dtype == np.uint16 and pixels.shape == (height, 2 * width, 3)
    np.testing.assert_array_equal(pixels[:, :width, ::-1], load_image(src, high_bit_depth=True))  # the left eye
    assert ffprobe(out)["pix_fmt"].startswith("rgb48")
    assert (pixels[:, width:] & 0xFF).std() > 10  # the right eye has 16 bits too, not 8 bits shifted


def middlebury_scenes():
    from middlebury import motorcycle_disparity

    left, _, ground_truth = data.stereo_motorcycle()
    yield "motorcycle", left, motorcycle_disparity(ground_truth)[0]
    names = ("aloeL.jpg", "aloeGT.png")
    if all((ALOE_DIR / n).exists() for n in names):
        left = cv2.imread(str(ALOE_DIR / names[0]))[:, :, ::-1]
        gt = cv2.imread(str(ALOE_DIR / names[1]), cv2.IMREAD_UNCHANGED).astype(np.float32)
        yield "aloe", np.ascontiguousarray(left), motorcycle_disparity(np.where(gt > 0, gt, np.inf))[0]


@pytest.mark.parametrize("scene", ["motorcycle", "aloe"])
def test_right_eye_is_synthesize_view_on_middlebury_gt(tmp_path, monkeypatch, scene):
    from mono2stereo_conv import StereoConverter, build_config, synthesize_view

    scenes = {name: (left, d) for name, left, d in middlebury_scenes()}
    left, disparity = scenes[scene]
    src = tmp_path / f"{scene}.png"
    Image.fromarray(left).save(src)
    depth = disparity_png(np.where(np.isfinite(disparity), disparity, 0), tmp_path / f"{scene}_disp.png")
    result = run_m2s(["convert", src, "-o", tmp_path / "eyes.png", "--depth", depth, "--layout", "two-stream"],
                     monkeypatch)
    assert result.exit_code == 0, result.output
    right = np.asarray(Image.open(tmp_path / "eyes_R.png"))
    # the disparity the conversion uses: the same depth file through the Python API (the comfort model's mapping)
    cfg = build_config(overrides={"depth": {"source": "file", "path": str(depth)}})
    used = next(iter(StereoConverter(cfg).convert([left]))).disparity
    known = np.isfinite(disparity) & (disparity > 0)
    # an affine map of the GT, but for the robust range's outliers that the comfort model clips (Aloe: 0.995)
    assert np.corrcoef(used[known], disparity[known])[0, 1] > 0.99
    expected, holes = synthesize_view(left, used, "fast")
    assert holes.any()
    np.testing.assert_array_equal(right, expected)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "eyes_L.png")), left)


def test_stereo_photos_are_refused_with_one_line(tmp_path, camera_photo, monkeypatch):
    photo, depth = camera_photo
    assert run_m2s(["convert", photo, "-o", tmp_path / "pair.mpo", "--depth", depth]).exit_code == 0
    sbs = tmp_path / "holiday_LRF_Full_SBS.jpg"
    Image.open(photo).save(sbs)
    kodi = tmp_path / "beach.3D.HSBS.png"
    Image.open(photo).save(kodi)
    for stereo, why in ((tmp_path / "pair.mpo", "an MPO file of 2 images"),
                        (sbs, "player tag '_LRF_Full_SBS'"), (kodi, "player tag '.3D.HSBS'")):
        result = run_m2s(["convert", stereo, "-o", tmp_path / "again.png", "--depth", depth], monkeypatch)
        assert result.exit_code == 1
        lines = [line for line in result.output.splitlines() if "FAILED" in line]
        assert len(lines) == 1 and "already a stereo photo" in lines[0] and why in lines[0], result.output
        assert "Traceback" not in result.output
        result = run_m2s(["preview", stereo, "--depth", depth, "-o", tmp_path / "look.png"])
        assert result.exit_code == 1 and "already a stereo photo" in result.output
    assert not (tmp_path / "again.png").exists() and not (tmp_path / "look.png").exists()
    scan = tmp_path / "scan"  # a folder scan leaves them out, with a note
    scan.mkdir()
    for f in (tmp_path / "pair.mpo", sbs, kodi, photo):
        (scan / f.name).write_bytes(f.read_bytes())
    result = run_m2s(["convert", scan, "-o", tmp_path / "3d", "--depth", depth])
    assert result.exit_code == 0, result.output
    assert "note: skipped 3 file(s)" in result.output and "1 of 1" not in result.output
    assert [p.name for p in (tmp_path / "3d").iterdir()] == ["coffee_LRF_Full_SBS.jpg"]


def test_preview_and_python_api_take_a_photo(tmp_path, camera_photo, coffee, monkeypatch):
    from mono2stereo_conv import build_config
    from mono2stereo_conv.photo import convert_photo

    photo, depth = camera_photo
    result = run_m2s(["preview", photo, "--depth", depth, "-o", tmp_path / "look.png"], monkeypatch)
    assert result.exit_code == 0, result.output
    assert Image.open(tmp_path / "look.png").size[0] > 600
    cfg = build_config(overrides={"depth": {"source": "file", "path": str(depth)}, "output": {"layout": "sbs-half"}})
    report = convert_photo(photo, tmp_path / "api.jpg", cfg)
    assert report.status == "ok" and report.outputs == [str(tmp_path / "api.jpg")]
    with Image.open(tmp_path / "api.jpg") as im:
        assert im.size == (600, 400)
        check_metadata(im, srgb_icc())
    bad = convert_photo(tmp_path / "missing.jpg", tmp_path / "x.jpg", cfg)
    assert bad.status == "failed" and "no such file" in bad.message


def photo_library(root: Path) -> list[Path]:
    """20 photos in two folders: crops of scikit-image's photographs as a camera writes them (JPEG, EXIF
    orientation 6, ICC), some PNG and WebP; 12 of one size, 8 of another (the depth model batches them)."""
    sources = [data.coffee(), data.chelsea(), data.rocket(), data.astronaut(), data.immunohistochemistry()]
    paths = []
    for i in range(20):
        image = sources[i % len(sources)]
        size = (96, 64) if i < 12 else (80, 112)  # stored (width, height); upright 64x96 and 112x80
        y, x = 7 * i % 40, 11 * i % 60
        crop = cv2.resize(np.ascontiguousarray(image[y:y + 300, x:x + 400]), (size[1], size[0]),
                          interpolation=cv2.INTER_AREA)
        folder = root / ("trip" if i % 2 else "home" / Path("garden"))
        folder.mkdir(parents=True, exist_ok=True)
        ext = (".jpg", ".jpg", ".png", ".webp")[i % 4]
        paths.append(save_as_camera(crop, folder / f"img_{i:02d}{ext}", **({"quality": 95} if ext == ".jpg" else {})))
    return paths


def test_a_folder_of_20_photos_one_model_call_per_batch_skip_and_resume(tmp_path, tiny_setup, monkeypatch):
    from mono2stereo_conv.depth.stereovggt_source import StereoVGGTSource

    weights, spec = tiny_setup
    photos = photo_library(tmp_path / "library")
    calls: list[tuple[int, tuple]] = []
    predict = StereoVGGTSource.predict

    def counting(self, frames, indices):
        calls.append((len(frames), frames[0].shape))
        return predict(self, frames, indices)

    monkeypatch.setattr(StereoVGGTSource, "predict", counting)
    preset = tmp_path / "small.toml"  # the tiny model's token budget, set the way a user sets it
    preset.write_text("[depth]\nnum_tokens = 64\n", encoding="utf-8")
    command = ["convert", tmp_path / "library", "-o", tmp_path / "3d", "--recursive", "--weights-dir", weights,
               "--pipeline", spec, "--device", "cpu", "--preset", preset]
    result = run_m2s(command, monkeypatch)
    assert result.exit_code == 0, result.output
    ok = re.findall(r"OK {6}\S+ -> \S+ : photo \d+x\d+", result.output)  # lines between the bar's redraws
    assert len(ok) == 20 and "20 of 20 file(s) converted" in result.output
    # DepthConfig.batch_size 4: the 12 photos of one size in 3 model calls, the 8 of the other in 2
    assert sorted(n for n, _ in calls) == [4] * 5 and len({shape for _, shape in calls}) == 2
    outputs = {p: tmp_path / "3d" / p.parent.relative_to(tmp_path / "library") / f"{p.stem}_LRF_Full_SBS{p.suffix}"
               for p in photos}
    for src, out in outputs.items():
        with Image.open(out) as im:
            assert im.size == ((2 * 64, 96) if int(src.stem[-2:]) < 12 else (2 * 112, 80))
            check_metadata(im, srgb_icc())
    stamps = {out: out.stat().st_mtime_ns for out in outputs.values()}
    calls.clear()
    result = run_m2s([*command, "--skip-existing"], monkeypatch)
    assert result.exit_code == 0 and result.output.count("SKIPPED") == 20 and not calls
    gone = [outputs[p] for p in photos[:3]]
    for out in gone:
        out.unlink()
    result = run_m2s([*command, "--resume"], monkeypatch)
    assert result.exit_code == 0, result.output
    assert result.output.count("SKIPPED") == 17 and len(re.findall(r"OK {6}\S+ -> ", result.output)) == 3
    assert all(out.exists() for out in gone) and sum(n for n, _ in calls) == 3
    assert all(out.stat().st_mtime_ns == stamps[out] for out in outputs.values() if out not in gone)


def test_process_stills_carries_nothing_from_one_photo_to_the_next(coffee):
    from mono2stereo_conv import StereoConverter, build_config
    from mono2stereo_conv.depth.file_source import ArrayDepthSource
    from mono2stereo_conv.io.reader import Frame, SourceInfo

    height, width = coffee.shape[:2]
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    near, far = 1 + xx / width, 1 + 3 * (yy / height) ** 2
    other = np.ascontiguousarray(coffee[::-1])
    cfg = build_config(overrides={"depth": {"source": "file", "path": "unused.png"}})

    def run(pictures, maps, method):
        conv = StereoConverter(cfg, depth_source=ArrayDepthSource(maps))
        conv.start(SourceInfo(path="<photos>", width=width, height=height, frame_count=None, fps=None,
                              time_base=None, is_image=True))
        frames = [Frame(rgb=p, index=i) for i, p in enumerate(pictures)]
        return [out.right for out in getattr(conv, method)(iter(frames))]

    alone = run([other], [far], "process_stills")[0]
    after = run([coffee, other], [near, far], "process_stills")[1]
    np.testing.assert_array_equal(after, alone)
    as_video = run([coffee, other], [near, far], "process")[1]  # a video's statistics and rate limits carry over
    assert not np.array_equal(as_video, alone)


def test_16_bit_tiff_stays_16_bit_with_its_icc_profile_in_tiff_and_png(tmp_path, monkeypatch):
    import tifffile

    from mono2stereo_conv.io.reader import load_image

    rocket = data.rocket()  # 640x427, as a raw converter's 16-bit TIFF: turned, orientation 6, sRGB profile
    rng = np.random.default_rng(1)
    deep = (rocket.astype(np.int32) * 257 + rng.integers(-128, 128, rocket.shape)).clip(0, 65535).astype(np.uint16)
    src = tmp_path / "rocket.tif"
    tifffile.imwrite(src, np.ascontiguousarray(np.rot90(deep, 1)), photometric="rgb", iccprofile=srgb_icc(),
                     extratags=[(274, "H", 1, 6, True)])
    upright = load_image(src, high_bit_depth=True)
    np.testing.assert_array_equal(upright, deep)
    yy, xx = np.mgrid[0:427, 0:640].astype(np.float32)
    depth = disparity_png(2 + np.cos(xx / 90) + yy / 427, tmp_path / "depth.png")
    result = run_m2s(["convert", src, "-o", tmp_path / "out", "--depth", depth, "--layout", "tb-full"], monkeypatch)
    assert result.exit_code == 0, result.output
    out = tmp_path / "out" / "rocket_TBF_fulltb.tif"
    with tifffile.TiffFile(out) as tif:
        pixels = tif.pages[0].asarray()
        assert tif.pages[0].tags[34675].value == srgb_icc()
    assert pixels.dtype == np.uint16 and pixels.shape == (854, 640, 3)
    np.testing.assert_array_equal(pixels[:427], deep)
    assert ffprobe(out)["pix_fmt"].startswith("rgb48")
    result = run_m2s(["convert", src, "-o", tmp_path / "png", "--depth", depth, "--image-format", "png"])
    assert result.exit_code == 0, result.output
    out = tmp_path / "png" / "rocket_LRF_Full_SBS.png"
    with Image.open(out) as im:
        assert im.info["icc_profile"] == srgb_icc() and im.size == (1280, 427)
        assert im.getexif().get(0x0112) == 1  # the eXIf chunk, orientation reset
    pixels = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
    np.testing.assert_array_equal(pixels[:, :640], deep)
    np.testing.assert_array_equal(pixels[:, 640:], cv2.imread(str(tmp_path / "out" / "rocket_TBF_fulltb.tif"),
                                                              cv2.IMREAD_UNCHANGED)[427:, :, ::-1])


def test_a_depth_file_of_another_picture_is_refused(tmp_path, camera_photo):
    photo, depth = camera_photo
    square = disparity_png(np.ones((300, 300), np.float32), tmp_path / "square.png")
    result = run_m2s(["convert", photo, "-o", tmp_path / "x.png", "--depth", square])
    assert result.exit_code == 1 and "depth maps are 300x300" in result.output and not (tmp_path / "x.png").exists()
    before = depth.read_bytes()
    result = run_m2s(["convert", photo, "-o", depth, "--depth", depth])
    assert result.exit_code == 1 and "would overwrite the depth file" in result.output
    assert depth.read_bytes() == before


def test_the_torch_backend_writes_the_same_photo(tmp_path):
    from middlebury import motorcycle_disparity

    left, _, ground_truth = data.stereo_motorcycle()
    src = tmp_path / "motorcycle.png"
    Image.fromarray(left).save(src)
    depth = disparity_png(motorcycle_disparity(ground_truth)[0], tmp_path / "disp.png")
    for backend in ("numpy", "torch"):
        result = run_m2s(["convert", src, "-o", tmp_path / f"{backend}.png", "--depth", depth, "--backend", backend,
                          "--device", "cpu", "--layout", "tb-full"])
        assert result.exit_code == 0, result.output
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "torch.png")),
                                  np.asarray(Image.open(tmp_path / "numpy.png")))
