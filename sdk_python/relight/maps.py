"""Decoding normal maps and height maps into unit tangent-space normals (spec/shading.md, maps).

8-bit: v = (c - 128) / 127, 16-bit: v = (c - 32768) / 32767, both clamped to [-1, 1], so the
flat texel (128, 128, 255) / (32768, 32768, 65535) decodes to exactly (0, 0, 1) (the seed's
c/255*2-1 tilted every normal by 1/255). Float EXR texels are taken as they are. Then normalize;
zero-length or non-finite texels become (0, 0, 1).
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
import OpenImageIO as oiio

__all__ = ["decode_normal_texels", "normals_from_height", "load_image", "load_normal_map", "load_height_map", "MapError"]


class MapError(ValueError):
    """A map file that is missing, unreadable or of an unsupported kind."""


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
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    good = np.isfinite(n) & (n > 0)
    out = np.where(good, v / np.where(good, n, 1.0), np.array([0.0, 0.0, 1.0]))
    return out.astype(np.float32)


def normals_from_height(h: np.ndarray, scale: float) -> np.ndarray:
    """Height [H, W] (any float units) -> unit normals float32 [H, W, 3] by central differences in
    texel units with repeat wrap; ``scale`` is height units per texel. Image row 0 is the top, v
    points up, so dh/dv = (h[row-1] - h[row+1]) / 2."""
    h = np.asarray(h, dtype=np.float64)
    dhdu = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)) * 0.5
    dhdv = (np.roll(h, 1, axis=0) - np.roll(h, -1, axis=0)) * 0.5
    v = np.stack([-scale * dhdu, -scale * dhdv, np.ones_like(h)], axis=-1)
    return decode_normal_texels(v)


def load_normal_map(data: bytes, name: str) -> np.ndarray:
    return decode_normal_texels(load_image(data, name))


def load_height_map(data: bytes, name: str, scale: float) -> np.ndarray:
    px = load_image(data, name)[..., 0]
    if px.dtype == np.uint8:
        h = px / 255.0
    elif px.dtype == np.uint16:
        h = px / 65535.0
    else:
        h = px.astype(np.float64)
    return normals_from_height(h, scale)
