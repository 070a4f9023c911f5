"""Writing images for people: linear float -> 8-bit sRGB PNG (documented tone mapping)."""

from __future__ import annotations

import errno
import os

import numpy as np
import OpenImageIO as oiio

from .files import atomic_output

__all__ = ["to_srgb8", "write_png", "write_exr_rgb"]


def to_srgb8(linear: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """float [H, W, 3] linear radiance -> uint8 sRGB. Tone mapping: multiply by 2^exposure, clamp to
    [0, 1], apply the sRGB transfer function (IEC 61966-2-1), round. NaN/Inf become 0."""
    x = np.nan_to_num(np.asarray(linear, dtype=np.float64) * 2.0 ** exposure, nan=0.0, posinf=1.0, neginf=0.0)
    x = np.clip(x, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def write_png(path: str | os.PathLike, img: np.ndarray, compression: int | None = None, arg: str | None = None) -> None:
    """Write uint8 or uint16 [H, W] / [H, W, C] (C = 1, 3 or 4) as an 8- or 16-bit PNG;
    ``compression`` is the zlib level (None: OpenImageIO's default). Atomic and verified
    (relight.files.atomic_output): the file is read back and compared before it replaces ``path``;
    a failed write (e.g. a full disk, which OpenImageIO reports only through ``geterror``) raises
    relight.files.OutputError (naming the argument ``arg``, e.g. "-o") and leaves ``path`` as it was."""
    img = np.ascontiguousarray(img)
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"write_png needs uint8 or uint16 pixels, got {img.dtype}")
    if img.ndim == 2:
        img = img[..., None]
    with atomic_output(path, arg, verify=lambda p: _verify_png(p, img)) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise OSError(errno.EIO, f"OpenImageIO cannot create a PNG writer ({_first_line(oiio.geterror())})")
        spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.UINT8 if img.dtype == np.uint8 else oiio.UINT16)
        if compression is not None:
            spec.attribute("png:compressionLevel", compression)
        ok = bool(out.open(str(tmp), spec)) and bool(out.write_image(img))
        err = out.geterror()
        ok = bool(out.close()) and ok
        err = err or out.geterror()
        if not ok or err:
            raise OSError(errno.EIO, f"OpenImageIO could not write the PNG ({_first_line(err) or 'unknown error'})")


def _first_line(text: str) -> str:
    lines = [t.strip() for t in str(text).splitlines() if t.strip()]
    return lines[0] if lines else ""


def _verify_png(path: os.PathLike, img: np.ndarray) -> None:
    """Read the PNG back; raise OSError unless it holds exactly ``img``."""
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise OSError(errno.EIO, f"the written PNG does not read back ({_first_line(oiio.geterror())})")
    try:
        px = inp.read_image(0, 0, 0, inp.spec().nchannels, oiio.UINT8 if img.dtype == np.uint8 else oiio.UINT16)
        err = inp.geterror()
    finally:
        inp.close()
    px = None if px is None else np.asarray(px)
    if px is None or err or px.size != img.size or px.reshape(img.shape).tobytes() != img.tobytes():
        raise OSError(errno.EIO, f"the written PNG does not read back as written ({_first_line(err) or 'pixels differ'})")


def write_exr_rgb(path: str | os.PathLike, img: np.ndarray, arg: str | None = None) -> None:
    """Write float32 [H, W, 3] as an EXR with channels R, G, B (atomic and verified: exrio.write_exr)."""
    from .exrio import write_exr

    img = np.asarray(img, dtype=np.float32)
    write_exr(path, {c: np.ascontiguousarray(img[..., i]) for i, c in enumerate("RGB")}, arg=arg)
