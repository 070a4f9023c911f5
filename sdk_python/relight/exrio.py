"""OpenEXR reading and writing for bundle parts (python ``OpenEXR`` 3.x).

The header is parsed here directly (magic, attributes, channel list, data window) so that sizes and
pixel types are known *before* any pixel is allocated: the python binding's header-only mode does
not report channel types, and the memory rule (RB-MEM-001) must refuse before allocating.
"""

from __future__ import annotations

import errno
import io
import os
import struct
from dataclasses import dataclass

import numpy as np
import OpenEXR

from .files import atomic_output

__all__ = ["ExrHeader", "ExrFormatError", "parse_header", "read_channels", "write_exr", "PIXEL_TYPES"]

PIXEL_TYPES = {0: "uint", 1: "half", 2: "float"}
_DTYPES = {"uint": np.uint32, "half": np.float16, "float": np.float32}
_BYTES = {"uint": 4, "half": 2, "float": 4}
_MAGIC = 20000630
#: A real bundle part's header is a few KB; refusing longer ones bounds work on corrupt input.
_MAX_HEADER_BYTES = 1 << 20


class ExrFormatError(ValueError):
    """The bytes are not a readable single-part scanline OpenEXR file."""


@dataclass(frozen=True)
class ExrHeader:
    width: int
    height: int
    channels: dict[str, str]  # name -> "uint" | "half" | "float"
    attributes: dict[str, str]  # custom string attributes

    def nbytes(self) -> int:
        return self.width * self.height * sum(_BYTES[t] for t in self.channels.values())


def parse_header(data: bytes) -> ExrHeader:
    """Parse the header of a single-part EXR from its first bytes (no pixel data needed)."""
    if len(data) < 8:
        raise ExrFormatError("file is shorter than an OpenEXR header")
    magic, version = struct.unpack_from("<ii", data, 0)
    if magic != _MAGIC:
        raise ExrFormatError("not an OpenEXR file (bad magic number)")
    if version & 0x1000:
        raise ExrFormatError("multi-part EXR files are not used by bundles")
    pos = 8
    channels: dict[str, str] = {}
    attrs: dict[str, str] = {}
    window = None
    end = min(len(data), _MAX_HEADER_BYTES)

    def cstr(p: int) -> tuple[str, int]:
        z = data.find(b"\0", p, end)
        if z < 0:
            raise ExrFormatError("truncated header")
        return data[p:z].decode("latin-1"), z + 1

    while True:
        if pos >= end:
            raise ExrFormatError("truncated header")
        if data[pos] == 0:
            break
        name, pos = cstr(pos)
        typ, pos = cstr(pos)
        if pos + 4 > end:
            raise ExrFormatError("truncated header")
        (size,) = struct.unpack_from("<i", data, pos)
        pos += 4
        if size < 0 or pos + size > end:
            raise ExrFormatError(f"attribute {name!r} overruns the header")
        body = data[pos:pos + size]
        pos += size
        if name == "channels" and typ == "chlist":
            q = 0
            while q < len(body) and body[q] != 0:
                z = body.find(b"\0", q)
                if z < 0 or z + 17 > len(body):
                    raise ExrFormatError("corrupt channel list")
                cname = body[q:z].decode("latin-1")
                ptype, _plin, xs, ys = struct.unpack_from("<iB3xii", body, z + 1)
                if ptype not in PIXEL_TYPES:
                    raise ExrFormatError(f"channel {cname!r} has unknown pixel type {ptype}")
                if xs != 1 or ys != 1:
                    raise ExrFormatError(f"channel {cname!r} is subsampled; bundles need full-resolution channels")
                channels[cname] = PIXEL_TYPES[ptype]
                q = z + 17
        elif name == "dataWindow" and typ == "box2i":
            if size != 16:
                raise ExrFormatError("corrupt dataWindow")
            window = struct.unpack("<iiii", body)
        elif typ == "string":
            attrs[name] = body.decode("utf-8", "replace")
    if window is None:
        raise ExrFormatError("header has no dataWindow")
    x0, y0, x1, y1 = window
    w, h = x1 - x0 + 1, y1 - y0 + 1
    if w < 1 or h < 1:
        raise ExrFormatError(f"empty data window {window}")
    return ExrHeader(w, h, channels, attrs)


def read_channels(data: bytes, expect: ExrHeader | None = None) -> dict[str, np.ndarray]:
    """Decode every channel of an EXR held in memory: name -> array [H, W] of its own dtype."""
    header = expect or parse_header(data)
    try:
        f = OpenEXR.File(io.BytesIO(data), separate_channels=True)
        chans = {name: np.asarray(c.pixels) for name, c in f.channels().items()}
    except Exception as e:  # the binding raises RuntimeError/ValueError/IndexError on corrupt data
        raise ExrFormatError(f"pixel data unreadable: {e}") from e
    for name, typ in header.channels.items():
        a = chans.get(name)
        if a is None or a.shape != (header.height, header.width) or a.dtype != _DTYPES[typ]:
            raise ExrFormatError(f"channel {name!r} did not decode as {typ} {header.height}x{header.width}")
    return chans


def write_exr(path: str | os.PathLike, channels: dict[str, np.ndarray], attributes: dict[str, str] | None = None,
              arg: str | None = None) -> None:
    """Write a single-part scanline, ZIP-compressed EXR. Arrays are [H, W] of uint32/float16/float32.
    Atomic and verified (relight.files.atomic_output); a failure raises OutputError naming ``arg``."""
    shapes = {a.shape for a in channels.values()}
    if len(shapes) != 1:
        raise ValueError(f"all channels must have one shape, got {shapes}")
    for name, a in channels.items():
        if a.dtype not in (np.uint32, np.float16, np.float32):
            raise ValueError(f"channel {name!r} has dtype {a.dtype}; use uint32, float16 or float32")
    header: dict[str, object] = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    header.update(attributes or {})
    data = {k: np.ascontiguousarray(v) for k, v in channels.items()}
    with atomic_output(path, arg, verify=lambda p: _verify_exr(p, data)) as tmp:
        try:
            OpenEXR.File(header, dict(data)).write(str(tmp))  # a copy: the binding replaces the values
        except RuntimeError as e:  # the binding reports I/O failures (a full disk) as RuntimeError
            raise OSError(errno.EIO, f"OpenEXR could not write the file ({_first_line(e)})") from e


def _first_line(e: BaseException) -> str:
    lines = [t.strip() for t in str(e).splitlines() if t.strip()]
    return lines[0] if lines else type(e).__name__


def _verify_exr(path: os.PathLike, data: dict[str, np.ndarray]) -> None:
    """Read the EXR back; raise OSError unless every channel holds exactly the bytes written
    (ZIP compression is lossless, so equality is bit for bit)."""
    try:
        f = OpenEXR.File(str(path), separate_channels=True)
        back = {name: np.asarray(c.pixels) for name, c in f.channels().items()}
    except Exception as e:  # the binding raises RuntimeError/ValueError on a truncated file
        raise OSError(errno.EIO, f"the written EXR does not read back ({_first_line(e)})") from e
    for name, a in data.items():
        b = back.get(name)
        if b is None or b.dtype != a.dtype or b.shape != a.shape or b.tobytes() != a.tobytes():
            raise OSError(errno.EIO, f"the written EXR does not read back as written (channel {name!r})")
