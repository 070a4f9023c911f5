"""Linearly transformed cosines (LTC, Heitz et al. 2016) fitted to the specular lobe of spec/shading.md.

The lobe is the F = 1 specular BRDF times cos_i (shading.md §10, stable form of §11):

    f(w_i) = (s+2)/(2 pi) (n.h)^s G',   G' = min(1/(4 n.w_o), n.h/(2 w_o.h), (n.h)(n.w_i)/(2 (w_o.h)(n.w_o)))

for n.w_i > 0 and n.w_o > 0, else 0. Everything here is numpy float64 (bundle layer: no torch).

Local frame (t1, t2, n): n = z, t1 = normalize(w_o - (n.w_o) n) (any unit perpendicular of n when
w_o = n), t2 = n x t1; so w_o = (sqrt(1 - mu_o^2), 0, mu_o) and the lobe leans towards -t1.

The table (relight/data/ltc_relight_1.json + .f32, written by ``relight ltc-fit``) holds per grid
node (alpha, mu_o), alpha = sqrt(2/(s+2)):

* ``minv``: M^-1 of the fitted LTC relative to the mirror frame, scaled so that minv[1,1] = 1, of
  the form [[m00, 0, m02], [0, 1, 0], [m20, 0, m22]] (the LTC integral is invariant to the scale).
  The matrix in the local frame is minv @ R_m(mu_o)^T with R_m(mu_o)^T = [[mu, 0, so], [0, 1, 0],
  [-so, 0, mu]], so = sqrt(1 - mu^2) (R_m turns z into the mirror direction (-so, 0, mu)): the
  interpolated table then never moves the lobe off the mirror direction, which matters when the
  lobe (~2/sqrt(s) rad) is much narrower than a grid cell in mu;
* ``e1`` = int_H f dw and ``e5`` = int_H f (1 - h.w_i)^5 dw (accurate fp64 quadrature, not fitted);
* the model is the LTC density restricted to n.w > 0 and renormalised by its mass there,
  ``horizon`` = (1 + m00 / sqrt(m00^2 + m20^2)) / 2 of the local-frame M^-1 that :func:`lookup`
  returns (not stored), so that a light covering the whole hemisphere gives E exactly:
  int_P f dw ~ E1 * LTC(P clipped by n) / horizon.

:func:`ltc_polygon_integral` and :func:`lambert_polygon_integral` are the slow, obvious references
that the torch, ONNX and other runtimes are tested against.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from importlib import resources

import numpy as np

__all__ = [
    "LtcTable",
    "LtcLookup",
    "load_ltc_table",
    "lookup",
    "directional_albedo",
    "specular_lobe",
    "clip_polygon",
    "ltc_polygon_integral",
    "lambert_polygon_integral",
    "ib3_approximation",
    "disc_polygon_local",
]

#: Channels of the table payload, in order (float32 little-endian, C order [n_alpha, n_mu, 6]).
CHANNELS = ("m00", "m02", "m20", "m22", "E1", "E5")
TABLE_NAME = "ltc_relight_1"


@dataclass(frozen=True)
class LtcTable:
    """The fitted table, widened to float64.

    Attributes:
        version: table version (1).
        alpha: float64 [n_alpha] node values of alpha = sqrt(2/(s+2)), ascending
            (alpha_i = alpha_min + (1 - alpha_min) (i/(n_alpha-1))^alpha_power).
        mu: float64 [n_mu] node values of mu_o = n.w_o, descending (mu_j = 1 - (j/(n_mu-1))^2).
        alpha_power: the exponent p of the alpha axis.
        minv: float64 [n_alpha, n_mu, 3, 3] M^-1 per node relative to the mirror frame (minv[..., 1, 1] = 1);
            :func:`lookup` returns the local-frame matrix minv @ R_m(mu_o)^T.
        e1, e5: float64 [n_alpha, n_mu].
        meta: the json metadata (grid, fit errors, how they were measured).
    """

    version: int
    alpha: np.ndarray
    mu: np.ndarray
    alpha_power: float
    minv: np.ndarray
    e1: np.ndarray
    e5: np.ndarray
    meta: dict

    @property
    def alpha_min(self) -> float:
        return float(self.alpha[0])


@dataclass(frozen=True)
class LtcLookup:
    """Bilinearly interpolated table values; every array has the broadcast shape of (s, mu_o).

    Attributes:
        minv: float64 [..., 3, 3] M^-1 in the local frame (t1, t2, n): the interpolated table entry
            times R_m(mu_o)^T (minv[..., 1, 1] = 1).
        e1, e5: float64 [...].
        horizon: float64 [...], the LTC's mass above n.w = 0, :func:`horizon_mass` of ``minv``.
    """

    minv: np.ndarray
    e1: np.ndarray
    e5: np.ndarray
    horizon: np.ndarray


def table_from_arrays(payload: np.ndarray, meta: dict) -> LtcTable:
    """Build an :class:`LtcTable` from a float [n_alpha, n_mu, 6] payload and its json metadata."""
    g = meta["grid"]
    na, nm = int(g["nAlpha"]), int(g["nMu"])
    p = float(g["alphaPower"])
    amin = float(g["alphaMin"])
    data = np.asarray(payload, dtype=np.float64).reshape(na, nm, len(CHANNELS))
    i = np.arange(na, dtype=np.float64) / (na - 1)
    j = np.arange(nm, dtype=np.float64) / (nm - 1)
    minv = np.zeros((na, nm, 3, 3))
    minv[..., 0, 0] = data[..., 0]
    minv[..., 0, 2] = data[..., 1]
    minv[..., 1, 1] = 1.0
    minv[..., 2, 0] = data[..., 2]
    minv[..., 2, 2] = data[..., 3]
    return LtcTable(version=int(meta["version"]), alpha=amin + (1.0 - amin) * i ** p, mu=1.0 - j * j,
                    alpha_power=p, minv=minv, e1=data[..., 4].copy(), e5=data[..., 5].copy(), meta=meta)


@functools.lru_cache(maxsize=1)
def load_ltc_table() -> LtcTable:
    """The packaged table (relight/data/ltc_relight_1.json + .f32), read once and cached."""
    base = resources.files("relight") / "data"
    meta = json.loads((base / f"{TABLE_NAME}.json").read_text(encoding="utf-8"))
    raw = (base / f"{TABLE_NAME}.f32").read_bytes()
    payload = np.frombuffer(raw, dtype="<f4")
    return table_from_arrays(payload, meta)


def grid_coordinates(table: LtcTable, s, mu_o) -> tuple[np.ndarray, np.ndarray]:
    """Continuous table coordinates (x_alpha in [0, n_alpha-1], x_mu in [0, n_mu-1]) of (s, mu_o), clamped.

    x_alpha = (n_alpha-1) ((alpha - alpha_min)/(1 - alpha_min))^(1/p), alpha = sqrt(2/(s+2));
    x_mu = (n_mu-1) sqrt(1 - mu_o).
    """
    s = np.asarray(s, dtype=np.float64)
    mu = np.asarray(mu_o, dtype=np.float64)
    na, nm = table.alpha.size, table.mu.size
    a = np.sqrt(2.0 / (np.maximum(s, 0.0) + 2.0))
    ta = np.clip((a - table.alpha_min) / (1.0 - table.alpha_min), 0.0, 1.0) ** (1.0 / table.alpha_power)
    tm = np.sqrt(np.clip(1.0 - mu, 0.0, 1.0))
    return ta * (na - 1), tm * (nm - 1)


def _bilinear(grid: np.ndarray, xa: np.ndarray, xm: np.ndarray) -> np.ndarray:
    """grid [na, nm, ...] sampled at continuous coordinates (xa, xm) (already clamped)."""
    na, nm = grid.shape[0], grid.shape[1]
    i0 = np.clip(np.floor(xa).astype(np.int64), 0, na - 2)
    j0 = np.clip(np.floor(xm).astype(np.int64), 0, nm - 2)
    fa = xa - i0
    fm = xm - j0
    extra = (1,) * (grid.ndim - 2)
    fa = fa.reshape(fa.shape + extra)
    fm = fm.reshape(fm.shape + extra)
    return ((1 - fa) * (1 - fm) * grid[i0, j0] + fa * (1 - fm) * grid[i0 + 1, j0]
            + (1 - fa) * fm * grid[i0, j0 + 1] + fa * fm * grid[i0 + 1, j0 + 1])


def lookup(s, mu_o, table: LtcTable | None = None) -> LtcLookup:
    """Bilinear lookup of the table at shininess ``s`` and ``mu_o`` = n.w_o (array_like, broadcast).

    Clamped to the grid: s in [0, 1e6] (alpha in [alpha_min, 1]), mu_o in [0, 1].
    """
    t = table if table is not None else load_ltc_table()
    s_b, m_b = np.broadcast_arrays(np.asarray(s, dtype=np.float64), np.asarray(mu_o, dtype=np.float64))
    xa, xm = grid_coordinates(t, s_b, m_b)
    mu_c = np.clip(m_b, 0.0, 1.0)
    so = np.sqrt(1.0 - mu_c * mu_c)
    rt = np.zeros(mu_c.shape + (3, 3))
    rt[..., 0, 0] = mu_c
    rt[..., 0, 2] = so
    rt[..., 1, 1] = 1.0
    rt[..., 2, 0] = -so
    rt[..., 2, 2] = mu_c
    minv = _bilinear(t.minv, xa, xm) @ rt
    return LtcLookup(minv=minv, e1=_bilinear(t.e1, xa, xm), e5=_bilinear(t.e5, xa, xm), horizon=horizon_mass(minv))


def horizon_mass(minv) -> np.ndarray:
    """Mass above n.w = 0 of the LTC density with inverse matrix ``minv`` (float64 [..., 3, 3] of the
    isotropic form, det > 0): the image of that hemisphere under M^-1 is the hemisphere around
    row 2 of M, proportional to (-m20, 0, m00), and the clamped cosine integrates over a hemisphere
    whose pole makes the angle gamma with z to (1 + cos gamma)/2."""
    minv = np.asarray(minv, dtype=np.float64)
    a, c = minv[..., 0, 0], minv[..., 2, 0]
    return 0.5 * (1.0 + a / np.sqrt(a * a + c * c))


def directional_albedo(s, mu_o, r0, table: LtcTable | None = None) -> np.ndarray:
    """int_H f_spec cos_i dw with Schlick F: r0 E1 + (1 - r0) E5 (float64, broadcast shape of the inputs)."""
    lk = lookup(s, mu_o, table)
    r0 = np.asarray(r0, dtype=np.float64)
    return r0 * lk.e1 + (1.0 - r0) * lk.e5


def specular_lobe(w_i, n, w_o, s: float, fresnel: bool = False) -> np.ndarray:
    """The lobe f(w_i) = (s+2)/(2 pi) (n.h)^s G' (times (1 - h.w_i)^5 if ``fresnel``), shading.md §10-§11.

    Args:
        w_i: float64 [..., 3] unit directions; n, w_o: float64 [3] unit vectors (or broadcastable [..., 3]).
        s: shininess >= 0.

    Returns:
        float64 [...]; 0 where n.w_i <= 0 or n.w_o <= 0.
    """
    w_i = np.asarray(w_i, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    w_o = np.asarray(w_o, dtype=np.float64)
    cos_i = np.sum(w_i * n, axis=-1)
    nwo = np.sum(w_o * n, axis=-1) * np.ones_like(cos_i)
    hv = w_i + w_o
    hl = np.linalg.norm(hv, axis=-1)
    ok = (cos_i > 0) & (nwo > 0) & (hl > 0)
    hl = np.where(ok, hl, 1.0)
    nh = np.minimum(np.sum(hv * n, axis=-1) / hl, 1.0)
    woh = 0.5 * hl  # w_o.h = h.w_i = |w_i + w_o| / 2
    nwo_s = np.where(ok, nwo, 1.0)
    g = np.minimum(0.25 / nwo_s, nh / (2.0 * woh) * np.minimum(1.0, cos_i / nwo_s))
    with np.errstate(divide="ignore"):
        d = np.where(nh > 0, np.exp(float(s) * np.log(np.where(nh > 0, nh, 1.0))), 0.0)
    val = (float(s) + 2.0) / (2.0 * math.pi) * d * g
    if fresnel:
        val = val * (1.0 - woh) ** 5
    return np.where(ok, val, 0.0)


def clip_polygon(poly, normal) -> np.ndarray:
    """Sutherland-Hodgman: the part of the convex polygon ``poly`` (float64 [K, 3]) with normal.p >= 0.

    Returns float64 [K', 3] (K' may be 0; at most K + 1 vertices). The intersection point of an
    edge (a, b) is a + t (b - a), t = d_a / (d_a - d_b), d = normal.p.
    """
    poly = np.asarray(poly, dtype=np.float64).reshape(-1, 3)
    normal = np.asarray(normal, dtype=np.float64)
    out = []
    k = poly.shape[0]
    d = poly @ normal
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        da, db = d[i], d[(i + 1) % k]
        if da >= 0:
            out.append(a)
        if (da >= 0) != (db >= 0):
            t = da / (da - db)
            out.append(a + t * (b - a))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def _edge_vectors(poly: np.ndarray) -> np.ndarray:
    """Sum over the edges of the (clipped) polygon of theta_e * normalize(v_i x v_j), float64 [3].

    theta_e = atan2(|v_i x v_j|, v_i . v_j) is the edge's angle at the origin (accurate for tiny
    polygons, unlike acos). Degenerate edges (parallel vertex directions) contribute nothing.
    """
    if poly.shape[0] < 3:
        return np.zeros(3)
    v = poly / np.linalg.norm(poly, axis=1, keepdims=True)
    w = np.roll(v, -1, axis=0)
    c = np.cross(v, w)
    cl = np.linalg.norm(c, axis=1)
    theta = np.arctan2(cl, np.sum(v * w, axis=1))
    good = cl > 0
    return np.sum(np.where(good[:, None], c * (theta / np.where(good, cl, 1.0))[:, None], 0.0), axis=0)


def vector_form_factor(polygon, n, N_hat=None) -> np.ndarray:
    """(1/2) sum_e theta_e u_e of the polygon clipped by N_hat (if given) and n, oriented so that its
    n-component is >= 0; float64 [3]. Its dot with n is :func:`lambert_polygon_integral`."""
    p = np.asarray(polygon, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(n, dtype=np.float64)
    if N_hat is not None:
        p = clip_polygon(p, N_hat)
    p = clip_polygon(p, n)
    # Drop vertices at the origin (no direction); a light through the shading point subtends nothing there.
    p = p[np.linalg.norm(p, axis=1) > 0]
    f = 0.5 * _edge_vectors(p)
    return -f if f @ n < 0 else f


def lambert_polygon_integral(polygon, n, N_hat=None) -> float:
    """IB1 = int over the polygon's solid angle of chi' cos_i dw (exact), cos_i = n.w.

    Args:
        polygon: float64 [K, 3] vertices of a convex planar polygon relative to the shading point,
            either winding (the one-sided cos_l > 0 test is the caller's: all or nothing).
        n: float64 [3] unit normal (the perturbed one); N_hat: float64 [3] unit stored normal or None.

    The polygon is clipped by N_hat.w >= 0 (if given) and n.w >= 0, then
    IB1 = (1/2) |sum_e theta_e u_e . n| (Lambert's edge formula, u_e = normalize(v_i x v_j)).
    """
    return float(vector_form_factor(polygon, n, N_hat) @ np.asarray(n, dtype=np.float64))


def ib3_approximation(polygon, n, w_o, N_hat=None) -> float:
    """IB3 ~ IB1 (1 - phi(w_F)), w_F = normalize(vector form factor of the clipped polygon),
    h_F = normalize(w_F + w_o), phi = (1 - h_F.w_F)^5 (analytic design doc). 0 if IB1 = 0."""
    f = vector_form_factor(polygon, n, N_hat)
    ib1 = float(f @ np.asarray(n, dtype=np.float64))
    fl = np.linalg.norm(f)
    if ib1 <= 0 or fl == 0:
        return 0.0
    wf = f / fl
    hv = wf + np.asarray(w_o, dtype=np.float64)
    hl = np.linalg.norm(hv)
    if hl == 0:
        return ib1
    phi = (1.0 - float(hv @ wf) / hl) ** 5
    return ib1 * (1.0 - phi)


def local_frame(n, w_o) -> np.ndarray:
    """Rows (t1, t2, n) of the local frame (float64 [3, 3]); world -> local is ``frame @ v``."""
    n = np.asarray(n, dtype=np.float64)
    w_o = np.asarray(w_o, dtype=np.float64)
    t = w_o - (n @ w_o) * n
    tl = np.linalg.norm(t)
    if not tl > 1e-12:
        a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        t = a - (n @ a) * n
        tl = np.linalg.norm(t)
    t1 = t / tl
    return np.stack([t1, np.cross(n, t1), n])


def cosine_polygon_integral(poly) -> float:
    """int over the polygon (float64 [K, 3], any winding) of max(0, z)/pi dw: clip at z = 0, then
    (1/(2 pi)) |sum_e theta_e (normalize(v_i x v_j))_z|."""
    p = clip_polygon(np.asarray(poly, dtype=np.float64), np.array([0.0, 0.0, 1.0]))
    p = p[np.linalg.norm(p, axis=1) > 0]
    return abs(float(_edge_vectors(p)[2])) / (2.0 * math.pi)


def ltc_polygon_integral(polygon, n, w_o, s: float, N_hat=None, table: LtcTable | None = None) -> np.ndarray:
    """LTC approximation of (int_P f dw, int_P f (1 - h.w_i)^5 dw) = (s+2)/(2 pi) (IA1, IA2).

    Args:
        polygon: float64 [K, 3] vertices of a convex planar polygon relative to the shading point
            (either winding; the cos_l > 0 test is the caller's).
        n: float64 [3] unit (perturbed) normal; w_o: float64 [3] unit direction to the camera;
        s: shininess; N_hat: float64 [3] stored unit normal (clip by N_hat.w >= 0) or None.

    Returns:
        float64 [2]. (0, 0) when n.w_o <= 0 (f_spec = 0, shading.md §10).

    Steps: clip by N_hat and by n; rotate into (t1, t2, n); apply M^-1 of :func:`lookup`; clip at
    z = 0; I = cosine integral (edge formula); result = (E1, E5) I / horizon.
    """
    n = np.asarray(n, dtype=np.float64)
    w_o = np.asarray(w_o, dtype=np.float64)
    mu = float(n @ w_o)
    if not mu > 0:
        return np.zeros(2)
    p = np.asarray(polygon, dtype=np.float64).reshape(-1, 3)
    if N_hat is not None:
        p = clip_polygon(p, N_hat)
    p = clip_polygon(p, n)
    if p.shape[0] < 3:
        return np.zeros(2)
    lk = lookup(s, min(mu, 1.0), table)
    loc = p @ local_frame(n, w_o).T
    i = cosine_polygon_integral(loc @ lk.minv.T)
    return np.array([float(lk.e1) * i / float(lk.horizon), float(lk.e5) * i / float(lk.horizon)])


def disc_polygon_local(radius: float, k: int) -> np.ndarray:
    """Light-local XY vertices (float64 [k, 2]) of the regular k-gon with the disc's area pi r^2:
    vertex j at angle 2 pi j / k (vertex 0 on +x), counter-clockwise, circumradius
    R = r sqrt(2 pi / (k sin(2 pi / k)))."""
    k = int(k)
    big_r = float(radius) * math.sqrt(2.0 * math.pi / (k * math.sin(2.0 * math.pi / k)))
    a = 2.0 * math.pi * np.arange(k) / k
    return big_r * np.stack([np.cos(a), np.sin(a)], axis=1)
