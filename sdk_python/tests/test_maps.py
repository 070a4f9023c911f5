"""Map decoding (spec/shading.md §6.1 PNG codes, §6 and §7 EXR channel choice, §7 non-finite heights).

The PNGs are written sample by sample here (palette, 1/2/4-bit gray, gray+alpha, gAMA/sRGB/sBIT
chunks), so the expected codes are the numbers put into the file, not what some decoder returns."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from relight.exrio import write_exr
from relight.maps import MapError, load_height_map, load_normal_map, map_samples, normals_from_height


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)


def _png(samples: np.ndarray, depth: int, color_type: int, chunks: bytes = b"") -> bytes:
    """[H, W, C] stored samples -> PNG bytes (filter 0, MSB-first packing below 8 bits)."""
    a = np.asarray(samples, np.int64)
    a = a[..., None] if a.ndim == 2 else a
    h, w, c = a.shape
    raw = b""
    for row in a.reshape(h, w * c):
        if depth == 16:
            data = row.astype(">u2").tobytes()
        elif depth == 8:
            data = row.astype(np.uint8).tobytes()
        else:
            per = 8 // depth
            padded = np.concatenate([row, np.zeros((-len(row)) % per, np.int64)]).reshape(-1, per)
            data = (padded << (depth * np.arange(per - 1, -1, -1))).sum(axis=1).astype(np.uint8).tobytes()
        raw += b"\0" + data
    ihdr = struct.pack(">IIBBBBB", w, h, depth, color_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + chunks + _chunk(b"IDAT", zlib.compress(raw))
            + _chunk(b"IEND", b""))


_GAMMA = _chunk(b"gAMA", struct.pack(">I", 45455)) + _chunk(b"sRGB", b"\0")  # a decoder must not apply them


def _exr(tmp_path, channels: dict[str, np.ndarray]) -> bytes:
    p = tmp_path / "m.exr"
    write_exr(p, channels)
    return p.read_bytes()


# -- PNG: the stored codes (§6.1) ---------------------------------------------------------------


@pytest.mark.parametrize("depth", [2, 4, 8])
def test_palette_png_reads_the_palette_entries(depth):
    palette = np.array([(128, 128, 255), (200, 90, 230), (30, 160, 240), (128, 0, 200)], np.uint8)
    idx = np.array([[0, 1, 2, 3], [3, 2, 1, 0]])
    trns = _chunk(b"tRNS", bytes([255, 0, 128]))  # alpha is ignored, also from tRNS
    data = _png(idx, depth, 3, _chunk(b"PLTE", palette.tobytes()) + trns + _GAMMA)
    codes = map_samples(data, "m.png", "normal")
    assert codes.dtype == np.uint8
    np.testing.assert_array_equal(codes, palette[idx])
    np.testing.assert_array_equal(map_samples(data, "m.png", "height"), palette[idx][..., 0])


@pytest.mark.parametrize("depth", [1, 2, 4])
def test_sub_8_bit_gray_scales_to_8_bits(depth):
    top = 2 ** depth - 1
    vals = np.arange(top + 1)
    data = _png(np.stack([vals, vals[::-1]]), depth, 0, _GAMMA)
    codes = map_samples(data, "m.png", "height")
    np.testing.assert_array_equal(codes, np.stack([vals, vals[::-1]]) * (255 // top))
    # so the height is c / (2^b - 1): 0 and 1 at the ends, evenly spaced between
    h = load_height_map(data, "m.png", 1.0)
    assert h.shape == (2, top + 1, 3)


def test_gray_alpha_png_height_is_the_gray_sample_unpremultiplied():
    gray = np.array([[1000, 40000], [65535, 7]])
    alpha = np.array([[0, 30000], [65535, 1]])
    data = _png(np.stack([gray, alpha], axis=-1), 16, 4, _chunk(b"sBIT", bytes([12, 12])) + _GAMMA)
    codes = map_samples(data, "m.png", "height")
    assert codes.dtype == np.uint16
    np.testing.assert_array_equal(codes, gray)


@pytest.mark.parametrize("color_type,channels", [(0, 1), (4, 2)])
def test_gray_png_is_not_a_normal_map(color_type, channels):
    data = _png(np.full((2, 2, channels), 200), 8, color_type)
    with pytest.raises(MapError):
        load_normal_map(data, "m.png")


def test_rgb_png_codes_ignore_gamma_chunks():
    rgb = np.array([[(10, 128, 250), (255, 0, 77)]])
    data = _png(rgb, 8, 2, _GAMMA + _chunk(b"cHRM", bytes(32)))
    np.testing.assert_array_equal(map_samples(data, "m.png", "normal"), rgb)


# -- EXR: which channels (§6, §7) ---------------------------------------------------------------


def _field(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random((3, 4)).astype(np.float32)


@pytest.mark.parametrize("names,expected", [
    ({"A": 1, "Y": 2}, "Y"),  # A and Y: Y (not the first name)
    ({"R": 1, "G": 2, "B": 3, "Y": 4}, "R"),  # R wins over Y
    ({"1": "uint", "Z": 2, "a": 3}, "Z"),  # UINT ignored; byte order puts 'Z' before 'a'
    ({"height": 5}, "height"),
])
def test_exr_height_channel_choice(tmp_path, names, expected):
    ch = {n: (np.full((3, 4), 9, np.uint32) if v == "uint" else _field(v)) for n, v in names.items()}
    ch = {n: (a.astype(np.float16) if n == "Z" else a) for n, a in ch.items()}  # HALF counts like FLOAT
    got = map_samples(_exr(tmp_path, ch), "m.exr", "height")
    np.testing.assert_array_equal(got, ch[expected].astype(np.float64))


def test_exr_height_map_without_float_channel_does_not_decode(tmp_path):
    with pytest.raises(MapError):
        map_samples(_exr(tmp_path, {"Y": np.zeros((2, 2), np.uint32)}), "m.exr", "height")


def test_exr_normal_map_needs_a_complete_float_set(tmp_path):
    xyz = {c: _field(i) for i, c in enumerate("XYZ")}
    # R and G alone do not make a set: X Y Z is used
    got = map_samples(_exr(tmp_path, {"R": _field(7), "G": _field(8), **xyz}), "m.exr", "normal")
    np.testing.assert_array_equal(got, np.stack([xyz[c] for c in "XYZ"], -1).astype(np.float64))
    # a UINT B makes R G B incomplete: X Y Z again
    got = map_samples(_exr(tmp_path, {"R": _field(7), "G": _field(8), "B": np.ones((3, 4), np.uint32), **xyz}),
                      "m.exr", "normal")
    np.testing.assert_array_equal(got, np.stack([xyz[c] for c in "XYZ"], -1).astype(np.float64))
    with pytest.raises(MapError):
        load_normal_map(_exr(tmp_path, {"R": _field(7), "G": _field(8), "Z": _field(9)}), "m.exr")
    with pytest.raises(MapError):
        load_normal_map(_exr(tmp_path, {c: np.ones((3, 4), np.uint32) for c in "RGB"}), "m.exr")


# -- §7: non-finite heights ----------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_height_flattens_its_four_neighbours(bad):
    Z = np.random.default_rng(3).random((5, 6))
    Z[2, 3] = bad
    t = normals_from_height(Z, 2.0)
    flat = [(2, 2), (2, 4), (1, 3), (3, 3)]
    for j, i in flat:
        np.testing.assert_array_equal(t[j, i], (0.0, 0.0, 1.0))
    Zf = Z.copy()
    Zf[2, 3] = 0.0
    ref = normals_from_height(Zf, 2.0)
    keep = np.ones(Z.shape, bool)
    for j, i in flat:
        keep[j, i] = False
    np.testing.assert_array_equal(t[keep], ref[keep])  # the bad texel itself uses only its neighbours
