"""Fuzz the map decoders: PNG and EXR normal and height maps (input: ``[mode] + image bytes``, see
fuzz.seeds). Contract: MapError, or unit normals float32 [H, W, 3] that are all finite."""

from __future__ import annotations

import struct
import zlib

from fuzz.harness import MapError, Recorder, Violation, load_height_map, load_normal_map, main, np
from fuzz.seeds import HEIGHT_SCALES

REC = Recorder("maps")
#: |n| - 1 allowed for a decoded normal: float32 rounding of a normalised float64 vector (~1e-7).
UNIT_SLACK = 1e-5


def fix_png_crcs(data: bytes) -> bytes:
    """Recompute every chunk's CRC-32 (PNG: length, type, body, CRC of type + body), so a mutated
    chunk reaches libpng's parser instead of its checksum test. Stops at the first chunk whose
    length runs past the end."""
    b = bytearray(data)
    pos = 8
    while pos + 12 <= len(b):
        (n,) = struct.unpack_from(">I", b, pos)
        end = pos + 8 + n
        if end + 4 > len(b):
            break
        struct.pack_into(">I", b, end, zlib.crc32(b[pos + 4:end]))
        pos = end + 4
    return bytes(b)


def _one(data: bytes) -> None:
    mode = data[0]
    name = "map.exr" if mode & 1 else "map.png"
    if mode & 32 and not mode & 1:
        data = data[:1] + fix_png_crcs(data[1:])
    if mode & 2:
        n = load_height_map(data[1:], name, HEIGHT_SCALES[(mode >> 2) % len(HEIGHT_SCALES)])
    else:
        n = load_normal_map(data[1:], name)
    if not isinstance(n, np.ndarray) or n.dtype != np.float32 or n.ndim != 3 or n.shape[2] != 3:
        raise Violation(f"decoded map is {type(n).__name__} {getattr(n, 'dtype', '')} {getattr(n, 'shape', '')}")
    if not np.all(np.isfinite(n)):
        raise Violation("decoded map has non-finite normals")
    if n.size and np.max(np.abs(np.linalg.norm(n.astype(np.float64), axis=-1) - 1.0)) > UNIT_SLACK:
        raise Violation("decoded map has normals that are not unit length")


def TestOneInput(data: bytes) -> None:  # noqa: N802 - libFuzzer's name
    if len(data) < 1:
        return
    REC.run(_one, data, (MapError,))


if __name__ == "__main__":
    main(TestOneInput)
