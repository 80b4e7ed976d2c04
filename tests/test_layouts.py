import numpy as np
import pytest

from mono2stereo_conv.layouts import pack, packed_size
from mono2stereo_conv.layouts.anaglyph import anaglyph


def _pair(h=6, w=8):
    rng = np.random.default_rng(1)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8), rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def test_full_layouts_place_each_eye():
    left, right = _pair()
    sbs = pack(left, right, "sbs-full")
    assert sbs.shape == (6, 16, 3)
    assert np.array_equal(sbs[:, :8], left) and np.array_equal(sbs[:, 8:], right)
    tb = pack(left, right, "tb-full")
    assert tb.shape == (12, 8, 3)
    assert np.array_equal(tb[:6], left) and np.array_equal(tb[6:], right)


def test_half_layouts_squeeze_each_eye():
    left = np.zeros((6, 8, 3), np.uint8)
    right = np.full((6, 8, 3), 200, np.uint8)
    sbs = pack(left, right, "sbs-half")
    assert sbs.shape == (6, 8, 3)
    assert (sbs[:, :4] == 0).all() and (sbs[:, 4:] == 200).all()
    tb = pack(left, right, "tb-half")
    assert tb.shape == (6, 8, 3)
    assert (tb[:3] == 0).all() and (tb[3:] == 200).all()
    for layout in ("sbs-full", "sbs-half", "tb-full", "tb-half", "anaglyph"):
        assert packed_size(8, 6, layout) == pack(left, right, layout).shape[1::-1]


def test_anaglyph_methods():
    """Each channel of each method against an independent reference: OpenCV's BT.601 grey for the luma channels."""
    import cv2

    left, right = _pair(16, 24)
    grey_left, grey_right = (cv2.cvtColor(v, cv2.COLOR_RGB2GRAY).astype(int) for v in (left, right))
    col = anaglyph(left, right, "color")
    assert np.array_equal(col[..., 0], left[..., 0]) and np.array_equal(col[..., 1:], right[..., 1:])
    gray = anaglyph(left, right, "gray").astype(int)
    assert np.abs(gray[..., 0] - grey_left).max() <= 1  # red: the left eye's grey
    assert np.abs(gray[..., 1] - grey_right).max() <= 1 and np.abs(gray[..., 2] - grey_right).max() <= 1
    half = anaglyph(left, right, "half-color")
    assert np.abs(half[..., 0].astype(int) - grey_left).max() <= 1
    assert np.array_equal(half[..., 1:], right[..., 1:])


# E. Dubois, "A projection method to generate anaglyph stereo images", ICASSP 2001; the red-cyan least-squares
# matrices as published on his page (www.site.uottawa.ca/~edubois/anaglyph), applied to linear RGB
PUBLISHED_LEFT = [[0.437, 0.449, 0.164], [-0.062, -0.062, -0.024], [-0.048, -0.050, -0.017]]
PUBLISHED_RIGHT = [[-0.011, -0.032, -0.007], [0.377, 0.761, 0.009], [-0.026, -0.093, 1.234]]


def _srgb_decode(v):
    c = np.asarray(v, dtype=np.float64) / 255
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _srgb_encode(x):
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055) * 255


def test_dubois_is_the_published_matrices_in_linear_light():
    left, right = _pair(16, 24)
    linear = _srgb_decode(left) @ np.array(PUBLISHED_LEFT).T + _srgb_decode(right) @ np.array(PUBLISHED_RIGHT).T
    want = _srgb_encode(linear)
    out = anaglyph(left, right, "dubois").astype(float)
    for channel in range(3):  # red, green and blue each
        assert np.abs(out[..., channel] - want[..., channel]).max() <= 1, channel
    # the same matrices applied to gamma-encoded values would give a clearly different red
    red_left = np.zeros((1, 1, 3), np.uint8)
    red_left[..., 0] = 200
    black = np.zeros_like(red_left)
    assert abs(int(anaglyph(red_left, black, "dubois")[0, 0, 0]) - round(200 * PUBLISHED_LEFT[0][0])) > 20
    white = np.full((2, 2, 3), 255, np.uint8)
    assert np.all(anaglyph(white, white, "dubois")[..., 1] >= 250)  # white stays near white in green
    deep = anaglyph(left.astype(np.uint16) * 257, right.astype(np.uint16) * 257, "dubois")
    assert deep.dtype == np.uint16 and np.abs(deep / 257 - want).max() <= 1  # the 16-bit path: the same picture


def test_pack_rejects_bad_inputs():
    left, right = _pair()
    with pytest.raises(ValueError, match="`left`"):
        pack(left.astype(np.float32), right, "sbs-full")
    with pytest.raises(ValueError, match="same shape"):
        pack(left, right[:, :4], "sbs-full")
    with pytest.raises(ValueError, match="method"):
        anaglyph(left, right, "wimmer")
