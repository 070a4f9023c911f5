"""Stratified light samples (bundle.md §6.4): N equal-area cells, one uniform point in each.

A rectangle is split into an nx x ny grid (nx * ny = N, the factor pair whose cell shape is closest
to square); a disk uses the same jittered grid on the square [-1, 1]² mapped by Shirley and Chiu's
concentric map, which preserves area ratios, so the N cells of the disk have equal area too.
Samples are in the light's USD local XY frame, in light-local units.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["grid_dims", "stratified_unit_square", "concentric_disk", "light_samples"]


def grid_dims(n: int, aspect: float = 1.0) -> tuple[int, int]:
    """Factor pair (nx, ny), nx * ny = n, minimising |log((nx / ny) / aspect)| (cells closest to square)."""
    if n < 1:
        raise ValueError(f"sample count must be >= 1, got {n}")
    best = (n, 1)
    best_err = math.inf
    for ny in range(1, int(math.isqrt(n)) + 1):
        if n % ny:
            continue
        for nx_, ny_ in ((n // ny, ny), (ny, n // ny)):
            err = abs(math.log((nx_ / ny_) / aspect))
            if err < best_err:
                best, best_err = (nx_, ny_), err
    return best


def stratified_unit_square(n: int, rng: np.random.Generator, aspect: float = 1.0) -> np.ndarray:
    """float64 [n, 2] in [0, 1)²: one uniform point per cell of an nx x ny grid (row-major)."""
    nx, ny = grid_dims(n, aspect)
    j, i = np.divmod(np.arange(n), nx)
    u = (i + rng.random(n)) / nx
    v = (j + rng.random(n)) / ny
    return np.stack([u, v], axis=1)


def concentric_disk(p: np.ndarray) -> np.ndarray:
    """Shirley-Chiu concentric map of [0, 1)² onto the unit disk (area preserving up to pi/4)."""
    a = 2.0 * p[:, 0] - 1.0
    b = 2.0 * p[:, 1] - 1.0
    out = np.zeros_like(p)
    big_a = np.abs(a) > np.abs(b)
    nz = (a != 0) | (b != 0)
    m = big_a & nz
    r = np.where(m, a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = np.where(m, (math.pi / 4) * (b / a), (math.pi / 2) - (math.pi / 4) * (a / b))
    phi = np.where(nz, phi, 0.0)
    out[:, 0] = np.where(nz, r * np.cos(phi), 0.0)
    out[:, 1] = np.where(nz, r * np.sin(phi), 0.0)
    return out


def light_samples(kind: str, n: int, rng: np.random.Generator, radius: float = 0.5, width: float = 1.0,
                  height: float = 1.0) -> np.ndarray:
    """Stratified samples float64 [n, 2] on a disk (``radius``) or rect (``width`` x ``height``),
    centred at the light's origin, light-local units."""
    if kind == "disk":
        d = concentric_disk(stratified_unit_square(n, rng))
        # the map's float rounding can put a rim point a few ulps outside; keep it on the disk
        rr = np.linalg.norm(d, axis=1, keepdims=True)
        d = np.where(rr > 1.0, d / rr, d)
        return d * radius
    if kind == "rect":
        p = stratified_unit_square(n, rng, aspect=width / height)
        return np.stack([(p[:, 0] - 0.5) * width, (p[:, 1] - 0.5) * height], axis=1)
    raise ValueError(f"unknown light kind {kind!r}")
