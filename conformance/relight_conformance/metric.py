"""The comparison metric of the conformance suite.

    error = max over pixels (x, y) and channels c of |A[y, x, c] - E[y, x, c]| / max(peak, floor),
    peak  = max |E|,

with E the expected (oracle) image and A the runtime's image. A case passes iff A has the
expected size, every value of A is finite, and error <= the case's tolerance. Normalising by the
peak makes tolerances independent of the scene's radiance units; the floor keeps an all-black
expected image from dividing by 0 (the comparison is then absolute).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Comparison", "relative_error", "compare"]

_CHANNELS = "RGB"


@dataclass
class Comparison:
    passed: bool
    error: float  # the metric (inf when A is not finite or has the wrong shape)
    pixel: tuple[int, int] | None  # (x, y) of the largest error or of the first non-finite value
    channel: str | None
    expected_value: float | None
    actual_value: float | None
    scale: float  # max(peak, floor)
    reason: str  # one line: why it failed, or the error when it passed


def relative_error(expected: np.ndarray, actual: np.ndarray, floor: float) -> tuple[float, tuple[int, int, int]]:
    """(error, (x, y, c) of the maximum) for finite images of equal shape [H, W, 3]."""
    E = np.asarray(expected, dtype=np.float64)
    A = np.asarray(actual, dtype=np.float64)
    scale = max(float(np.abs(E).max()) if E.size else 0.0, floor)
    diff = np.abs(A - E) / scale
    k = int(np.argmax(diff))
    y, x, c = np.unravel_index(k, diff.shape)
    return float(diff.flat[k]), (int(x), int(y), int(c))


def compare(expected: np.ndarray, actual: np.ndarray, tolerance: float, floor: float) -> Comparison:
    E = np.asarray(expected, dtype=np.float64)
    A = np.asarray(actual, dtype=np.float64)
    scale = max(float(np.abs(E).max()), floor)
    if A.shape != E.shape:
        return Comparison(False, float("inf"), None, None, None, None, scale,
                          f"image is {A.shape[1]}x{A.shape[0]}, expected {E.shape[1]}x{E.shape[0]}")
    bad = ~np.isfinite(A)
    if bad.any():
        y, x, c = (int(v) for v in np.argwhere(bad)[0])
        return Comparison(False, float("inf"), (x, y), _CHANNELS[c], float(E[y, x, c]), float(A[y, x, c]), scale,
                          f"{int(bad.sum())} non-finite values, first {A[y, x, c]} at pixel ({x}, {y}) channel "
                          f"{_CHANNELS[c]}")
    err, (x, y, c) = relative_error(E, A, floor)
    ok = err <= tolerance
    where = f"at pixel ({x}, {y}) channel {_CHANNELS[c]}: expected {E[y, x, c]:.6g}, got {A[y, x, c]:.6g}"
    reason = (f"error {err:.3g} <= tolerance {tolerance:g}" if ok
              else f"error {err:.3g} > tolerance {tolerance:g} {where}")
    return Comparison(ok, err, (x, y), _CHANNELS[c], float(E[y, x, c]), float(A[y, x, c]), scale, reason)
