"""Measured errors of the approximations spec/analytic.md §9 allows, against the exact integrals of
the analytic oracle (spec/analytic.md §8.1 quotes these figures):

    python -m relight_conformance.analytic_errors [--quick]

- a disc's IB1 by the equal-area regular K-gon (runtimes' default K = 32), on planes parallel to
  the disc at heights h/R and for random tilts at 1.5-3 radii;
- IB3 by IB1 (1 - phi(w_F)), w_F the direction of the clipped polygon's vector form factor.

Only the oracle and these approximations written from the spec text: no runtime, no LTC table.
The specular lobe's LTC error is measured where the table is fitted (tools/relight_tools/ltc_fit.py).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from . import analytic_oracle as A

__all__ = ["disc_polygon", "disc_error_parallel", "disc_error_tilted", "ib3_approximation", "ib3_error", "main"]

#: Heights (in radii) of the parallel-plane rows of spec/analytic.md §8.1.
PARALLEL_HEIGHTS = (1.0, 0.3, 0.1, 0.03, 0.01, 0.003, 5e-4)
#: The camera sits away from the measured points (the integrals need w_o = normalize(-x)).
_CAMERA = np.array([0.3, -2.0, 4.0])


def disc_polygon(shape: A.LightShape, k: int) -> np.ndarray:
    """The regular k-gon with the disc's area (vertex j at angle 2 pi j / k in the light's (e1, e2)
    axes, circumradius R sqrt(2 pi / (k sin(2 pi / k)))), camera-relative [k, 3]."""
    rc = shape.radius * math.sqrt(2 * math.pi / (k * math.sin(2 * math.pi / k)))
    ang = 2 * np.pi * np.arange(k) / k
    return shape.centre + rc * (np.cos(ang)[:, None] * shape.e1 + np.sin(ang)[:, None] * shape.e2)


def _disc(centre: np.ndarray, n_l: np.ndarray, radius: float) -> A.LightShape:
    n_l = n_l / np.linalg.norm(n_l)
    e1 = np.cross(n_l, [0.0, 0.0, 1.0] if abs(n_l[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return A.LightShape("disk", centre, e1, np.cross(-n_l, e1), n_l, radius=radius)


def disc_error_parallel(h: float, k: int = 32, points: int = 24) -> float:
    """max |IB1(k-gon) - IB1(disc)| / max IB1(disc) over points of the plane at height h (R = 1) below
    a disc facing it: the centre, radii up to 1.6 and a dense band of width 16 h around the rim,
    each at 3 angles within one polygon sector."""
    up = np.array([0.0, 1.0, 0.0])
    disc = _disc(_CAMERA + h * up, -up, 1.0)
    poly = disc_polygon(disc, k)
    radii = np.concatenate([np.linspace(0.0, 1.6, points // 3), 1 + np.linspace(-8, 8, points - points // 3) * h])
    pts = [_CAMERA + np.array([r * math.cos(a), 0.0, r * math.sin(a)]) for r in radii
           for a in np.linspace(0.0, 2 * np.pi / k, 3)]
    exact = A.integrals([(p, up, up, 1.0) for p in pts], [disc] * len(pts))[:, 2]
    approx = np.array([A.lambert_polygon(A.clipped_polygon(poly, p, [up]), up) for p in pts])
    return float(np.abs(approx - exact).max() / exact.max())


def disc_error_tilted(count: int = 150, k: int = 32, seed: int = 0) -> tuple[float, float, int]:
    """(max, median, n) of |IB1(k-gon) - IB1(disc)| / IB1(disc) for random discs (R = 1) whose centre
    is 2.5-4 radii from the point, random tilts and normals (so some are clipped by the horizon)."""
    rng = np.random.default_rng(seed)
    pts, shapes = [], []
    for _ in range(count):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        disc = _disc(_CAMERA + rng.uniform(2.5, 4.0) * d, -d + rng.normal(size=3) * 0.8, 1.0)
        n = d + rng.normal(size=3) * 0.7
        n /= np.linalg.norm(n)
        pts.append((_CAMERA, n, n, 1.0))
        shapes.append(disc)
    exact = A.integrals(pts, shapes)[:, 2]
    rel = [abs(A.lambert_polygon(A.clipped_polygon(disc_polygon(s, k), p[0], [p[2], p[1]]), p[1]) - e) / e
           for p, s, e in zip(pts, shapes, exact) if e > 0]
    return float(max(rel)), float(np.median(rel)), len(rel)


def ib3_approximation(poly: np.ndarray, n: np.ndarray, wo: np.ndarray) -> float:
    """spec/analytic.md §9: IB1 (1 - (1 - h_F.w_F)^5) for the clipped polygon ``poly`` (vertices
    relative to x), w_F = normalize(1/2 sum theta_i u_i) (its vector form factor, oriented to n)."""
    w = poly / np.linalg.norm(poly, axis=1, keepdims=True)
    F = np.zeros(3)
    for i in range(len(w)):
        a, b = w[i], w[(i + 1) % len(w)]
        cr = np.cross(a, b)
        sn = float(np.linalg.norm(cr))
        if sn > 0:
            F += math.atan2(sn, float(a @ b)) * cr / sn
    if F @ n < 0:
        F = -F
    wf = F / np.linalg.norm(F)
    hf = (wf + wo) / np.linalg.norm(wf + wo)
    return A.lambert_polygon(poly, n) * (1 - (1 - float(hf @ wf)) ** 5)


def ib3_error(count: int = 300, seed: int = 3) -> tuple[float, float, float, int]:
    """(max, median, 99th percentile, n) of |IB3~ - IB3| / IB1 over random rect lights: distances 0.1-5,
    sizes 0.03-2 of the distance, random tilts, perturbed normals (some clipped by the horizon)."""
    rng = np.random.default_rng(seed)
    base = np.array([0.0, -1.0, -2.0])
    N = np.array([0.0, 1.0, 0.0])
    pts, shapes = [], []
    for _ in range(count):
        n = rng.normal(size=3) * [0.3, 0.1, 0.3] + N
        n /= np.linalg.norm(n)
        x = base + rng.uniform(-1, 1, 3) * [1, 0, 1]
        dist = 10 ** rng.uniform(-1, 0.7)
        d = rng.normal(size=3) * [1, 0.2, 1] + [0, 0.6, 0]
        d /= np.linalg.norm(d)
        e = -d + rng.normal(size=3) * 0.4
        e /= np.linalg.norm(e)
        e1 = np.cross(e, [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        size = dist * 10 ** rng.uniform(-1.5, 0.3)
        shapes.append(A.LightShape("rect", x + dist * d, e1, np.cross(-e, e1), e,
                                   half=(size, size * rng.uniform(0.2, 1.0))))
        pts.append((x, n, N, 10.0))
    exact = A.integrals(pts, shapes)
    errs = []
    for (x, n, N_, _), s, (_, _, ib1, ib3) in zip(pts, shapes, exact):
        if ib1 <= 1e-6:
            continue
        poly = A.clipped_polygon(s.corners(), x, [N_, n])
        errs.append(abs(ib3_approximation(poly, n, -x / np.linalg.norm(x)) - ib3) / ib1)
    e = np.array(errs)
    return float(e.max()), float(np.median(e)), float(np.quantile(e, 0.99)), len(e)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m relight_conformance.analytic_errors", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="only the cheap rows (h >= 0.01 R, 60 tilts, 100 rects)")
    a = p.parse_args(argv)
    heights = [h for h in PARALLEL_HEIGHTS if h >= 0.01] if a.quick else PARALLEL_HEIGHTS
    for h in heights:
        print(f"disc 32-gon, parallel plane at h = {h:g} R: max |dIB1| / max IB1 = {disc_error_parallel(h):.3g}", flush=True)
    mx, med, n = disc_error_tilted(60 if a.quick else 150)
    print(f"disc 32-gon, {n} random tilts at 1.5-3 radii: max |dIB1| / IB1 = {mx:.3g}, median {med:.3g}")
    mx, med, p99, n = ib3_error(100 if a.quick else 300)
    print(f"IB3 ~ IB1 (1 - phi_F), {n} random rects: max |dIB3| / IB1 = {mx:.3g}, median {med:.3g}, 99% {p99:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
