"""Resource limits and value ranges for untrusted input (spec/bundle.md §6.1, §7, §12; spec/look.md
§1, §3, §4): how big a look or map file may be, what kind of file may be read, and the ranges that
keep every factor of the shading finite.

:func:`read_regular_file` is the one way the SDK reads a file a user names (a look, a map): it
opens without blocking, refuses anything but a regular file (a device such as ``/dev/zero``, a
FIFO, a socket, a folder) and a file over its size limit *before* reading, and never reads more
than the limit even from a file that grows.
"""

from __future__ import annotations

import errno
import math
import os
import stat

import numpy as np

from .errors import Location, RelightError

__all__ = [
    "MAX_LOOK_BYTES", "MAX_LOOK_DEPTH", "MAX_MAP_TEXELS", "MAP_TEXEL_BYTES", "MAX_MAP_FILE_BYTES", "EXPOSURE_LIMIT",
    "RADIANCE_LIMIT", "LOOK_FACTOR_MAX", "SHININESS_MAX", "FLOAT32_MAX", "NotRegularFile",
    "FileTooLarge", "read_regular_file", "light_radiance_problem", "check_finite_image",
]

#: A look is a few hundred bytes per surface: 16 MiB holds ~50,000 surface entries, far beyond any
#: configurator, and bounds what a reader parses (a path to /dev/zero or a 10 GB file is refused).
MAX_LOOK_BYTES = 1 << 24
#: The schema's own structure nests 5 deep (look, surfaces, entry, uvTransform, scale); 64 leaves
#: room for any extension member while staying far below the recursion limit of every JSON parser
#: (Python's decoder stops near 1000, browsers near 10^4).
MAX_LOOK_DEPTH = 64
#: Texels of one decoded map: 8192 x 8192 (16 times a 2K map). Decoded, a texel costs at most 4
#: channels x 4 bytes (float) plus the 3 x 4-byte unit normal and, for height maps, a float64
#: height and its two differences: <= 52 bytes, so one map stays below 3.3 GiB.
MAX_MAP_TEXELS = 1 << 26
#: The decoded bytes per texel of that bound (RB-MEM-001 reports texels x this).
MAP_TEXEL_BYTES = 52
#: A map file holds at most 4 channels of 4 bytes per texel even uncompressed, plus its header and
#: chunk tables: a bigger file cannot be a valid map and is refused before it is read.
MAX_MAP_FILE_BYTES = MAX_MAP_TEXELS * 16 + (1 << 20)
#: Stops of UsdLux inputs:exposure (bundle.md §6.1, RB-LIT-007). Scenes use a few tens of stops at
#: most; with +-64, color * intensity * 2^exposure stays below 2^(128 + 128 + 64) for any float32
#: color and intensity, so it is computed in float64 without overflow.
EXPOSURE_LIMIT = 64.0
#: Bound on each component of a light's sample radiance (A_l / N_l) L_e,l (RB-LIT-007). With the
#: Look's two multipliers each <= LOOK_FACTOR_MAX the scaled weight stays <= 2^124, 16 times below
#: the largest float32 (2^128), so the per-sample weights of every runtime are finite.
RADIANCE_LIMIT = 2.0 ** 60
#: Upper bound of baseColor, colorMultiplier and intensityMultiplier (look.md §3, §4, RB-LOOK-001;
#: default baseColor RB-SRF-004): 2^32 = 4.3e9, see RADIANCE_LIMIT.
LOOK_FACTOR_MAX = 2.0 ** 32
#: Upper bound of the Blinn-Phong exponent s (look.md §3, RB-SRF-004). The lobe (n.h)^s falls to
#: 1/e at 1 - n.h = 1/s; float32 resolves n.h below 1 in steps of 2^-24, so up to s = 2^24 / 16
#: (1.05e6) the lobe spans at least 16 representable values and a float32 runtime still renders
#: its shape (one step of n.h changes (n.h)^s by s * 2^-24, at most 6% at the bound); beyond, it
#: sees a spike of height (s + 2) / (2 pi) at n.h = 1 and 0 elsewhere, and float64 disagrees.
SHININESS_MAX = 1e6
#: The largest finite float32 (RB-SHD-001: a pixel above it is not representable).
FLOAT32_MAX = float(np.finfo(np.float32).max)


