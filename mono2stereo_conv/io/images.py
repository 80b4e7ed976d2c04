"""Photo files: what a photo carries besides its pixels, and the writers of stereo photos.

Reading: the pixels come from :func:`~mono2stereo_conv.io.reader.load_image` (upright, 8 or 16 bits); Pillow
reads the metadata here (:func:`read_meta`): the EXIF block (its orientation reset to 1, since the pixels are
upright), the ICC profile, the format. A photo that is already stereo (an MPO of several images, or a name with
a player tag of :mod:`~mono2stereo_conv.naming`) is refused; nothing is guessed from the content.

Writing (:func:`write_images`): PNG, JPEG, WebP and TIFF (uncompressed: Pillow's libtiff encoders cannot write
an Exif IFD) through Pillow with the EXIF (pixel dimensions set to the picture's) and ICC profile; 16-bit
pictures (uint16 (H, W, 3) RGB) as 16-bit PNG (OpenCV's encoder, the iCCP and eXIf chunks added) or TIFF
(tifffile, with the ICC profile). MPO (:func:`mpo_bytes`): each eye a JPEG encoded by Pillow, joined as a CIPA
DC-007 stereo file: MP Index IFD in the first image (type 0x020002 "multi-frame, disparity" for both, the left
one representative) and an MP Attribute IFD in each (individual image number, base viewpoint 1, convergence
angle 0: the views are those of parallel cameras). Files appear complete or not at all (temporary name, rename).
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError

FORMAT_OF_SUFFIX = {".png": "png", ".jpg": "jpg", ".jpeg": "jpg", ".webp": "webp", ".tif": "tiff", ".tiff": "tiff",
                    ".mpo": "mpo"}
SUFFIX_OF_FORMAT = {"png": ".png", "jpg": ".jpg", "webp": ".webp", "tiff": ".tif", "mpo": ".mpo"}
DEEP_FORMATS = ("png", "tiff")  # the formats written at 16 bits
_PILLOW_FORMAT = {"png": "PNG", "jpg": "JPEG", "webp": "WEBP", "tiff": "TIFF"}
_FORMAT_OF_PILLOW = {"PNG": "png", "JPEG": "jpg", "MPO": "jpg", "WEBP": "webp", "TIFF": "tiff"}
ORIENTATION = 0x0112
# TIFF tags that describe a TIFF file's own pixel layout: not EXIF to carry into another file
_TIFF_STRUCTURE = {254, 256, 257, 258, 259, 262, 273, 277, 278, 279, 284, 317, 320, 322, 323, 324, 325, 338, 339,
                   34675}
MP_DISPARITY = 0x020002  # MP Type Code: multi-frame image, disparity (a stereo pair)
MP_REPRESENTATIVE = 1 << 29


@dataclass(frozen=True)
class PhotoMeta:
    """What a photo file carries besides its pixels.

    Attributes:
        exif: the EXIF block (Pillow's ``Exif.tobytes()``) with orientation 1, or None.
        icc: the ICC colour profile when it describes RGB (a grey or CMYK one does not fit the RGB eyes), or None.
        format: the file's format (``png``, ``jpg``, ``webp``, ``tiff``), None for others (BMP).
        size: (width, height) of the upright picture.
        bits: bits per sample stored (8 or 16).
    """

    exif: bytes | None
    icc: bytes | None
    format: str | None
    size: tuple[int, int]
    bits: int = 8


def stereo_name_tag(path: str | Path) -> str | None:
    """The player tag (:mod:`~mono2stereo_conv.naming`, any style) the file name ends with, or None."""
    from ..layouts import get, names
    from ..layouts.anaglyph import METHODS
    from ..naming import STYLES, tag

    stem = Path(path).stem.lower()
    for layout in names():
        if get(layout).streams != 1:
            continue
        for style in STYLES:
            for method in METHODS if layout == "anaglyph" else ("dubois",):
                suffix = tag(layout, style, method)
                if suffix and stem.endswith(suffix.lower()):
                    return suffix
    return None


def _deep_mode(im) -> bool:
    """Whether a Pillow image (opened, not decoded) stores 16 bits per sample (Pillow itself decodes 16-bit RGB to
    8 bits, so the tile's raw mode tells)."""
    tiles = getattr(im, "tile", None) or []
    raw = tiles[0].args if tiles else ""
    raw = raw if isinstance(raw, str) else (raw[0] if raw and isinstance(raw[0], str) else "")
    return im.mode.startswith("I;16") or "16" in raw


def is_16_bit(path: str | Path) -> bool:
    """Whether the image file stores 16 bits per sample (False when Pillow cannot open it)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return _deep_mode(im)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
        return False


def read_meta(path: str | Path) -> PhotoMeta:
    """The metadata of a photo; InputError for a photo that is already stereo, or not one photo."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if (suffix := stereo_name_tag(path)) is not None:
        raise InputError(f"{path}: already a stereo photo (its name ends with the player tag {suffix!r}); "
                         "rename it if it is a 2D photo")
    try:
        with Image.open(path) as im:
            frames = getattr(im, "n_frames", 1)
            if im.format == "MPO" and frames > 1:
                raise InputError(f"{path}: already a stereo photo (an MPO file of {frames} images)")
            if frames > 1:
                raise InputError(f"{path}: holds {frames} pictures (animated or multi-page); convert it as a video")
            bits = 16 if _deep_mode(im) else 8  # before getexif, which may decode a PNG (then the tile is gone)
            exif = im.getexif()
            orientation = exif.get(ORIENTATION, 1)
            width, height = im.size
            icc, fmt = im.info.get("icc_profile") or None, _FORMAT_OF_PILLOW.get(im.format)
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise InputError(f"{path}: not a readable image ({exc})") from None
    if icc is not None and icc[16:20] != b"RGB ":
        icc = None  # a grey or CMYK profile does not describe the RGB eyes written
    if fmt == "tiff":
        for key in _TIFF_STRUCTURE & set(exif):
            del exif[key]
    if ORIENTATION in exif:
        exif[ORIENTATION] = 1  # the pixels are upright
    if orientation in (5, 6, 7, 8):
        width, height = height, width
    return PhotoMeta(exif.tobytes() if len(exif) else None, icc, fmt, (width, height), bits)


def _exif_for(picture: np.ndarray, exif: bytes) -> bytes:
    """``exif`` with the Exif IFD's pixel dimensions (when it has them) set to the picture's (2W for full SBS)."""
    from PIL import Image

    table = Image.Exif()
    table.load(exif)
    sub = table.get_ifd(0x8769)
    for tag, value in ((0xA002, picture.shape[1]), (0xA003, picture.shape[0])):
        if tag in sub:
            sub[tag] = value
    return table.tobytes()


def _pillow_bytes(picture: np.ndarray, fmt: str, meta: PhotoMeta, quality: int) -> bytes:
    from PIL import Image

    options: dict = {"icc_profile": meta.icc} if meta.icc else {}
    if meta.exif:
        options["exif"] = _exif_for(picture, meta.exif)
    if fmt in ("jpg", "webp"):
        options["quality"] = quality
    if fmt == "jpg":
        options["subsampling"] = 0  # 4:4:4: the eyes' colour edges survive
    buffer = io.BytesIO()
    Image.fromarray(picture).save(buffer, _PILLOW_FORMAT[fmt], **options)
    return buffer.getvalue()


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _deep_png_bytes(picture: np.ndarray, meta: PhotoMeta) -> bytes:
    """A 16-bit RGB PNG (OpenCV's encoder) with the ICC profile (iCCP) and EXIF (eXIf) chunks after IHDR."""
    import cv2

    ok, encoded = cv2.imencode(".png", np.ascontiguousarray(picture[:, :, ::-1]))
    if not ok:
        raise OutputError("OpenCV could not encode a 16-bit PNG")
    data = encoded.tobytes()
    extra = b""
    if meta.icc:
        extra += _png_chunk(b"iCCP", b"ICC profile\0\0" + zlib.compress(meta.icc))
    if meta.exif:
        extra += _png_chunk(b"eXIf", _exif_for(picture, meta.exif).removeprefix(b"Exif\0\0"))
    head = 8 + 8 + 13 + 4  # signature, IHDR (length, type, 13 bytes, CRC)
    return data[:head] + extra + data[head:]


def _deep_tiff_bytes(picture: np.ndarray, meta: PhotoMeta) -> bytes:
    import tifffile

    buffer = io.BytesIO()
    tifffile.imwrite(buffer, picture, photometric="rgb", compression="zlib", iccprofile=meta.icc)
    return buffer.getvalue()


def encode_image(picture: np.ndarray, fmt: str, meta: PhotoMeta, quality: int = 95) -> bytes:
    """One (H, W, 3) RGB picture (uint8, or uint16 for ``png`` / ``tiff``) as the bytes of a ``fmt`` file."""
    if picture.dtype == np.uint16:
        if fmt not in DEEP_FORMATS:
            raise ValueError(f"{fmt} holds 8-bit pictures only, got uint16")
        return _deep_png_bytes(picture, meta) if fmt == "png" else _deep_tiff_bytes(picture, meta)
    return _pillow_bytes(picture, fmt, meta, quality)


def _ifd(entries: list[tuple[int, int, int, bytes]], base: int, next_offset: int) -> bytes:
    """A little-endian TIFF IFD at offset ``base``: entries (tag, type, count, value bytes); values over 4 bytes
    follow the IFD."""
    size = 2 + 12 * len(entries) + 4
    head, tail = struct.pack("<H", len(entries)), b""
    for tag, kind, count, value in entries:
        if len(value) <= 4:
            head += struct.pack("<HHI", tag, kind, count) + value.ljust(4, b"\0")
        else:
            head += struct.pack("<HHII", tag, kind, count, base + size + len(tail))
            tail += value
    return head + struct.pack("<I", next_offset) + tail


def _attribute_ifd(number: int, base: int) -> bytes:
    """The MP Attribute IFD of individual image ``number`` (1-based): version, number, base viewpoint,
    convergence angle 0/1 degrees."""
    return _ifd([(0xB000, 7, 4, b"0100"), (0xB101, 4, 1, struct.pack("<I", number)),
                 (0xB204, 4, 1, struct.pack("<I", 1)), (0xB205, 10, 1, struct.pack("<ii", 0, 1))], base, 0)


def _mp_segment(index: int, sizes: list[int], offsets: list[int]) -> bytes:
    """The APP2 "MPF" segment of image ``index``: the first holds the MP Index IFD, then its Attribute IFD."""
    tiff = b"II*\0" + struct.pack("<I", 8)
    if index == 0:
        entries = b"".join(struct.pack("<IIIHH", MP_DISPARITY | (MP_REPRESENTATIVE if i == 0 else 0), size, offset,
                                       0, 0) for i, (size, offset) in enumerate(zip(sizes, offsets, strict=True)))
        index_size = 2 + 3 * 12 + 4 + len(entries)
        tiff += _ifd([(0xB000, 7, 4, b"0100"), (0xB001, 4, 1, struct.pack("<I", len(sizes))),
                      (0xB002, 7, len(entries), entries)], 8, 8 + index_size)
        tiff += _attribute_ifd(1, 8 + index_size)
    else:
        tiff += _attribute_ifd(index + 1, 8)
    body = b"MPF\0" + tiff
    return b"\xff\xe2" + struct.pack(">H", 2 + len(body)) + body


def _after_app0_app1(jpeg: bytes) -> int:
    """Where the MPF segment goes: after SOI and the JFIF (APP0) and Exif (APP1) segments."""
    at = 2
    while jpeg[at:at + 2] in (b"\xff\xe0", b"\xff\xe1"):
        at += 2 + struct.unpack(">H", jpeg[at + 2:at + 4])[0]
    return at


def mpo_bytes(eyes: list[np.ndarray], meta: PhotoMeta, quality: int = 95) -> bytes:
    """The stereo MP file of ``eyes`` ([left, right] uint8 (H, W, 3) RGB), each eye a JPEG with the EXIF and ICC."""
    jpegs = [_pillow_bytes(eye, "jpg", meta, quality) for eye in eyes]
    cuts = [_after_app0_app1(j) for j in jpegs]
    sizes = [len(j) + len(_mp_segment(i, [0] * len(jpegs), [0] * len(jpegs))) for i, j in enumerate(jpegs)]
    # offsets are counted from the first image's MP endian field (its segment's marker, length and "MPF\0" before)
    origin = cuts[0] + 8
    offsets = [0] + [sum(sizes[:i]) - origin for i in range(1, len(jpegs))]
    out = b""
    for i, (jpeg, cut) in enumerate(zip(jpegs, cuts, strict=True)):
        out += jpeg[:cut] + _mp_segment(i, sizes, offsets) + jpeg[cut:]
    return out


def write_images(paths: list[Path], pictures: list[np.ndarray], fmt: str, meta: PhotoMeta, quality: int = 95) -> None:
    """Write one picture per path (``mpo``: one path, the two eyes), each under a temporary name then renamed,
    so that a file under its final name is always complete."""
    if fmt == "mpo":
        blobs = [mpo_bytes(pictures, meta, quality)]
    else:
        blobs = [encode_image(p, fmt, meta, quality) for p in pictures]
    if len(blobs) != len(paths):
        raise ValueError(f"{len(blobs)} picture(s) for {len(paths)} path(s)")
    temporary = [p.with_name(f".{p.name}.m2s-partial") for p in paths]
    try:
        for tmp, blob in zip(temporary, blobs, strict=True):
            tmp.write_bytes(blob)
        for tmp, path in zip(temporary, paths, strict=True):
            os.replace(tmp, path)
    finally:
        for tmp in temporary:
            tmp.unlink(missing_ok=True)
