"""The analytic estimator (spec/analytic.md, design: issue #12) as torch functions, CPU and CUDA.

Per (shading subsample, light) it replaces the Monte Carlo sums of :func:`relight.render.shading.pair_sums`
by integrals over the solid angle the light polygon subtends at x (chi' = chi without V):

    IA1 = int chi' (n.h)^s G' dw,  IA2 = int chi' phi (n.h)^s G' dw   (LTC, Heitz et al. 2016)
    IB1 = int chi' cos_i dw  (exact: Lambert's edge formula)
    IB3 = IB1 (1 - phi(w_F))  (w_F the direction of the clipped polygon's vector form factor)

returned in the slots of (A1, A2, B1, B3), so that :func:`relight.render.shading.combine_weights`
applies unchanged with the light weight L_e instead of (A/N) L_e. Shadows by the ratio estimator
(Heitz, Hill, McGuire 2018): in mixed pages the slots are scaled by R_s = sum chi V Ws / sum chi Ws
(A slots) and R_d = sum chi V Wd / sum chi Wd (B slots) over the stored samples
(:func:`ratio_factors`); lit pages use R = 1 without touching a sample, occluded pages are skipped.

**Polygons as segment lists.** A light is a convex polygon (a rect's 4 corners; a disc as the regular
K-gon of its area, :data:`DISC_POLYGON_VERTICES`), wound so that every edge's great-circle normal
v_i x v_j points into the polygon as seen from the emitting side. It is held as S segments
(start s, end e, unit great-circle normal g, k = |s x e|), all relative to x, in fixed-size tensors
(float32 [m, S] per component: structure of arrays). Clipping by a plane p.w >= 0 through x
(:func:`clip_segments`) shortens the segments that cross it (g unchanged, k scaled exactly by the
parameter of the cut), empties those below it, and appends one closing chord on the plane from the
exit to the entry point (g = p): S -> S + 1, no compaction, no data-dependent shapes. A segment's
angle is theta = atan2(k, s.e), accurate for tiny and large angles. The initial k comes from
v_i x v_j = (o_i x o_j) + (o_j - o_i) x (x - c_l) with per-light float64 constants o_i x o_j and
o_j - o_i: no cancellation, so distant small lights keep float32 accuracy in every edge term.

The vector form factor of the clipped polygon is F = sum theta g (twice the usual one);
IB1 = F.n / 2. For the LTC, the segments are mapped by Q = M^-1 R (R = the frame (t1, t2, n)):
Q s, Q e, and the great-circle normal by the cofactor matrix (Qa x Qb = cof(Q)(a x b)), then clipped
at z = 0 and integrated: I = (1/2pi) sum theta' g'_z.

**Two paths.** Most rows need no clipping (every vertex above N^, n and the LTC horizon):
:func:`plain_integrals` evaluates every row that way per vertex (no segment lists) and classifies
it; only the rows that do need clipping run :func:`polygon_integrals` with the three clips.
Rows where the light subtends less than :data:`FLOAT64_BELOW_ANGLE` are evaluated in float64
(float32 cancels in Lambert's sum for tiny angles). Both kernels are pure tensor functions of
fixed structure, so ``torch.compile`` fuses each into one loop (the renderer's ``compile``).

Tensor contract (all functions): float32 on the renderer's device (float64 where stated); ``m``
rows ((subsample, light) pairs of one light), ``S`` segments, ``V`` polygon vertices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

__all__ = [
    "DISC_POLYGON_VERTICES",
    "LightPolygon",
    "LtcTensors",
    "light_polygon",
    "analytic_sums",
    "ratio_factors",
    "plain_integrals",
    "polygon_integrals",
    "clip_segments",
    "polygon_segments",
]

#: K of the disc's polygon: a regular K-gon with the disc's area (relight.ltc.disc_polygon_local).
#: Its largest relative error in IB1 against the disc's exact integral is stated in spec/analytic.md
#: (measured by the ltc helper's validation set).
DISC_POLYGON_VERTICES = 32

Vec = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


@dataclass
class LightPolygon:
    """One light's polygon, relative to its centre c_l (camera-relative axes), float32 on the device.

    ``offsets``: [V, 3] vertices o_i = y_i - c_l (float64 then rounded), wound so that for a point
    on the emitting side every (o_i - x) x (o_{i+1} - x) points into the polygon;
    ``edges``: [V, 3] o_{i+1} - o_i; ``cross``: [V, 3] o_i x o_{i+1} (both from float64);
    ``extent``: max |o_i|; ``exact``: the same polygon in float64 (rows for which float32 is not
    accurate enough, :data:`FLOAT64_BELOW_ANGLE`), or None; ``near``: a disc's finer polygon
    (:data:`DISC_NEAR_VERTICES`, float64) for points close to its plane, or None."""

    offsets: torch.Tensor
    edges: torch.Tensor
    cross: torch.Tensor
    extent: float = 0.0
    exact: "LightPolygon | None" = None
    near: "LightPolygon | None" = None
    _rows: torch.Tensor | None = None

    @property
    def vertices(self) -> int:
        return int(self.offsets.shape[0])

    @property
    def rows(self) -> torch.Tensor:
        """[12, V] the polygon as contiguous rows for :func:`plain_integrals`: o_i (3 rows),
        o_{i+1} (3), o_{i+1} - o_i (3), o_i x o_{i+1} (3) -- one component per row, so that a
        compiled kernel reads each with unit stride."""
        if self._rows is None:
            self._rows = torch.cat([self.offsets.T, torch.roll(self.offsets, -1, 0).T, self.edges.T,
                                    self.cross.T]).contiguous()
        return self._rows


def light_polygon(shape: str, radius: float, width: float, height: float, transform: np.ndarray,
                  device: torch.device, disc_vertices: int = DISC_POLYGON_VERTICES,
                  dtype: torch.dtype = torch.float32) -> LightPolygon:
    """The light's polygon (spec/analytic.md): a RectLight's corners (+-w/2, +-h/2), a DiskLight's
    regular K-gon of area pi r^2 (circumradius r sqrt(2 pi / (K sin(2 pi / K)))), in light-local XY,
    mapped by the 3x3 block of ``transform`` (float64 [4, 4], column vectors) in float64, then
    rounded to ``dtype`` (float64 only for tests of the algorithm)."""
    from relight.ltc import disc_polygon_local

    if shape == "disk":
        local = disc_polygon_local(float(radius), int(disc_vertices))
    else:
        hw, hh = 0.5 * float(width), 0.5 * float(height)
        local = np.array([[hw, hh], [-hw, hh], [-hw, -hh], [hw, -hh]], dtype=np.float64)  # counter-clockwise
    M3 = np.asarray(transform, dtype=np.float64)[:3, :3]
    off = np.c_[local, np.zeros(len(local))] @ M3.T
    n_l = M3 @ np.array([0.0, 0.0, -1.0])
    nxt = np.roll(off, -1, axis=0)
    # the winding: the area vector (1/2) sum o_i x o_{i+1} points along -n_l, away from the emitting
    # side; then for x on that side each (o_i - x) x (o_{i+1} - x) is the inward normal of edge i's
    # great circle (the tests check this for mirroring transforms too)
    if float(np.cross(off, nxt).sum(0) @ n_l) > 0:
        off = off[::-1].copy()
        nxt = np.roll(off, -1, axis=0)
    extent = float(np.linalg.norm(off, axis=1).max())

    def make(dt: torch.dtype) -> LightPolygon:
        def t(a: np.ndarray) -> torch.Tensor:
            return torch.tensor(np.ascontiguousarray(a), dtype=dt, device=device)

        return LightPolygon(offsets=t(off), edges=t(nxt - off), cross=t(np.cross(off, nxt)), extent=extent)

    poly = make(dtype)
    poly.exact = poly if dtype == torch.float64 else make(torch.float64)
    if shape == "disk" and int(disc_vertices) < DISC_NEAR_VERTICES:
        fine = light_polygon(shape, radius, width, height, transform, device, DISC_NEAR_VERTICES, torch.float64)
        poly.near = fine.exact
    return poly


# ------------------------------------------------------------------------------- segment lists
@dataclass
class _Segments:
    """S segments of m polygons (structure of arrays, each [m, S]): start s, end e, unit great-circle
    normal g (0 for an empty segment), k = |s x e|."""

    s: Vec
    e: Vec
    g: Vec
    k: torch.Tensor


def _dot(a: Vec, b: Vec) -> torch.Tensor:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def polygon_segments(offsets: torch.Tensor, edges: torch.Tensor, cross: torch.Tensor, X: Vec) -> _Segments:
    """A light polygon's V edges relative to the points x: ``offsets``, ``edges``, ``cross`` as in
    :class:`LightPolygon` ([V, 3]); ``X`` = x - c_l (each component float32 [m, 1])."""
    o, E, C = offsets, edges, cross
    nxt = torch.roll(o, -1, 0)
    s = tuple(o[:, c][None, :] - X[c] for c in range(3))
    e = tuple(nxt[:, c][None, :] - X[c] for c in range(3))
    # (o_i - X) x (o_j - X) = o_i x o_j + (o_j - o_i) x X
    cx = C[:, 0][None] + (E[:, 1][None] * X[2] - E[:, 2][None] * X[1])
    cy = C[:, 1][None] + (E[:, 2][None] * X[0] - E[:, 0][None] * X[2])
    cz = C[:, 2][None] + (E[:, 0][None] * X[1] - E[:, 1][None] * X[0])
    k = torch.sqrt(cx * cx + cy * cy + cz * cz)
    inv = torch.where(k > 0, 1.0 / torch.where(k > 0, k, torch.ones_like(k)), torch.zeros_like(k))
    return _Segments(s, e, (cx * inv, cy * inv, cz * inv), k)


def clip_segments(seg: _Segments, ds: torch.Tensor, de: torch.Tensor, p: Vec) -> _Segments:
    """Clip a convex polygon's segments to the half-space p.w >= 0 (a plane through x).

    ``ds``, ``de``: [m, S] p.s and p.e of every segment; ``p``: the unit plane normal (each
    component [m, 1] or a 0-d tensor). Returns S + 1 segments: each segment's part with p.w >= 0
    (empty ones: s = e = 0, k = 0) and the closing chord on the plane, from the exit to the entry
    point, normal p (0 where the polygon does not cross the plane)."""
    above_s, above_e = ds >= 0, de >= 0
    cross = above_s != above_e
    # t = ds / (ds - de) in [0, 1] where the signs differ (ds - de != 0 there)
    den = torch.where(cross, ds - de, torch.ones_like(ds))
    t = torch.where(cross, ds / den, torch.zeros_like(ds))
    q = tuple(seg.s[c] + t * (seg.e[c] - seg.s[c]) for c in range(3))
    both = above_s & above_e
    keep = above_s | above_e
    zero = torch.zeros((), dtype=ds.dtype, device=ds.device)
    s2 = tuple(torch.where(above_s, seg.s[c], torch.where(above_e, q[c], zero)) for c in range(3))
    e2 = tuple(torch.where(above_e, seg.e[c], torch.where(above_s, q[c], zero)) for c in range(3))
    # s x e of a sub-segment is (t1 - t0) (s x e): k scales exactly, g is unchanged
    k2 = torch.where(both, seg.k, torch.where(above_s, t * seg.k, torch.where(above_e, (1.0 - t) * seg.k, zero)))
    g2 = tuple(torch.where(keep, seg.g[c], zero) for c in range(3))
    exit_ = above_s & ~above_e
    entry = ~above_s & above_e
    xa = tuple(torch.where(exit_, q[c], zero).sum(1, keepdim=True) for c in range(3))
    xb = tuple(torch.where(entry, q[c], zero).sum(1, keepdim=True) for c in range(3))
    ccx = xa[1] * xb[2] - xa[2] * xb[1]
    ccy = xa[2] * xb[0] - xa[0] * xb[2]
    ccz = xa[0] * xb[1] - xa[1] * xb[0]
    kc = torch.sqrt(ccx * ccx + ccy * ccy + ccz * ccz)
    m = ds.shape[0]
    pc = tuple(torch.broadcast_to(p[c], (m, 1)) for c in range(3))

    def cat(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return torch.cat([a, b], dim=1)

    return _Segments(tuple(cat(s2[c], xa[c]) for c in range(3)), tuple(cat(e2[c], xb[c]) for c in range(3)),
                     tuple(cat(g2[c], pc[c]) for c in range(3)), cat(k2, kc))


def _clip_plane(seg: _Segments, p: Vec) -> _Segments:
    """:func:`clip_segments` by the plane through x with unit normal ``p``."""
    return clip_segments(seg, _dot(p, seg.s), _dot(p, seg.e), p)


def _angles(seg: _Segments) -> torch.Tensor:
    """theta of every segment, [m, S]: atan2(|s x e|, s.e)."""
    return torch.atan2(seg.k, _dot(seg.s, seg.e))


def _transform(seg: _Segments, Q: tuple[Vec, Vec, Vec], P: tuple[Vec, Vec, Vec]) -> _Segments:
    """Segments mapped by the per-row 3x3 matrix Q (rows Q[r], each component [m, 1]); P = cof(Q)
    maps the great-circle normals (Qa x Qb = cof(Q)(a x b))."""
    s = tuple(_dot(Q[r], seg.s) for r in range(3))
    e = tuple(_dot(Q[r], seg.e) for r in range(3))
    gp = tuple(_dot(P[r], seg.g) for r in range(3))
    gl = torch.sqrt(gp[0] * gp[0] + gp[1] * gp[1] + gp[2] * gp[2])
    inv = torch.where(gl > 0, 1.0 / torch.where(gl > 0, gl, torch.ones_like(gl)), torch.zeros_like(gl))
    return _Segments(s, e, tuple(gp[c] * inv for c in range(3)), seg.k * gl)


# ------------------------------------------------------------------------------------- the table
@dataclass
class LtcTensors:
    """The LTC table (relight.ltc) on a device: ``grid`` float32 [n_alpha * n_mu, 6], channels
    (m00, m02, m20, m22, E1, E5) of relight.ltc.CHANNELS, and the axis parameters."""

    grid: torch.Tensor
    n_alpha: int
    n_mu: int
    alpha_min: float
    alpha_power: float
    _grid64: torch.Tensor | None = None

    @property
    def grid64(self) -> torch.Tensor:
        """``grid`` widened to float64 (for the float64 rows of :func:`analytic_sums`)."""
        if self._grid64 is None or self._grid64.device != self.grid.device:
            self._grid64 = self.grid.to(torch.float64)
        return self._grid64

    @classmethod
    def from_table(cls, table, device: torch.device) -> "LtcTensors":
        """From a :class:`relight.ltc.LtcTable` (None: the packaged one, relight.ltc.load_ltc_table)."""
        if table is None:
            from relight.ltc import load_ltc_table

            table = load_ltc_table()
        na, nm = int(table.alpha.size), int(table.mu.size)
        mi = table.minv
        det = mi[..., 0, 0] * mi[..., 2, 2] - mi[..., 0, 2] * mi[..., 2, 0]
        if not (det > 0).all():  # the cofactor mapping of the great-circle normals keeps orientation only then
            raise ValueError("LTC table: det(M^-1) <= 0 at some node; the table is not usable")
        data = np.stack([mi[..., 0, 0], mi[..., 0, 2], mi[..., 2, 0], mi[..., 2, 2], table.e1, table.e5],
                        axis=-1).reshape(na * nm, 6)
        return cls(torch.tensor(data, dtype=torch.float32, device=device), na, nm, float(table.alpha_min),
                   float(table.alpha_power))

    @property
    def axes(self) -> tuple[int, int, float, float]:
        return self.n_alpha, self.n_mu, self.alpha_min, self.alpha_power

    def lookup(self, s: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
        """:func:`ltc_lookup` with this table."""
        return ltc_lookup(self.grid, s, mu, *self.axes)


def ltc_lookup(grid: torch.Tensor, s: torch.Tensor, mu: torch.Tensor, n_alpha: int, n_mu: int, alpha_min: float,
               alpha_power: float) -> torch.Tensor:
    """Table lookup as relight.ltc.lookup: ``s`` [m, 1] or 0-d shininess, ``mu`` [m, 1] n.w_o;
    clamped to the grid. The four M^-1 channels (a, b, c, d) are interpolated bilinearly; they are
    relative to the mirror frame, so the local-frame M^-1 is
    [[a, 0, b], [0, 1, 0], [c, 0, d]] [[mu, 0, so], [0, 1, 0], [-so, 0, mu]], so = sqrt(1 - mu^2),
    mu clamped to [0, 1]. Returns float32 [m, 7]: the local-frame (m00, m02, m20, m22), E1, E5 and
    horizon = (1 + m00 / sqrt(m00^2 + m20^2)) / 2 (relight.ltc.horizon_mass)."""
    s = torch.broadcast_to(s, mu.shape)
    a = torch.sqrt(2.0 / (torch.clamp(s, min=0.0) + 2.0))
    ta = torch.clamp((a - alpha_min) / (1.0 - alpha_min), 0.0, 1.0) ** (1.0 / alpha_power)
    tm = torch.sqrt(torch.clamp(1.0 - mu, 0.0, 1.0))
    xa, xm = ta * (n_alpha - 1), tm * (n_mu - 1)
    i0 = torch.clamp(torch.floor(xa), 0, n_alpha - 2)
    j0 = torch.clamp(torch.floor(xm), 0, n_mu - 2)
    fa, fm = xa - i0, xm - j0
    b = (i0.long() * n_mu + j0.long()).squeeze(1)
    v = ((1 - fa) * (1 - fm) * grid[b] + fa * (1 - fm) * grid[b + n_mu] + (1 - fa) * fm * grid[b + 1]
         + fa * fm * grid[b + n_mu + 1])
    mc = torch.clamp(mu, 0.0, 1.0)
    so = torch.sqrt(1.0 - mc * mc)
    ra, rb, rc, rd = v[:, 0:1], v[:, 1:2], v[:, 2:3], v[:, 3:4]
    m00, m02 = ra * mc - rb * so, ra * so + rb * mc
    m20, m22 = rc * mc - rd * so, rc * so + rd * mc
    horizon = 0.5 * (1.0 + m00 * torch.rsqrt(m00 * m00 + m20 * m20))
    return torch.cat([m00, m02, m20, m22, v[:, 4:6], horizon], dim=1)


# ------------------------------------------------------------------------------ the four integrals
#: |w_o - (n.w_o) n| below which the frame's t1 is any perpendicular of n: at mu_o = 1 - 1e-6 the
#: tangent part is ~1.4e-3, still ~1e4 float32 ulps; below 1e-4 (mu_o > 1 - 5e-9, i.e. 1 in float32)
#: its direction is rounding noise, and the lobe there is rotation invariant to the table's accuracy.
FRAME_MIN_TANGENT = 1e-4

#: Rows where the light's extent seen from x (max |o_i| / |x - c_l|) is below this many radians are
#: integrated in float64 (:func:`analytic_sums`). In float32 the edge terms theta_e u_e of Lambert's
#: formula (each ~ the light's angular size delta) sum to a result ~delta^2, so rounding leaves a
#: relative error ~ a few 2^-24 / delta: measured 2.3e-3 of the peak for a disc of radius 1e-5
#: (delta ~ 1e-5); at delta = 0.05 it is below 1e-5, and a light seen that small covers few pixels
#: (the float64 rows are rare and cheap).
FLOAT64_BELOW_ANGLE = 0.05

#: ... and rows whose IB1 is below this fraction of half the light's angular perimeter sum theta:
#: Lambert's sum then cancels (a light at grazing elevation, a thin sliver left by the horizon),
#: and float32's error, a few 2^-24 sum theta, would exceed ~2.4e-4 of IB1 (measured: 3.6e-2 of IB1
#: on the conformance case analytic/grazing-light, a strip 1e-3 above the floor, before this rule).
FRAGILE_IB1 = 1e-3

#: A disc's K-gon departs from the circle by up to its sagitta R pi^2 / (2 K^2) (0.48 % of R at
#: K = 32). Seen from a point at height h above the disc's plane near its rim, that difference is
#: a fraction ~ sagitta / h of the local solid angle: measured 27 % of IB1 at h = 2e-4 on the
#: conformance case analytic/light-touching-parallel. Away from the rim the shape hardly matters
#: (the sliver between polygon and circle at horizontal distance d from the rim contributes
#: ~ sagitta h / d^2: 1.3e-3 at d = 0.05 R, h = 6.7e-4 R). So rows with n_l.(x - c_l) below
#: DISC_NEAR_HEIGHT times the disc's extent and within DISC_NEAR_BAND times it of the rim
#: (horizontally) use the regular DISC_NEAR_VERTICES-gon of equal area instead (float64; sagitta
#: 1.2e-6 R, ~0.6 % of IB1 at the case's h = 6.7e-4 R on the rim): a handful of rows in any scene.
DISC_NEAR_HEIGHT = 0.05
DISC_NEAR_BAND = 0.05
DISC_NEAR_VERTICES = 2048

#: Row classes of :func:`plain_integrals`.
ROW_ZERO, ROW_PLAIN, ROW_CLIP = 0, 1, 2


def _columns(xl: torch.Tensor, sub: torch.Tensor) -> tuple[Vec, Vec, Vec, Vec, torch.Tensor]:
    X = (xl[:, 0:1], xl[:, 1:2], xl[:, 2:3])
    n = (sub[:, 0:1], sub[:, 1:2], sub[:, 2:3])
    Nh = (sub[:, 3:4], sub[:, 4:5], sub[:, 5:6])
    wo = (sub[:, 6:7], sub[:, 7:8], sub[:, 8:9])
    return X, n, Nh, wo, sub[:, 9:10]


def _frame(n: Vec, wo: Vec, nwo: torch.Tensor) -> tuple[Vec, Vec]:
    """t1 = normalize(w_o - (n.w_o) n), t2 = n x t1 (relight.ltc.local_frame); where w_o is (nearly)
    n the lobe is rotation invariant and any perpendicular serves (x axis, or y where n is near x)."""
    tx, ty, tz = wo[0] - nwo * n[0], wo[1] - nwo * n[1], wo[2] - nwo * n[2]
    tl = torch.sqrt(tx * tx + ty * ty + tz * tz)
    use_y = torch.abs(n[0]) >= 0.9
    ax = torch.where(use_y, 0.0, 1.0)
    ay = torch.where(use_y, 1.0, 0.0)
    na = n[0] * ax + n[1] * ay
    small = tl <= FRAME_MIN_TANGENT
    tx = torch.where(small, ax - na * n[0], tx)
    ty = torch.where(small, ay - na * n[1], ty)
    tz = torch.where(small, -na * n[2], tz)
    inv = torch.rsqrt(tx * tx + ty * ty + tz * tz)
    t1 = (tx * inv, ty * inv, tz * inv)
    t2 = (n[1] * t1[2] - n[2] * t1[1], n[2] * t1[0] - n[0] * t1[2], n[0] * t1[1] - n[1] * t1[0])
    return t1, t2


def _ltc_maps(tab: torch.Tensor, n: Vec, wo: Vec, nwo: torch.Tensor) -> tuple[tuple, tuple]:
    """Rows of Q = M^-1 (t1, t2, n) and of its cofactor matrix P = cof(M^-1) (t1, t2, n) (the
    frame is a rotation, its own cofactor), M^-1 = [[a, 0, b], [0, 1, 0], [c, 0, d]]."""
    a, b, c, d = tab[:, 0:1], tab[:, 1:2], tab[:, 2:3], tab[:, 3:4]
    t1, t2 = _frame(n, wo, nwo)
    Q = (tuple(a * t1[i] + b * n[i] for i in range(3)), t2, tuple(c * t1[i] + d * n[i] for i in range(3)))
    adbc = a * d - b * c
    P = (tuple(d * t1[i] - c * n[i] for i in range(3)), tuple(adbc * t2[i] for i in range(3)),
         tuple(a * n[i] - b * t1[i] for i in range(3)))
    return Q, P


#: Floor of the segment lengths k and |P c| that divide (a segment with k = 0 has c = 0, so its term
#: is 0 whatever the floor; any floor below every nonzero float32 k serves).
_TINY = 1e-30


def _finish(F: Vec, n: Vec, wo: Vec, nwo: torch.Tensor, tab: torch.Tensor, cos_int: torch.Tensor,
            perimeter: torch.Tensor) -> torch.Tensor:
    """[m, 5] (E1 I / horizon, E5 I / horizon, IB1, IB3, sum theta) from F = sum theta g (twice the
    vector form factor of the clipped polygon), I the LTC cosine integral and the polygon's angular
    perimeter sum theta (the scale of IB1's float32 error, :data:`FRAGILE_IB1`)."""
    ib1 = torch.clamp(0.5 * _dot(F, n), min=0.0)
    # IB3 = IB1 (1 - phi(w_F)), phi = (1 - h_F.w_F)^5, h_F = normalize(w_F + w_o)
    fl = torch.sqrt(_dot(F, F))
    wf = tuple(F[c] / torch.where(fl > 0, fl, torch.ones_like(fl)) for c in range(3))
    h = (wf[0] + wo[0], wf[1] + wo[1], wf[2] + wo[2])
    hl = torch.sqrt(_dot(h, h))
    hw = torch.where(hl > 0, _dot(h, wf) / torch.where(hl > 0, hl, torch.ones_like(hl)), 1.0)
    om = 1.0 - hw
    om2 = om * om
    ib3 = ib1 * (1.0 - om2 * om2 * om)
    spec = torch.where(nwo > 0, torch.clamp(cos_int, min=0.0) * (1.0 / (2.0 * math.pi)) / tab[:, 6:7], 0.0)
    return torch.cat([tab[:, 4:5] * spec, tab[:, 5:6] * spec, ib1, ib3, perimeter], dim=1)  # f_spec = 0 where n.w_o <= 0


def plain_integrals(poly_rows: torch.Tensor, xl: torch.Tensor, sub: torch.Tensor, shininess: torch.Tensor,
                    grid: torch.Tensor, n_alpha: int, n_mu: int, alpha_min: float,
                    alpha_power: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every row's table values, class and integrals, computed without clipping by N^ and n.

    The class: :data:`ROW_ZERO` (x on the light's back side, or the whole polygon below N^ or n:
    every integral is 0), :data:`ROW_PLAIN` (every vertex on or above the planes N^.w = 0 and
    n.w = 0: the integrals here are final), :data:`ROW_CLIP` (the caller recomputes these with
    :func:`polygon_integrals`, clip=True).

    Unclipped, segment i runs from vertex v_i to v_{i+1}, so the work is per vertex: v = o - X,
    the accurate cross products c_i = o_i x o_{i+1} + (o_{i+1} - o_i) x X, theta_i =
    atan2(|c_i|, v_i.v_{i+1}); in LTC space the vertices Q v and the normals' images P c (so that
    |Q v_i x Q v_{i+1}| = |P c_i| exactly, no cancellation). The LTC horizon z = 0 is clipped here,
    branch-free, for every row (with a fitted M^-1 it cuts the light for a large share of the rows,
    ~40 % in the synthetic room): each edge keeps its part with z >= 0 (|Q s x Q e| scales by the
    cut's parameter, the normal is unchanged), and the chord from the exit to the entry point on
    z = 0 adds its angle (its normal is +z).

    Args:
        poly_rows: float32 [12, V] :attr:`LightPolygon.rows`; xl, sub, shininess: as for
            :func:`analytic_sums`; grid and the axes: :class:`LtcTensors`.

    Returns (out float32 [m, 5] as :func:`polygon_integrals` (0 for ROW_ZERO), tab [m, 7] of
    :func:`ltc_lookup`, cls int64 [m])."""
    X, n, Nh, wo, nwo = _columns(xl, sub)
    tab = ltc_lookup(grid, shininess, torch.clamp(nwo, max=1.0), n_alpha, n_mu, alpha_min, alpha_power)
    Q, P = _ltc_maps(tab, n, wo, nwo)
    r = poly_rows
    v = tuple(r[c][None, :] - X[c] for c in range(3))  # [m, V]: v_i
    vn = tuple(r[3 + c][None, :] - X[c] for c in range(3))  # v_{i+1}
    E = (r[6][None, :], r[7][None, :], r[8][None, :])
    dN, dn = _dot(Nh, v), _dot(n, v)
    qv = tuple(_dot(Q[i], v) for i in range(3))
    qn = tuple(_dot(Q[i], vn) for i in range(3))
    below = (dN < 0) | (dn < 0)
    none_up = (dN < 0).all(1) | (dn < 0).all(1) | ~(xl[:, 3] > 0)
    cls = torch.where(none_up, ROW_ZERO, torch.where(below.any(1), ROW_CLIP, ROW_PLAIN))
    cx = r[9][None, :] + (E[1] * X[2] - E[2] * X[1])
    cy = r[10][None, :] + (E[2] * X[0] - E[0] * X[2])
    cz = r[11][None, :] + (E[0] * X[1] - E[1] * X[0])
    k = torch.sqrt(cx * cx + cy * cy + cz * cz)
    theta = torch.atan2(k, _dot(v, vn))
    w = theta / torch.clamp(k, min=_TINY)  # theta / |c|
    F = ((w * cx).sum(1, keepdim=True), (w * cy).sum(1, keepdim=True), (w * cz).sum(1, keepdim=True))
    pc = tuple(P[i][0] * cx + P[i][1] * cy + P[i][2] * cz for i in range(3))
    kp = torch.sqrt(pc[0] * pc[0] + pc[1] * pc[1] + pc[2] * pc[2])
    # clip each edge (qv_i -> qn_i) at z = 0
    za, zb = qv[2], qn[2]
    up_a, up_b = za >= 0, zb >= 0
    crossing = up_a != up_b
    t = torch.where(crossing, za / torch.where(crossing, za - zb, 1.0), 0.0)
    q = tuple(qv[i] + t * (qn[i] - qv[i]) for i in range(3))
    s0 = tuple(torch.where(up_a, qv[i], q[i]) for i in range(3))
    e0 = tuple(torch.where(up_b, qn[i], q[i]) for i in range(3))
    part = torch.where(up_a & up_b, 1.0, torch.where(up_a, t, torch.where(up_b, 1.0 - t, 0.0)))
    edge = torch.atan2(kp * part, _dot(s0, e0)) * pc[2] / torch.clamp(kp, min=_TINY)
    xa = tuple(torch.where(up_a & ~up_b, q[i], 0.0).sum(1, keepdim=True) for i in range(3))  # exit point
    xb = tuple(torch.where(~up_a & up_b, q[i], 0.0).sum(1, keepdim=True) for i in range(3))  # entry point
    ch = (xa[1] * xb[2] - xa[2] * xb[1], xa[2] * xb[0] - xa[0] * xb[2], xa[0] * xb[1] - xa[1] * xb[0])
    chord = torch.atan2(torch.sqrt(_dot(ch, ch)), _dot(xa, xb))  # 0 where nothing crosses (xa = xb = 0)
    cos_int = edge.sum(1, keepdim=True) + chord
    out = _finish(F, n, wo, nwo, tab, cos_int, theta.sum(1, keepdim=True))
    return torch.where((cls == ROW_ZERO)[:, None], 0.0, out), tab, cls


def polygon_integrals(offsets: torch.Tensor, edges: torch.Tensor, cross: torch.Tensor, xl: torch.Tensor,
                      sub: torch.Tensor, tab: torch.Tensor, clip: bool) -> torch.Tensor:
    """(E1 I / horizon, E5 I / horizon, IB1, IB3, sum theta) for m rows of one light, float32
    [m, 5], on segment lists (any row; :func:`plain_integrals` is the faster form for rows that
    need no clipping). The last column is the clipped polygon's angular perimeter.

    ``offsets``, ``edges``, ``cross``: the :class:`LightPolygon` tensors; ``xl``, ``sub``: the
    LIGHT_COLUMNS and SUB_COLUMNS of the rows; ``tab``: their :func:`ltc_lookup` values; ``clip``:
    clip by N^, n and the LTC z = 0 plane. The caller scales the first two by 2 pi / (s + 2) and
    zeroes the rows on the light's back side. I = (1/2pi) int_{Q P} max(0, z) dw is the LTC's
    cosine integral; 0 where n.w_o <= 0."""
    X, n, Nh, wo, nwo = _columns(xl, sub)
    seg = polygon_segments(offsets, edges, cross, X)
    if clip:
        seg = _clip_plane(_clip_plane(seg, Nh), n)
    theta = _angles(seg)
    F = tuple((theta * seg.g[c]).sum(1, keepdim=True) for c in range(3))
    Q, P = _ltc_maps(tab, n, wo, nwo)
    lt = _transform(seg, Q, P)
    if clip:
        zero = torch.zeros((), dtype=xl.dtype, device=xl.device)
        one = torch.ones((), dtype=xl.dtype, device=xl.device)
        lt = clip_segments(lt, lt.s[2], lt.e[2], (zero, zero, one))
    cos_int = (_angles(lt) * lt.g[2]).sum(1, keepdim=True)
    return _finish(F, n, wo, nwo, tab, cos_int, theta.sum(1, keepdim=True))


def analytic_sums(poly: LightPolygon, xl: torch.Tensor, sub: torch.Tensor, shininess: torch.Tensor,
                  material_shininess: float, ltc: LtcTensors, kernels: tuple | None = None, pad: int = 1,
                  xl64: torch.Tensor | None = None) -> torch.Tensor:
    """(IA1, IA2, IB1, IB3) of one light for m subsamples, in the slots of pair_sums' (A1, A2, B1, B3).

    Args:
        poly: the light's polygon (:func:`light_polygon`).
        xl: float32 [m, 4] shading.LIGHT_COLUMNS (x - c_l and n_l.(x - c_l)).
        sub: float32 [m, 12] shading.SUB_COLUMNS (n, N^, w_o, n.w_o, ...).
        shininess: float32 0-d or [m, 1]: the s that shapes the lobe (Toksvig's s' with prefiltering).
        material_shininess: the material's s: the A slots are scaled so that combine_weights(s) is
            right, i.e. they hold E I / horizon * 2 pi / (s + 2) (= IA (s' + 2)/(s + 2)).
        ltc: the table on the device.
        kernels: (plain_integrals, polygon_integrals) replacements (compiled versions), or None.
        pad: row counts passed to the kernels are padded to a multiple of this (repeating a row;
            the padding is dropped): a compiled kernel specialises on sizes 0 and 1.
        xl64: float64 [m, 4] the same LIGHT_COLUMNS before rounding: rows where the light looks
            smaller than FLOAT64_BELOW_ANGLE, or whose IB1 is fragile (FRAGILE_IB1), are then
            evaluated again in float64 (the same kernels), else every row in float32.

    Returns:
        float32 [m, 4], all >= 0; 0 for rows on the light's back side (n_l.(x - c_l) <= 0).

    Every row is first evaluated without clipping (:func:`plain_integrals`, which also classifies
    it); the rows whose polygon crosses a clipping plane are then recomputed with clipping by N^,
    n and the LTC horizon (:func:`polygon_integrals`).
    """
    plain, general = kernels if kernels is not None else (plain_integrals, polygon_integrals)
    m = int(xl.shape[0])

    def padded(*ts: torch.Tensor) -> list[torch.Tensor]:
        k = int(ts[0].shape[0])
        extra = -k % pad
        out = [t if t.dim() == 0 or not extra else torch.cat([t, t[:1].expand(extra, *t.shape[1:])]) for t in ts]
        if kernels is not None:
            for t in out:
                for d in range(1, t.dim()):
                    torch._dynamo.mark_static(t, d)
        return out

    out, tab, cls = plain(poly.rows, *padded(xl, sub, shininess), ltc.grid, *ltc.axes)
    out, tab, cls = out[:m], tab[:m], cls[:m]
    sel = torch.nonzero(cls == ROW_CLIP).squeeze(1)
    k = int(sel.shape[0])
    if k:
        out[sel] = general(poly.offsets, poly.edges, poly.cross, *padded(xl[sel], sub[sel], tab[sel]), True)[:k]
    if xl64 is not None and poly.exact is not None and xl.dtype != torch.float64:
        dist = torch.linalg.vector_norm(xl64[:, 0:3], dim=1)
        fragile = (2.0 * out[:, 2] < FRAGILE_IB1 * out[:, 4]) & (cls != ROW_ZERO)
        precise = (poly.extent < FLOAT64_BELOW_ANGLE * dist) | fragile
        near = None
        if poly.near is not None:
            rho = torch.sqrt(torch.clamp(dist * dist - xl64[:, 3] * xl64[:, 3], min=0.0))  # from the disc's axis
            near = ((xl64[:, 3] < DISC_NEAR_HEIGHT * poly.extent) & (cls != ROW_ZERO)
                    & (torch.abs(rho - poly.extent) < DISC_NEAR_BAND * poly.extent))
            precise = precise & ~near
        for mask, ex in ((precise, poly.exact), (near, poly.near)):
            if mask is None:
                continue
            rows = torch.nonzero(mask).squeeze(1)
            k64 = int(rows.shape[0])
            if not k64:
                continue
            sh = shininess if shininess.dim() == 0 else shininess[rows]
            x64, s64 = xl64[rows], sub[rows].double()
            o64, tab64, cls64 = plain(ex.rows, *padded(x64, s64, sh.double()), ltc.grid64, *ltc.axes)
            o64, tab64, cls64 = o64[:k64], tab64[:k64], cls64[:k64]
            clip = torch.nonzero(cls64 == ROW_CLIP).squeeze(1)
            kc = int(clip.shape[0])
            if kc:
                o64[clip] = general(ex.offsets, ex.edges, ex.cross, *padded(x64[clip], s64[clip], tab64[clip]), True)[:kc]
            out[rows] = o64.to(out.dtype)
    out = out[:, :4]
    out[:, 0:2] *= 2.0 * math.pi / (float(material_shininess) + 2.0)
    return out


def ratio_factors(ratio: torch.Tensor, num_samples: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(R_s, R_d), each float32 [m, 1], from the sums of shading.pair_sums_ratio [m, 5]
    (A1 with V, A1, B1 with V, B1, visible samples): R = with V / without V, or the plain visible
    fraction (visible samples / N_l) where the denominator is 0."""
    frac = ratio[:, 4:5] / float(num_samples)
    a_ok, b_ok = ratio[:, 1:2] > 0, ratio[:, 3:4] > 0
    rs = torch.where(a_ok, ratio[:, 0:1] / torch.where(a_ok, ratio[:, 1:2], torch.ones_like(frac)), frac)
    rd = torch.where(b_ok, ratio[:, 2:3] / torch.where(b_ok, ratio[:, 3:4], torch.ones_like(frac)), frac)
    return rs, rd