class NotRegularFile(OSError):
    """The path names a device, FIFO, socket or folder, not a regular file."""


class FileTooLarge(OSError):
    """The file is larger than the limit for its kind. ``size`` and ``limit`` in bytes."""

    def __init__(self, path: str, size: int, limit: int) -> None:
        super().__init__(errno.EFBIG, f"{size} bytes, over the limit of {limit} bytes", path)
        self.size, self.limit = size, limit


def read_regular_file(path: str | os.PathLike, limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes. Raises FileNotFoundError,
    :class:`NotRegularFile`, :class:`FileTooLarge` or another OSError (a NUL byte or an unpaired
    surrogate in the path is an OSError with errno EINVAL, not a ValueError)."""
    p = os.fspath(path)
    if "\0" in p:
        raise OSError(errno.EINVAL, "the path contains a NUL byte", p.replace("\0", "\\0"))
    try:  # a path from JSON may hold an unpaired surrogate ("\ud800"), which no file name can
        os.fsencode(p)
    except UnicodeEncodeError:
        raise OSError(errno.EINVAL, "the path is not encodable as a file name (an unpaired surrogate)", ascii(p)) from None
    # O_NONBLOCK: opening a FIFO for reading would otherwise wait for a writer.
    fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise NotRegularFile(errno.EINVAL, "not a regular file (a device, FIFO, socket or folder)", p)
        if st.st_size > limit:
            raise FileTooLarge(p, st.st_size, limit)
        os.set_blocking(fd, True)
        chunks, total = [], 0
        while True:
            b = os.read(fd, min(1 << 20, limit + 1 - total))
            if not b:
                break
            chunks.append(b)
            total += len(b)
            if total > limit:  # the file grew while being read
                raise FileTooLarge(p, total, limit)
        return b"".join(chunks)
    finally:
        os.close(fd)


def light_radiance_problem(shape: str, radius: float, width: float, height: float, color: tuple,
                           intensity: float, exposure: float, normalize: bool, transform: np.ndarray,
                           num_samples: int) -> tuple[str, object, str] | None:
    """RB-LIT-007 for one light (bundle.md §6.1, §6.3): (field, value, what is wrong) or None.
    Computed in float64 without raising: exposure first (it bounds 2^exposure), then each
    component of (A_l / N_l) L_e,l against RADIANCE_LIMIT."""
    e = float(exposure)
    if not abs(e) <= EXPOSURE_LIMIT:
        return "inputs:exposure", e, f"it must lie in [-{EXPOSURE_LIMIT:g}, {EXPOSURE_LIMIT:g}] stops"
    with np.errstate(all="ignore"):
        m3 = np.asarray(transform, dtype=np.float64)[:3, :3]
        s = float(np.cbrt(abs(np.linalg.det(m3))))
        area = math.pi * (radius * s) * (radius * s) if shape == "disk" else (width * s) * (height * s)
        le = np.asarray(color, dtype=np.float64) * float(intensity) * 2.0 ** e
        w = le / max(int(num_samples), 1) * (1.0 if normalize else area)
    w = np.where(le == 0, 0.0, w)  # a black channel stays 0 whatever the area
    if not np.all(w <= RADIANCE_LIMIT):
        worst = float(np.nanmax(np.where(np.isnan(w), np.inf, w)))
        return ("sample radiance", worst,
                f"(A/N) * color * intensity * 2^exposure{'' if normalize else ' (normalize false)'} must be "
                f"<= 2^60 = {RADIANCE_LIMIT:.4g} per channel; lower the intensity or the exposure")
    return None


def check_finite_image(img: np.ndarray) -> None:
    """RB-SHD-001 (shading.md §12): raise where a pixel of the image [H, W, 3] is NaN, infinite or
    beyond the largest float32 (its value overflowed or was undefined), naming the first one."""
    a = np.asarray(img)
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(a) <= FLOAT32_MAX).all(axis=-1)
    if bad.any():
        y, x = (int(v) for v in np.argwhere(bad)[0])
        raise RelightError("RB-SHD-001", Location(pixel=(x, y)), count=int(bad.sum()), pixel=(x, y),
                           detail=f"values beyond the largest float32 ({FLOAT32_MAX:.4g}) or undefined; lower the "
                                  "light intensities or the Look's multipliers")
