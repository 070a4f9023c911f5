"""Decoding normal maps and height maps into unit tangent-space normals (spec/shading.md §6, §7).

8-bit: v = (c - 128) / 127, 16-bit: v = (c - 32768) / 32767, both clamped to [-1, 1], so the
flat texel (128, 128, 255) / (32768, 32768, 65535) decodes to exactly (0, 0, 1) (the seed's
c/255*2-1 tilted every normal by 1/255). Float EXR texels are taken as they are. Then normalize;
zero-length or non-finite texels become (0, 0, 1).

Which stored samples a map contributes (:func:`map_samples`):

- PNG (§6.1): the stored sample values, as read by OpenImageIO with unassociated alpha: no gamma,
  ICC or premultiplication, 16 bits kept; palette images expand to their 8-bit RGB entries and
  1/2/4-bit gray scales to 8 bits (c * 255 / (2^b - 1)). Normal maps use the first three channels
  (fewer is RB-LOOK-003); height maps the first (gray, or red).
- OpenEXR: only HALF and FLOAT channels count (UINT channels are ignored). Normal maps use R G B
  when all three exist, else X Y Z, else the map does not decode; height maps use R, else Y, else
  the first channel in byte-wise name order.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
import OpenImageIO as oiio

from .exrio import ExrFormatError, parse_header, read_channels
from .limits import MAP_TEXEL_BYTES, MAX_MAP_TEXELS

__all__ = [
    "decode_normal_texels", "normals_from_height", "load_image", "map_samples", "exr_normal_channels",
    "exr_height_channel", "load_normal_map", "load_height_map", "MapError", "MapTooLarge",
]

#: EXR pixel types a map channel may have (shading.md §6, §7); a map's UINT channels are ignored.
MAP_EXR_TYPES = ("half", "float")


class MapError(ValueError):
    """A map file that is missing, unreadable or of an unsupported kind."""


class MapTooLarge(MapError):
    """A map whose header declares more texels than MAX_MAP_TEXELS (bundle.md §12, RB-MEM-001);
    found before any pixel is decoded. ``texels`` and ``limit``."""

    def __init__(self, name: str, width: int, height: int) -> None:
        self.texels, self.limit = int(width) * int(height), MAX_MAP_TEXELS
        self.need_bytes, self.limit_bytes = self.texels * MAP_TEXEL_BYTES, MAX_MAP_TEXELS * MAP_TEXEL_BYTES
        super().__init__(f"{name}: {width} x {height} texels, over the limit of {MAX_MAP_TEXELS} (MAX_MAP_TEXELS)")


def _check_texels(name: str, width: int, height: int) -> None:
    if int(width) * int(height) > MAX_MAP_TEXELS:
        raise MapTooLarge(name, width, height)


def load_image(data: bytes, name: str) -> np.ndarray:
    """Decode image bytes (PNG or EXR) to its native dtype, [H, W, C] (uint8, uint16 or float32)."""
    suffix = os.path.splitext(name)[1].lower()
    if suffix not in (".png", ".exr"):
        raise MapError(f"{name}: unsupported map type {suffix!r}; use PNG (8/16-bit) or EXR")
    # OIIO decodes from a path; the bytes may come from inside a .usdz, so go through a temp file.
    with tempfile.NamedTemporaryFile(suffix=suffix) as tmp:
        tmp.write(data)
        tmp.flush()
        # Alpha is ignored (spec/shading.md §6): ask for unassociated colour, or OIIO would
        # premultiply the RGB of a PNG with alpha.
        config = oiio.ImageSpec()
        config.attribute("oiio:UnassociatedAlpha", 1)
        inp = oiio.ImageInput.open(tmp.name, config)
        if inp is None:
            raise MapError(f"{name}: cannot decode: {oiio.geterror() or 'unknown error'}")
        try:
            spec = inp.spec()
            _check_texels(name, spec.width, spec.height)
            fmt = spec.format.basetype
            if fmt == oiio.UINT8:
                want = oiio.UINT8
            elif fmt == oiio.UINT16:
                want = oiio.UINT16
            elif fmt in (oiio.HALF, oiio.FLOAT, oiio.DOUBLE):
                want = oiio.FLOAT
            else:
                raise MapError(f"{name}: pixel type {spec.format} unsupported; use 8/16-bit PNG or float EXR")
            px = inp.read_image(0, 0, 0, spec.nchannels, want)
        finally:
            inp.close()
    if px is None or not hasattr(px, "shape"):
        raise MapError(f"{name}: cannot decode pixels: {oiio.geterror() or 'unknown error'}")
    px = np.asarray(px)
    if px.ndim == 2:
        px = px[..., None]
    return px


def exr_normal_channels(names: set[str] | list[str]) -> tuple[str, str, str] | None:
    """§6: the HALF/FLOAT channels a normal map EXR uses: R G B when all three exist, else X Y Z
    when all three exist, else None (the map does not decode, RB-LOOK-003)."""
    have = set(names)
    for triple in (("R", "G", "B"), ("X", "Y", "Z")):
        if have.issuperset(triple):
            return triple
    return None


def exr_height_channel(names: set[str] | list[str]) -> str | None:
    """§7: the HALF/FLOAT channel a height map EXR uses: R, else Y, else the first name in byte-wise
    (code point) order; None when there is none (RB-LOOK-003)."""
    have = set(names)
    if not have:
        return None
    return "R" if "R" in have else "Y" if "Y" in have else min(have)  # code point order = byte order


def _exr_samples(data: bytes, name: str, kind: str) -> np.ndarray:
    try:
        hdr = parse_header(data)
        _check_texels(name, hdr.width, hdr.height)
        ch = read_channels(data, hdr)
    except ExrFormatError as e:
        raise MapError(f"{name}: {e}") from e
    usable = sorted(c for c, t in hdr.channels.items() if t in MAP_EXR_TYPES)
    if kind == "normal":
        triple = exr_normal_channels(usable)
        if triple is None:
            raise MapError(f"{name}: a normal map EXR needs HALF/FLOAT channels R G B or X Y Z; "
                           f"it has {dict(sorted(hdr.channels.items()))}")
        return np.stack([ch[c].astype(np.float64) for c in triple], axis=-1)
    pick = exr_height_channel(usable)
    if pick is None:
        raise MapError(f"{name}: a height map EXR needs a HALF or FLOAT channel; it has {dict(sorted(hdr.channels.items()))}")
    return ch[pick].astype(np.float64)


def map_samples(data: bytes, name: str, kind: str) -> np.ndarray:
    """The stored samples a map contributes (§6, §7): for ``kind`` 'normal' [H, W, 3], for 'height'
    [H, W]; uint8 / uint16 codes for PNG, float64 for EXR. Raises MapError when the file does not
    decode as that kind of map (RB-LOOK-003)."""
    ext = os.path.splitext(name)[1].lower()
    if ext == ".exr":
        return _exr_samples(data, name, kind)
    if ext != ".png":
        raise MapError(f"{name}: unsupported map type {ext!r}; use PNG (8/16-bit) or EXR")
    px = load_image(data, name)
    if px.dtype not in (np.uint8, np.uint16):
        raise MapError(f"{name}: PNG samples must be 8 or 16 bit, got {px.dtype}")
    if kind == "normal":
        if px.shape[2] < 3:
            raise MapError(f"{name}: a normal map PNG needs RGB, RGBA or a palette; it has {px.shape[2]} channel(s)")
        return px[..., :3]
    return px[..., 0]


def decode_normal_texels(px: np.ndarray) -> np.ndarray:
    """Texels [H, W, >=3] of uint8/uint16/float -> unit normals float32 [H, W, 3]."""
    if px.ndim != 3 or px.shape[2] < 3:
        raise MapError(f"a normal map needs 3 channels, got shape {px.shape}")
    rgb = px[..., :3]
    if rgb.dtype == np.uint8:
        v = np.clip((rgb.astype(np.float64) - 128.0) / 127.0, -1.0, 1.0)
    elif rgb.dtype == np.uint16:
        v = np.clip((rgb.astype(np.float64) - 32768.0) / 32767.0, -1.0, 1.0)
    else:
        v = rgb.astype(np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        n = np.linalg.norm(v, axis=-1, keepdims=True)
        good = np.isfinite(n) & (n > 0)
        out = np.where(good, v / np.where(good, n, 1.0), np.array([0.0, 0.0, 1.0]))
    return out.astype(np.float32)


def normals_from_height(h: np.ndarray, scale: float) -> np.ndarray:
    """Height [H, W] (any float units) -> unit normals float32 [H, W, 3] by central differences in
    texel units with repeat wrap; ``scale`` is height units per texel. Image row 0 is the top, v
    points up, so dh/dv = (h[row-1] - h[row+1]) / 2. A texel whose differences are not finite (a
    NaN or infinite neighbour height) gets (0, 0, 1) (§7)."""
    h = np.asarray(h, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        dhdu = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)) * 0.5
        dhdv = (np.roll(h, 1, axis=0) - np.roll(h, -1, axis=0)) * 0.5
        v = np.stack([-scale * dhdu, -scale * dhdv, np.ones_like(h)], axis=-1)
    return decode_normal_texels(v)


def load_normal_map(data: bytes, name: str) -> np.ndarray:
    """Map file bytes -> unit tangent-space normals float32 [H, W, 3] (§6)."""
    return decode_normal_texels(map_samples(data, name, "normal"))


def load_height_map(data: bytes, name: str, scale: float) -> np.ndarray:
    """Map file bytes -> unit tangent-space normals float32 [H, W, 3] of the height field (§7):
    8-bit c/255, 16-bit c/65535, EXR as is."""
    px = map_samples(data, name, "height")
    if px.dtype == np.uint8:
        h = px / 255.0
    elif px.dtype == np.uint16:
        h = px / 65535.0
    else:
        h = px.astype(np.float64)
    return normals_from_height(h, scale)
