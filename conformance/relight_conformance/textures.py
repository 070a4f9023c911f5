"""Procedural normal and height maps for the cases, and their encodings as file bytes
(8-bit PNG, 16-bit PNG, HALF/FLOAT OpenEXR). Encoders are the inverse of spec/shading.md §6:
8 bit c = round(127 v + 128), 16 bit c = round(32767 v + 32768)."""

from __future__ import annotations

import os
import struct
import tempfile
import zlib

import numpy as np
import OpenImageIO as oiio

from relight.exrio import write_exr

__all__ = [
    "png8_bytes", "png16_bytes", "exr_bytes", "encode8", "encode16", "bump_normals", "ridge_normals",
    "bump_heights", "FLAT8", "png_raw_bytes", "png_chunk",
]

#: The flat 8-bit texel: decodes to exactly (0, 0, 1) under §6 (the seed's decoding tilts it by 0.32°).
FLAT8 = (128, 128, 255)


def _via_file(suffix: str, write) -> bytes:
    fd, path = tempfile.mkstemp(suffix=suffix)
    os.close(fd)
    try:
        write(path)
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.unlink(path)


def _png_bytes(img: np.ndarray, fmt) -> bytes:
    img = np.ascontiguousarray(img)
    if img.ndim == 2:
        img = img[..., None]

    def write(path: str) -> None:
        out = oiio.ImageOutput.create(path)
        if out is None:
            raise OSError(f"cannot create {path}: {oiio.geterror()}")
        spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], fmt)
        # The pixels are stored as given: without this OpenImageIO treats RGBA input as premultiplied
        # and divides the color by alpha when writing a PNG.
        spec.attribute("oiio:UnassociatedAlpha", 1)
        if not out.open(path, spec) or not out.write_image(img):
            err = out.geterror()
            out.close()
            raise OSError(f"cannot write {path}: {err}")
        out.close()

    return _via_file(".png", write)


def png8_bytes(img: np.ndarray) -> bytes:
    """uint8 [H, W, C] -> 8-bit PNG bytes (RGBA stored unassociated, as PNG defines)."""
    return _png_bytes(np.asarray(img, np.uint8), oiio.UINT8)


def png16_bytes(img: np.ndarray) -> bytes:
    """uint16 [H, W, C] -> 16-bit PNG bytes."""
    return _png_bytes(np.asarray(img, np.uint16), oiio.UINT16)


def png_chunk(kind: bytes, body: bytes) -> bytes:
    """One PNG chunk: length, type, body, CRC-32 of type and body."""
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)


def png_raw_bytes(samples: np.ndarray, bit_depth: int, color_type: int, chunks: bytes = b"") -> bytes:
    """A PNG written sample by sample, for encodings OpenImageIO does not write (palette, 1/2/4-bit
    gray, gray+alpha with ancillary chunks such as gAMA). ``samples`` [H, W, C] are the stored
    values (palette indices for color type 3); rows are packed most significant bits first, filter
    type 0, and compressed at zlib level 0 (stored blocks: the bytes do not depend on the zlib
    version). ``chunks`` (PLTE, tRNS, gAMA, ...) go between IHDR and IDAT."""
    a = np.asarray(samples)
    if a.ndim == 2:
        a = a[..., None]
    h, w, c = a.shape
    rows = []
    for row in a.reshape(h, w * c).astype(np.int64):
        if bit_depth == 16:
            data = row.astype(">u2").tobytes()
        elif bit_depth == 8:
            data = row.astype(np.uint8).tobytes()
        else:
            per = 8 // bit_depth
            padded = np.concatenate([row, np.zeros((-len(row)) % per, np.int64)]).reshape(-1, per)
            shifts = bit_depth * np.arange(per - 1, -1, -1)
            data = (padded << shifts).sum(axis=1).astype(np.uint8).tobytes()
        rows.append(b"\0" + data)
    ihdr = struct.pack(">IIBBBBB", w, h, bit_depth, color_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + chunks
            + png_chunk(b"IDAT", zlib.compress(b"".join(rows), 0)) + png_chunk(b"IEND", b""))


def exr_bytes(channels: dict[str, np.ndarray]) -> bytes:
    """name -> [H, W] float16/float32 arrays -> EXR bytes."""
    return _via_file(".exr", lambda p: write_exr(p, {k: np.ascontiguousarray(v) for k, v in channels.items()}))


def encode8(v: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(127.0 * np.asarray(v) + 128.0), 0, 255).astype(np.uint8)


def encode16(v: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(32767.0 * np.asarray(v) + 32768.0), 0, 65535).astype(np.uint16)


def _normals_from_slopes(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def bump_heights(size: int, periods: int, amplitude: float) -> np.ndarray:
    """Height field [size, size] (row 0 = top): egg-crate bumps, ``periods`` per map edge."""
    j, i = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5, indexing="ij")
    w = 2 * np.pi * periods / size
    return amplitude * np.sin(w * i) * np.sin(w * j)


def bump_normals(size: int, periods: int, amplitude: float) -> np.ndarray:
    """Unit tangent-space normals [size, size, 3] of the egg-crate height field (texel units;
    tangent-space y points up the image, so d/dy = -d/drow)."""
    j, i = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5, indexing="ij")
    w = 2 * np.pi * periods / size
    dhdx = amplitude * w * np.cos(w * i) * np.sin(w * j)
    dhdrow = amplitude * w * np.sin(w * i) * np.cos(w * j)
    return _normals_from_slopes(dhdx, -dhdrow)


def ridge_normals(size: int, periods: int, amplitude: float) -> np.ndarray:
    """Asymmetric pattern (so a wrong rotation sign shows): ridges varying along x only, with a
    sawtooth profile (steep on one side), plus a constant small tilt towards +y."""
    j, i = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5, indexing="ij")
    phase = (i * periods / size) % 1.0
    dhdx = np.where(phase < 0.75, amplitude, -3.0 * amplitude)
    return _normals_from_slopes(dhdx, np.full_like(dhdx, 0.15))
