"""The analytic estimator, prefiltered normal maps and shading cells of spec/analytic.md, evaluated
literally in float64: the conformance oracle's side of spec 1.2.

Written from the specification text alone; no runtime and no LTC table is imported. Section
numbers (§n) refer to spec/analytic.md, (shading §n) to spec/shading.md. The 1.0 parts (inputs,
looks, maps, the BRDF, the Monte Carlo estimator) come from :mod:`.oracle`.

The four integrals of §3 are the *exact definition* a runtime approximates:

- IB1 of a rect light in closed form (§3.2): the light's rectangle clipped by the planes
  N^.w = 0 and n.w = 0 through x, then Lambert's polygon formula;
- IA1, IA2, IB3 (and IB1 of a disc light, which is not a polygon) by nested adaptive
  Gauss-Kronrod (7, 15) quadrature over the solid angle the clipped light subtends at x
  (:func:`integrals`). The solid angle is parametrised by polar coordinates (psi, theta) around a
  direction c inside it: psi is the angle of a ray in the light's plane from c's image, theta the
  angle from c along the great circle that ray traces, so dw = |d phi/d psi| sin(theta) d theta
  d psi. c is the mirror direction of w_o about n when that lies inside the light (the specular
  lobe is then centred at theta = 0, however sharp), else an interior point. In direction space
  the integrands are bounded and smooth apart from G''s kinks, so a light 1e-4 from the surface
  needs no special care; the vertices of the clipped light are break points in psi.

The quadrature meets :data:`QUAD_RTOL` (relative, per integral, with the absolute floor
:data:`QUAD_ATOL`); :func:`integrals` raises RuntimeError rather than return an unconverged value.
It is vectorised over all (shading point, light) pairs of an image; everything else (the ratio
estimator, the mip pyramid, footprints, Toksvig, shading cells) is one representative subsample at
a time, like :mod:`.oracle`.

``dtype=np.float32`` evaluates every step in float32 except the four integrals, which are the
exact definition and are computed in float64 from the float32 inputs: the suite builder measures
with it how far float32 arithmetic moves the ratio estimator, the pyramid and the resolve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from . import oracle as O
from relight.model import PAGE_LIT, Light

__all__ = [
    "QUAD_RTOL",
    "QUAD_ATOL",
    "ESTIMATORS",
    "LightShape",
    "light_shape",
    "lambert_polygon",
    "clipped_polygon",
    "integrals",
    "ratio",
    "mip_pyramid",
    "uv_footprint",
    "mip_level",
    "tex_trilinear",
    "toksvig",
    "prefiltered_normal",
    "shading_cells",
    "check_shading_rate",
    "direct_image",
]

#: §3.3: what the oracle's quadrature guarantees for each of IA1, IA2, IB1, IB3 (relative). The
#: issue asks for 1e-7; the error estimate |K15 - G7| the integrator stops on overestimates the
#: error of the Kronrod sum by orders of magnitude on smooth integrands, and the tests check the
#: rect IB1 against the closed form to 1e-9.
QUAD_RTOL = 1e-8
#: Absolute floor of the quadrature, relative to each integral's natural scale (2 pi/(s+2) for
#: IA1, IA2 -- the integral of the full lobe is about that --, 1 for IB1, IB3): below it an
#: integral is negligible for any image (the suite's metric resolves 1e-6 of the peak at best).
QUAD_ATOL = 1e-13
#: The estimators a runtime request may name (§1).
ESTIMATORS = ("mc", "analytic")
#: Inner (theta) integrals are computed this much tighter than the outer (psi) integral they feed.
_INNER_FACTOR = 0.1
#: Panels are bisected at most this many times (2^-48 of the domain) before the integrator gives up.
_MAX_ROUNDS = 48
#: At most this many panels open at once in one call (bounds memory; a well-posed integral needs far fewer).
_MAX_PANELS = 200_000
#: Pairs integrated together (bounds the memory of the vectorised quadrature: ~50 MB).
_PAIR_BATCH = 24
#: Uniform initial psi panels (vertex break points are added): a lobe cannot hide between nodes.
_PSI_PANELS = 8
#: Points on a disc light's circle used to find an interior point of the clipped disc.
_DISC_RING = 512

# Gauss-Kronrod (7, 15): nodes on [-1, 1] ascending, Kronrod weights, and the Gauss weights on the
# odd-indexed nodes (the 7-point Gauss rule is embedded).
_XGK = (0.991455371120812639206854697526329, 0.949107912342758524526189684047851,
        0.864864423359769072789712788640926, 0.741531185599394439863864773280788,
        0.586087235467691130294144845693013, 0.405845151377397166906606412076961,
        0.207784955007898467600689403773245, 0.0)
_WGK = (0.022935322010529224963732008058970, 0.063092092629978553290700663189204,
        0.104790010322250183839876322541518, 0.140653259715525918745189590510238,
        0.169004726639267902826583426598550, 0.190350578064785409913256402421014,
        0.204432940075298892414161999234649, 0.209482141084727828012999174891714)
_WG = (0.129484966168869693270611432679082, 0.279705391489276667901467771423780,
       0.381830050505118944950369775488975, 0.417959183673469387755102040816327)
_X = np.array([-v for v in _XGK[:7]] + [0.0] + list(_XGK[6::-1]))
_WK = np.array(list(_WGK[:7]) + [_WGK[7]] + list(_WGK[6::-1]))
_WGAUSS = np.zeros(15)
_WGAUSS[[1, 3, 5, 7, 9, 11, 13]] = [_WG[0], _WG[1], _WG[2], _WG[3], _WG[2], _WG[1], _WG[0]]


# ----------------------------------------------------------------------------------------------
# The light's emitting area (§3.1)


@dataclass
class LightShape:
    """Light l's emitting area, camera-relative, float64: ``centre`` [3] = M (0,0,0,1) - c,
    orthonormal in-plane axes ``e1``, ``e2`` [3] (the images of local +X, +Y), emitting direction
    ``n_l`` [3] (shading §9). Rect: ``half`` = (width s_l / 2, height s_l / 2); disc: ``radius``
    = radius s_l. A point of the light's plane is y = centre + a e1 + b e2."""

    kind: str
    centre: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    n_l: np.ndarray
    half: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.0

    def corners(self) -> np.ndarray:
        """Rect: the 4 corners [4, 3], counter-clockwise in (a, b)."""
        hw, hh = self.half
        return np.array([self.centre + a * hw * self.e1 + b * hh * self.e2
                         for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def light_shape(light: Light, c: np.ndarray) -> LightShape:
    """§3.1 from the light's transform M (column form), uniform scale s_l = |det M_3|^(1/3)."""
    M = np.asarray(light.transform, dtype=np.float64)
    M3 = M[:3, :3]
    s_l = abs(float(np.cbrt(np.linalg.det(M3))))
    e1 = M3[:, 0] / np.linalg.norm(M3[:, 0])
    e2 = M3[:, 1] / np.linalg.norm(M3[:, 1])
    e = M3 @ np.array([0.0, 0.0, -1.0])
    centre = M[:3, 3] - np.asarray(c, dtype=np.float64)
    if light.shape == "disk":
        return LightShape("disk", centre, e1, e2, e / np.linalg.norm(e), radius=float(light.radius) * s_l)
    return LightShape("rect", centre, e1, e2, e / np.linalg.norm(e),
                      half=(float(light.width) * s_l / 2, float(light.height) * s_l / 2))


# ----------------------------------------------------------------------------------------------
# IB1 of a polygon in closed form (§3.2)


def clipped_polygon(poly: np.ndarray, x: np.ndarray, normals: list[np.ndarray]) -> np.ndarray:
    """The planar polygon ``poly`` [k, 3] (camera-relative vertices, in order) clipped to the
    half-spaces m.(y - x) >= 0 for each m of ``normals`` (Sutherland-Hodgman); returns the
    vertices relative to x, [k', 3] (k' may be 0)."""
    v = [np.asarray(p, dtype=np.float64) - x for p in poly]
    for m in normals:
        out = []
        for i in range(len(v)):
            a, b = v[i], v[(i + 1) % len(v)]
            da, db = float(m @ a), float(m @ b)
            if da >= 0:
                out.append(a)
            if (da >= 0) != (db >= 0):
                out.append(a + (b - a) * (da / (da - db)))
        v = out
        if not v:
            break
    return np.array(v, dtype=np.float64).reshape(-1, 3)


def lambert_polygon(v: np.ndarray, n: np.ndarray) -> float:
    """int over the solid angle of polygon ``v`` [k, 3] (vertices relative to the shading point,
    in order, all with n.v >= 0) of n.w dw = (1/2) |sum_edges theta_e (u_e . n)|, theta_e the angle
    between the edge's end directions (atan2 of sine and cosine: exact for tiny angles) and u_e the
    unit normal of the plane through x and the edge."""
    if len(v) < 3:
        return 0.0
    w = v / np.linalg.norm(v, axis=1, keepdims=True)
    total = 0.0
    for i in range(len(w)):
        a, b = w[i], w[(i + 1) % len(w)]
        cr = np.cross(a, b)
        sn = float(np.linalg.norm(cr))
        if sn == 0.0:
            continue
        total += math.atan2(sn, float(a @ b)) * float(cr @ n) / sn
    return abs(total) / 2


# ----------------------------------------------------------------------------------------------
# The clipped light in its plane: half-planes, vertices, an interior point


@dataclass
class _Region:
    """The light clipped by N^.(y-x) >= 0 and n.(y-x) >= 0, in the light's plane coordinates (a, b):
    half-planes alpha.(a, b) + beta >= 0 [J, 3], a disc radius (inf for a rect), the exact vertices
    [V, 2] (where two boundary pieces meet: the psi break points) and an interior point [2]."""

    halfplanes: np.ndarray
    radius: float
    vertices: np.ndarray
    interior: np.ndarray
    size: float


def _inside(P: np.ndarray, hp: np.ndarray, radius: float, tol: float) -> np.ndarray:
    """[k] bool: the points P [k, 2] satisfy every half-plane and lie in the disc (to ``tol``)."""
    g = P @ hp[:, :2].T + hp[:, 2]
    ok = (g >= -tol).all(axis=1)
    if math.isfinite(radius):
        ok &= np.hypot(P[:, 0], P[:, 1]) <= radius + tol
    return ok


def _convex_centroid(P: np.ndarray) -> tuple[np.ndarray, float]:
    """(area centroid, area) of the convex hull of points P [k, 2] that lie on a convex curve."""
    m = P.mean(axis=0)
    order = np.argsort(np.arctan2(P[:, 1] - m[1], P[:, 0] - m[0]))
    Q = P[order]
    R = np.roll(Q, -1, axis=0)
    cr = Q[:, 0] * R[:, 1] - Q[:, 1] * R[:, 0]
    area = cr.sum() / 2
    if not area > 0:
        return m, 0.0
    return ((Q + R) * cr[:, None]).sum(axis=0) / (6 * area), float(area)


def _region(shape: LightShape, x: np.ndarray, planes: list[np.ndarray]) -> _Region | None:
    """The clipped light of §3.1 as seen from x, or None when it is empty (measure 0)."""
    d = shape.centre - x
    clips = [np.array([m @ shape.e1, m @ shape.e2, m @ d]) for m in planes]
    if shape.kind == "rect":
        hw, hh = shape.half
        edges = [np.array([1.0, 0.0, hw]), np.array([-1.0, 0.0, hw]), np.array([0.0, 1.0, hh]), np.array([0.0, -1.0, hh])]
        size, radius = math.hypot(hw, hh), math.inf
    else:
        edges = []
        size, radius = shape.radius, shape.radius
    lines = []
    for c in clips:
        if math.hypot(c[0], c[1]) <= 1e-300 * max(1.0, abs(c[2])):
            if c[2] < 0:
                return None  # the plane is parallel to the light's and the light is behind it
            continue  # the whole plane is on the kept side
        lines.append(c)
    hp = np.array(edges + lines, dtype=np.float64).reshape(-1, 3)
    tol = 1e-12 * (size + float(np.linalg.norm(d)))
    cand = []
    for i in range(len(hp)):
        for j in range(i + 1, len(hp)):
            A = np.array([hp[i, :2], hp[j, :2]])
            det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
            if det != 0:
                cand.append(np.linalg.solve(A, -np.array([hp[i, 2], hp[j, 2]])))
    if math.isfinite(radius):
        for c in lines:
            nn = c[:2] / math.hypot(c[0], c[1])
            off = -c[2] / math.hypot(c[0], c[1])  # the line is nn.P = off
            if abs(off) < radius:
                half = math.sqrt(radius * radius - off * off)
                tdir = np.array([-nn[1], nn[0]])
                cand += [off * nn + half * tdir, off * nn - half * tdir]
    cand_a = np.array(cand, dtype=np.float64).reshape(-1, 2)
    vertices = cand_a[_inside(cand_a, hp, radius, tol)] if len(cand_a) else cand_a
    pts = vertices
    if math.isfinite(radius):
        ang = 2 * np.pi * (np.arange(_DISC_RING) + 0.5) / _DISC_RING
        ring = radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        pts = np.concatenate([vertices, ring[_inside(ring, hp, radius, 0.0)]])
    if len(pts) < 3:
        return None
    centre, area = _convex_centroid(pts)
    if not area > 1e-24 * size * size:
        return None
    return _Region(hp, radius, vertices, centre, size)


# ----------------------------------------------------------------------------------------------
# Vectorised adaptive Gauss-Kronrod quadrature


def _adaptive(f, owner: np.ndarray, lo: np.ndarray, hi: np.ndarray, n_owners: int, rtol: float,
              atol: np.ndarray) -> np.ndarray:
    """For each owner o, the integral of the vector function f over the union of its panels
    [lo_k, hi_k] (owner_k = o); f(owner [m], t [m]) -> [m, C]. Returns [n_owners, C].

    Global adaptive Gauss-Kronrod (7, 15): each round evaluates every open panel with the 15-point
    Kronrod rule and the embedded 7-point Gauss rule and takes |K - G| as its error (per component,
    in units of tol_o = max(rtol |I_o|, atol_o)). An owner whose summed error is within 1 is done;
    otherwise its panels are closed smallest error first while their sum stays within half of the
    owner's remaining budget, and the others are bisected. (Closing by a fixed share of the width
    instead would chase the rounding noise of inner integrals at a narrow peak forever.)"""
    atol = np.asarray(atol, dtype=np.float64)
    done = None
    done_err = None
    for _ in range(_MAX_ROUNDS):
        half = (hi - lo) / 2
        mid = (hi + lo) / 2
        t = mid[:, None] + half[:, None] * _X
        v = f(np.repeat(owner, 15), t.ravel())
        C = v.shape[1]
        v = v.reshape(len(owner), 15, C)
        # plain element-wise products and numpy's own summation (no BLAS: the same bits on every machine)
        K = half[:, None] * (v * _WK[None, :, None]).sum(axis=1)
        G = half[:, None] * (v * _WGAUSS[None, :, None]).sum(axis=1)
        if not np.isfinite(K).all():
            raise RuntimeError("adaptive quadrature: the integrand is not finite")
        err = np.abs(K - G)
        if done is None:
            done = np.zeros((n_owners, C))
            done_err = np.zeros((n_owners, C))
        est = done.copy()
        est_err = done_err.copy()
        np.add.at(est, owner, K)
        np.add.at(est_err, owner, err)
        tol = np.maximum(rtol * np.abs(est), atol)
        owner_ok = (est_err <= tol).all(axis=1)
        budget = np.clip(((tol - done_err) / tol).min(axis=1), 0.0, 1.0)  # what the closed panels left
        e = (err / tol[owner]).max(axis=1)
        order = np.lexsort((e, owner))  # by owner, then smallest error first
        cum = np.cumsum(e[order])
        first = np.searchsorted(owner[order], owner[order], side="left")
        before = np.concatenate([[0.0], cum])[first]
        close = np.empty(len(owner), dtype=bool)
        close[order] = (cum - before) <= 0.5 * budget[owner[order]]
        close |= owner_ok[owner]
        np.add.at(done, owner[close], K[close])
        np.add.at(done_err, owner[close], err[close])
        keep = ~close
        if not keep.any():
            return done
        if keep.sum() > _MAX_PANELS:
            break
        owner, lo, hi, mid = owner[keep], lo[keep], hi[keep], mid[keep]
        owner = np.concatenate([owner, owner])
        lo, hi = np.concatenate([lo, mid]), np.concatenate([mid, hi])
    raise RuntimeError(f"adaptive quadrature did not converge ({len(owner)} panels open, at most {_MAX_ROUNDS} "
                       f"bisections and {_MAX_PANELS} open panels)")


# ----------------------------------------------------------------------------------------------
# The four integrals of §3 (IA1, IA2, IB1, IB3) over the clipped light


@dataclass
class _Pairs:
    """Stacked per-pair data for the vectorised integrands (all float64)."""

    n: np.ndarray  # [P, 3] perturbed normal
    N: np.ndarray  # [P, 3] stored unit normal N^
    wo: np.ndarray  # [P, 3]
    nwo: np.ndarray  # [P]
    s: np.ndarray  # [P] shininess in D
    n_l: np.ndarray  # [P, 3]
    x: np.ndarray  # [P, 3]
    centre: np.ndarray  # [P, 3] light centre
    e1: np.ndarray  # [P, 3]
    e2: np.ndarray  # [P, 3]
    hp: np.ndarray  # [P, J, 3] half-planes (padded with 0 a + 0 b + 1 >= 0)
    radius: np.ndarray  # [P] (inf for rects)
    pc: np.ndarray  # [P, 2] polar centre in the light's plane
    c: np.ndarray  # [P, 3] unit direction from x to the polar centre


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of [m, 3] arrays (component by component: much faster than sum(1))."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _integrand(p: _Pairs, pair: np.ndarray, c: np.ndarray, t: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """[m, 4] (Ws, phi Ws, cos_i, (1 - phi) cos_i) * sin(theta) at w = cos(theta) c + sin(theta) t,
    with Ws = (n.h)^s G' (the specular integrand of §3 without the light's 1/d^2 cos_l, which the
    solid angle measure absorbs); 0 outside chi' (cos_i > 0, N^.w > 0, cos_l > 0)."""
    st, ct = np.sin(theta), np.cos(theta)
    w = ct[:, None] * c + st[:, None] * t
    n, wo, nwo, s = p.n[pair], p.wo[pair], p.nwo[pair], p.s[pair]
    cos_i = _dot(n, w)
    ok = (cos_i > 0) & (_dot(p.N[pair], w) > 0) & (_dot(p.n_l[pair], w) < 0)
    hv = w + wo
    hl = np.sqrt(_dot(hv, hv))
    ok &= hl > 0
    inv_hl = 1 / np.where(ok, hl, 1.0)
    nh = (cos_i + nwo) * inv_hl  # n.h = (n.w + n.w_o) / |w + w_o|
    hw = 0.5 * hl  # h.w = w_o.h = |w + w_o| / 2 (h bisects the unit vectors w and w_o)
    om = 1 - hw
    phi = om * om * om * om * om
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        D = np.where(nh > 0, np.exp(s * np.log(np.where(nh > 0, nh, 1.0))), 0.0)
        pos = nwo > 0
        inv = np.where(pos, 1 / np.where(pos, nwo, 1.0), 0.0)
        g = np.minimum(np.minimum(0.25 * inv, nh * inv_hl), nh * cos_i * inv_hl * inv)
        g = np.where(pos, g, 0.0)
    ws = np.where(ok, D * g * st, 0.0)
    cs = np.where(ok, cos_i * st, 0.0)
    out = np.empty((len(theta), 4))
    out[:, 0] = ws
    out[:, 1] = ws * phi
    out[:, 2] = cs
    out[:, 3] = cs * (1 - phi)
    return out


def _ray_setup(p: _Pairs, pair: np.ndarray, psi: np.ndarray):
    """For rays in the light's plane from the polar centre at angle psi: the unit tangent t [m, 3] at
    c of the great circle they trace, |d phi / d psi| [m] and the exit angle theta_hi [m]."""
    cs, sn = np.cos(psi), np.sin(psi)
    e1, e2, c = p.e1[pair], p.e2[pair], p.c[pair]
    u = cs[:, None] * e1 + sn[:, None] * e2
    du = -sn[:, None] * e1 + cs[:, None] * e2
    q = u - (u * c).sum(1)[:, None] * c
    dq = du - (du * c).sum(1)[:, None] * c
    qq = (q * q).sum(1)
    t = q / np.sqrt(qq)[:, None]
    jac = np.abs((np.cross(q, dq) * c).sum(1)) / qq
    # exit distance along (cs, sn) from pc: every half-plane and the disc
    pc = p.pc[pair]
    hp = p.hp[pair]  # [m, J, 3]
    g0 = (hp[:, :, 0] * pc[:, 0:1] + hp[:, :, 1] * pc[:, 1:2]) + hp[:, :, 2]
    rate = hp[:, :, 0] * cs[:, None] + hp[:, :, 1] * sn[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(rate < 0, g0 / np.where(rate < 0, -rate, 1.0), np.inf).min(axis=1)
    R = p.radius[pair]
    disc = np.isfinite(R)
    b = pc[:, 0] * cs + pc[:, 1] * sn
    cc = (pc * pc).sum(1) - np.where(disc, R, 0.0) ** 2
    lam_d = -b + np.sqrt(np.maximum(b * b - cc, 0.0))
    lam = np.where(disc, np.minimum(lam, lam_d), lam)
    a2 = pc + lam[:, None] * np.stack([cs, sn], axis=1)
    wq = p.centre[pair] + a2[:, 0:1] * e1 + a2[:, 1:2] * e2 - p.x[pair]
    theta_hi = np.arctan2(np.linalg.norm(np.cross(c, wq), axis=1), (c * wq).sum(1))
    return t, jac, theta_hi


def _integrate_pairs(p: _Pairs, breaks: list[np.ndarray]) -> np.ndarray:
    """[P, 4] = (IA1, IA2, IB1, IB3) for stacked pairs; ``breaks[k]`` are pair k's psi break points."""
    P = len(p.s)
    owner, lo, hi = [], [], []
    for k in range(P):
        b0 = np.sort(np.mod(breaks[k], 2 * np.pi)) if len(breaks[k]) else np.zeros(0)
        uni = 2 * np.pi * np.arange(_PSI_PANELS) / _PSI_PANELS
        edges = np.unique(np.concatenate([b0, uni]))
        edges = np.concatenate([edges, [edges[0] + 2 * np.pi]])
        w = np.diff(edges)
        keep = w > 1e-12
        owner += [k] * int(keep.sum())
        lo += list(edges[:-1][keep])
        hi += list(edges[1:][keep])
    scale = np.stack([2 * np.pi / (p.s + 2), 2 * np.pi / (p.s + 2), np.ones(P), np.ones(P)], axis=1)
    atol = QUAD_ATOL * scale

    def outer(pair: np.ndarray, psi: np.ndarray) -> np.ndarray:
        t, jac, theta_hi = _ray_setup(p, pair, psi)
        m = len(psi)
        c = p.c[pair]

        def inner(node: np.ndarray, theta: np.ndarray) -> np.ndarray:
            return _integrand(p, pair[node], c[node], t[node], theta)

        inner_atol = atol[pair] * _INNER_FACTOR / (2 * np.pi * np.maximum(jac, 1e-300))[:, None]
        val = _adaptive(inner, np.arange(m), np.zeros(m), theta_hi, m, QUAD_RTOL * _INNER_FACTOR, inner_atol)
        return jac[:, None] * val

    return _adaptive(outer, np.array(owner), np.array(lo), np.array(hi), P, QUAD_RTOL, atol)


@dataclass
class _Point:
    """One shading point against one light: what :func:`integrals` needs (float64)."""

    x: np.ndarray
    n: np.ndarray
    N: np.ndarray
    s: float


def _prepare(pt: _Point, shape: LightShape):
    """(region, polar centre [2], break points psi) of one pair, or None when every integral is 0."""
    x = pt.x
    if not float(shape.n_l @ (x - shape.centre)) > 0:
        return None  # §3.1: x is not on the emitting side of the one-sided light (cos_l <= 0 everywhere)
    reg = _region(shape, x, [pt.N, pt.n])
    if reg is None:
        return None
    wo = -x / np.linalg.norm(x)
    nwo = float(pt.n @ wo)
    pc = reg.interior
    extra = []
    if nwo > 0:
        r = 2 * nwo * pt.n - wo  # the mirror direction: the lobe's peak
        down = -float(shape.n_l @ r)
        if down > 0:
            y = x + r * (float(shape.n_l @ (x - shape.centre)) / down)
            pr = np.array([(y - shape.centre) @ shape.e1, (y - shape.centre) @ shape.e2])
            margin = 1e-3 * reg.size
            g = reg.halfplanes[:, :2] @ pr + reg.halfplanes[:, 2]
            inside = (g > margin * np.hypot(reg.halfplanes[:, 0], reg.halfplanes[:, 1])).all()
            if math.isfinite(reg.radius):
                inside &= math.hypot(pr[0], pr[1]) < reg.radius - margin
            if inside:
                pc = pr
            else:
                extra.append(pr)
    pts = [v for v in reg.vertices] + extra
    breaks = np.array([math.atan2(v[1] - pc[1], v[0] - pc[0]) for v in pts if np.hypot(*(v - pc)) > 0])
    return reg, pc, breaks


def integrals(points: list[_Point] | list[tuple[np.ndarray, np.ndarray, np.ndarray, float]],
              shapes: list[LightShape], closed_form: bool = True) -> np.ndarray:
    """§3: (IA1, IA2, IB1, IB3) [P, 4] float64 for pairs (points[k], shapes[k]).

    A point is (x, n, N^, s): camera-relative position, perturbed unit normal, stored unit normal,
    the shininess in D (s' under prefiltering). IA1, IA2, IB3 and a disc's IB1 by quadrature to
    QUAD_RTOL; a rect's IB1 in closed form (:func:`lambert_polygon`), or by the same quadrature with
    ``closed_form=False`` (the tests compare the two)."""
    pts = [pt if isinstance(pt, _Point) else _Point(*(np.asarray(v, dtype=np.float64) for v in pt[:3]), float(pt[3]))
           for pt in points]
    for pt in pts:
        if not (np.isfinite(pt.x).all() and pt.x.any() and np.isfinite(pt.n).all() and np.isfinite(pt.N).all()):
            raise ValueError(f"integrals need a finite shading point x != 0 (w_o = normalize(-x)) and finite normals, "
                             f"got x = {pt.x}")
    out = np.zeros((len(pts), 4))
    todo = []
    for k, (pt, shape) in enumerate(zip(pts, shapes)):
        prep = _prepare(pt, shape)
        if prep is not None:
            todo.append((k, pt, shape) + prep)
    for start in range(0, len(todo), _PAIR_BATCH):
        chunk = todo[start:start + _PAIR_BATCH]
        J = max(1, max(len(r.halfplanes) for _, _, _, r, _, _ in chunk))
        hp = np.zeros((len(chunk), J, 3))
        hp[:, :, 2] = 1.0
        for i, (_, _, _, r, _, _) in enumerate(chunk):
            hp[i, :len(r.halfplanes)] = r.halfplanes
        pcs = np.array([pc for *_, pc, _ in chunk])
        X = np.array([pt.x for _, pt, *_ in chunk])
        sh = [s for _, _, s, *_ in chunk]
        cen = np.array([s.centre for s in sh])
        e1 = np.array([s.e1 for s in sh])
        e2 = np.array([s.e2 for s in sh])
        cdir = cen + pcs[:, 0:1] * e1 + pcs[:, 1:2] * e2 - X
        wo = -X / np.linalg.norm(X, axis=1, keepdims=True)
        n = np.array([pt.n for _, pt, *_ in chunk])
        p = _Pairs(n=n, N=np.array([pt.N for _, pt, *_ in chunk]), wo=wo, nwo=(n * wo).sum(1),
                   s=np.array([pt.s for _, pt, *_ in chunk]), n_l=np.array([s.n_l for s in sh]), x=X,
                   centre=cen, e1=e1, e2=e2, hp=hp,
                   radius=np.array([r.radius for _, _, _, r, _, _ in chunk]), pc=pcs,
                   c=cdir / np.linalg.norm(cdir, axis=1, keepdims=True))
        vals = _integrate_pairs(p, [b for *_, b in chunk])
        for i, (k, pt, shape, *_) in enumerate(chunk):
            out[k] = vals[i]
            if shape.kind == "rect" and closed_form:
                out[k, 2] = lambert_polygon(clipped_polygon(shape.corners(), pt.x, [pt.N, pt.n]), pt.n)
    return out


# ----------------------------------------------------------------------------------------------
# The ratio estimator (§4)


def ratio(x: np.ndarray, n: np.ndarray, Nh: np.ndarray, wo: np.ndarray, s: float, light: O.LightSetup,
          V: np.ndarray) -> tuple[float, float]:
    """(R_s, R_d) of one light at one shading point on a mixed page: sum chi V W / sum chi' W over
    the stored samples, W = Ws = (n.h)^s G' cos_l / dist^2 for R_s and Wd = cos_i cos_l / dist^2 for
    R_d, chi' = chi without V (shading §11); a denominator of 0 gives the visible fraction
    (number of V = 1)/N_l. In the working dtype of ``x`` (sequential float32 sums for float32)."""
    dt = x.dtype.type
    d = light.y - x
    dist = np.sqrt((d * d).sum(axis=-1))
    reach = np.maximum(np.sqrt(np.dot(x, x)), np.sqrt((light.y * light.y).sum(axis=-1)))
    guard = (dist > 0) & (dist >= O.DIST_GUARD_REL * reach)
    wi = d / np.where(guard, dist, 1)[:, None]
    cos_i = wi @ n
    cos_l = -(wi @ light.n_l)
    chi = guard & ((wi @ Nh) > 0) & (cos_l > 0) & (cos_i > 0)
    ws = np.zeros(len(d), dtype=x.dtype)
    wd = np.zeros(len(d), dtype=x.dtype)
    if chi.any():
        wi_c = wi[chi]
        hv = wi_c + wo
        h = hv / np.sqrt((hv * hv).sum(axis=-1))[:, None]
        nh = h @ n
        woh = h @ wo
        nwo = np.dot(n, wo)
        # (n.h)^s by shading §15.5, then F = 1 and this "D" in the stable form give (n.h)^s G'
        power = np.where(nh > 0, np.exp(dt(s) * np.log(np.where(nh > 0, nh, 1))), 0).astype(x.dtype)
        g = O.fspec_cos_i(np.ones_like(nh), power, nh, nwo, cos_i[chi], woh)
        w_l = cos_l[chi] / (dist[chi] * dist[chi])
        ws[chi] = g * w_l
        wd[chi] = cos_i[chi] * w_l
    out = []
    for w in (ws, wd):
        den = O._sum(w)
        num = O._sum(np.where(V, w, dt(0)))
        out.append(float(num / den) if den > 0 else float(dt(int(V.sum())) / dt(len(V))))
    return out[0], out[1]


# ----------------------------------------------------------------------------------------------
# Prefiltering (§6): mip pyramid, footprint, trilinear lookup, Toksvig


def mip_pyramid(t: np.ndarray) -> list[np.ndarray]:
    """§6.1: levels of the texel vectors t [H, W, 3]: level 0 = t; level l is ceil(W/2) x ceil(H/2)
    of level l-1, texel (i, j) the mean of texels (2i, 2j), (2i+1, 2j), (2i, 2j+1), (2i+1, 2j+1)
    with indices modulo the previous level's size; not renormalised; down to 1 x 1."""
    levels = [t]
    while levels[-1].shape[0] > 1 or levels[-1].shape[1] > 1:
        prev = levels[-1]
        H, W = prev.shape[:2]
        h, w = -(-H // 2), -(-W // 2)
        j = np.arange(h)
        i = np.arange(w)
        j0, j1 = (2 * j) % H, (2 * j + 1) % H
        i0, i1 = (2 * i) % W, (2 * i + 1) % W
        acc = prev[j0][:, i0] + prev[j0][:, i1] + prev[j1][:, i0] + prev[j1][:, i1]
        levels.append(acc / prev.dtype.type(4))
    return levels


def uv_footprint(inp: O.Inputs, mat: O.ShadingMaterial, ux: int, uy: int, sid: int, cell_uv: float,
                 size: tuple[int, int]) -> float:
    """§6.2: the footprint in level-0 texels of a cell ``cell_uv`` UV subsamples wide whose
    representative uses UV subsample (ux, uy): cell_uv * max(|d_x|, |d_y|), d_x the shorter of the
    forward and backward differences of u' (in texel units (du' W_t, -dv' H_t)) to the horizontal
    neighbours that exist and belong to surface ``sid`` (0 when none does), d_y likewise."""
    Wt, Ht = size
    Hu, Wu = inp.uid.shape
    dt = inp.dtype

    def u_prime(i: int, j: int) -> np.ndarray:
        return O.uv_transform(inp.uv[j, i], mat.uv_scale, mat.theta, mat.uv_offset)

    here = u_prime(ux, uy)
    lengths = []
    for steps in (((1, 0), (-1, 0)), ((0, 1), (0, -1))):
        best = None
        for di, dj in steps:
            i, j = ux + di, uy + dj
            if 0 <= i < Wu and 0 <= j < Hu and int(inp.uid[j, i]) == sid:
                du = u_prime(i, j) - here
                length = np.sqrt((du[0] * dt(Wt)) ** 2 + (du[1] * dt(Ht)) ** 2)
                best = length if best is None else min(best, length)
        lengths.append(dt(0) if best is None else best)
    return float(dt(cell_uv) * max(lengths))


def mip_level(footprint: float, top: int) -> float:
    """§6.3: lambda = log2(footprint) clamped to [0, L] (footprint 0 gives 0)."""
    if not footprint > 0:
        return 0.0
    return min(max(math.log2(footprint), 0.0), float(top))


def tex_trilinear(levels: list[np.ndarray], u_prime: np.ndarray, lam: float) -> np.ndarray:
    """§6.3: (1 - f) bilinear(level l0) + f bilinear(level min(l0 + 1, L)), l0 = floor(lambda),
    f = lambda - l0; bilinear is shading §5 at that level's size."""
    top = len(levels) - 1
    l0 = int(math.floor(lam))
    f = lam - l0
    dt = levels[0].dtype.type
    a = O.tex_bilinear(levels[l0], u_prime)
    b = O.tex_bilinear(levels[min(l0 + 1, top)], u_prime)
    return (dt(1) - dt(f)) * a + dt(f) * b


def toksvig(length: float, s: float) -> float:
    """§6.4: s' = l s / (l + s (1 - l)), l = min(1, |m_bar|) in (0, 1]."""
    ln = min(1.0, float(length))
    return ln * s / (ln + s * (1 - ln))


def prefiltered_normal(Nh: np.ndarray, Tp: np.ndarray, B: np.ndarray, m_bar: np.ndarray, theta: float,
                       s: float) -> tuple[np.ndarray, float]:
    """§6.4: (n, s') from the filtered vector m_bar: non-finite -> (0, 0, 1) and s' = s; |m_bar| = 0
    -> (0, 0, 1) and s' = 0 (Toksvig's limit for l -> 0); else n from normalize(m_bar) as shading §8
    and s' = toksvig(|m_bar|, s)."""
    flat = np.array([0.0, 0.0, 1.0], dtype=Nh.dtype)
    with np.errstate(invalid="ignore", over="ignore"):
        length = float(np.sqrt(np.dot(m_bar, m_bar)))
    if not (np.isfinite(m_bar).all() and math.isfinite(length)):
        return O.perturbed_normal(Nh, Tp, B, flat, theta), s
    if length == 0:
        return O.perturbed_normal(Nh, Tp, B, flat, theta), 0.0
    return O.perturbed_normal(Nh, Tp, B, m_bar, theta), toksvig(length, s)


# ----------------------------------------------------------------------------------------------
# Shading cells (§5) and the image


def check_shading_rate(k: int | None, S: int) -> int:
    """§5: the shading rate k (None = S) must be an integer 1 <= k <= S that divides S."""
    if k is None:
        return S
    if isinstance(k, bool) or int(k) != k or not 1 <= int(k) <= S or S % int(k):
        raise ValueError(f"shading rate {k!r} must divide the bundle's S = max(ssGeometry, ssUV) = {S} "
                         f"(one of {[d for d in range(1, S + 1) if S % d == 0]})")
    return int(k)


def shading_cells(inp: O.Inputs, px: int, py: int, k: int) -> list[tuple[int, int, int, int]]:
    """§5: the representatives of pixel (px, py) at shading rate k: (sid, i, j, count) per surface
    and cell, (i, j) the first covered shading subsample of surface sid in the cell in row-major
    order, count the number of sid's covered subsamples in the cell."""
    m = inp.manifest
    sg, su = m.ss_geometry, m.ss_uv
    S = max(sg, su)
    c = S // k
    out = []
    for cb in range(k):
        for ca in range(k):
            reps: dict[int, list[int]] = {}
            for b in range(cb * c, cb * c + c):
                for a in range(ca * c, ca * c + c):
                    i, j = px * S + a, py * S + b
                    sid = int(inp.gid[j * sg // S, i * sg // S])
                    if sid == 0 or sid != int(inp.uid[j * su // S, i * su // S]):
                        continue
                    if sid not in reps:
                        reps[sid] = [i, j, 0]
                    reps[sid][2] += 1
            out += [(sid, i, j, cnt) for sid, (i, j, cnt) in reps.items()]
    return out


@dataclass
class _Rep:
    """A representative shading subsample: where it is, its weight, and its shading inputs."""

    pixel: tuple[int, int]
    weight: int  # covered subsamples of its surface in its cell (the resolve divides by S^2)
    sid: int
    x: np.ndarray
    n: np.ndarray
    Nh: np.ndarray
    s: float
    gx: int
    gy: int


def _representatives(inp: O.Inputs, materials: dict[int, O.ShadingMaterial], k: int, prefilter: bool) -> list[_Rep]:
    m = inp.manifest
    W, H = m.resolution
    sg, su = m.ss_geometry, m.ss_uv
    S = max(sg, su)
    cell_uv = (S // k) * su / S
    pyramids: dict[int, list[np.ndarray]] = {}
    reps = []
    for py in range(H):
        for px in range(W):
            for sid, i, j, cnt in shading_cells(inp, px, py, k):
                gx, gy = i * sg // S, j * sg // S
                ux, uy = i * su // S, j * su // S
                mat = materials[sid]
                Nh, Tp, B = O.tangent_frame(inp.N[gy, gx], inp.T[gy, gx])
                n, s = Nh, mat.s
                if mat.texels is not None:
                    u_p = O.uv_transform(inp.uv[uy, ux], mat.uv_scale, mat.theta, mat.uv_offset)
                    if prefilter:
                        levels = pyramids.setdefault(sid, mip_pyramid(mat.texels))
                        Ht, Wt = mat.texels.shape[:2]
                        lam = mip_level(uv_footprint(inp, mat, ux, uy, sid, cell_uv, (Wt, Ht)), len(levels) - 1)
                        n, s = prefiltered_normal(Nh, Tp, B, tex_trilinear(levels, u_p, lam), mat.theta, mat.s)
                    else:
                        n = O.perturbed_normal(Nh, Tp, B, O.tex_bilinear(mat.texels, u_p), mat.theta)
                reps.append(_Rep((px, py), cnt, sid, inp.P[gy, gx], n, Nh, s, gx, gy))
    return reps


def _analytic_radiance(rep: _Rep, mat: O.ShadingMaterial, light: O.LightSetup, V: np.ndarray, page_lit: bool,
                       I: np.ndarray, dt: type) -> np.ndarray:
    """§4: L_e [r (s'+2)/(2 pi) (R0 IA1 + (1 - R0) IA2) R_s + rho/pi ((1 - r) IB1 + r (1 - R0) IB3) R_d];
    with energy compensation (shading §10.2) the diffuse bracket is (1 - r E_spec(s', n.w_o)) IB1."""
    wo = O._normalize(-rep.x)
    if page_lit:
        R_s = R_d = 1.0
    else:
        R_s, R_d = ratio(rep.x, rep.n, rep.Nh, wo, rep.s, light, V)
    IA1, IA2, IB1, IB3 = (dt(v) for v in I)
    s = dt(rep.s)
    spec = dt(mat.r) * (s + dt(2)) / dt(2 * math.pi) * (dt(mat.R0) * IA1 + (dt(1) - dt(mat.R0)) * IA2) * dt(R_s)
    if getattr(mat, "energy_compensation", False):
        e = O.specular_albedo(float(rep.s), float(np.dot(rep.n, wo)), float(mat.R0))  # float64 definition
        diff = (mat.rho / dt(math.pi)) * ((dt(1) - dt(mat.r) * dt(e)) * IB1) * dt(R_d)
    else:
        diff = (mat.rho / dt(math.pi)) * ((dt(1) - dt(mat.r)) * IB1 + dt(mat.r) * (dt(1) - dt(mat.R0)) * IB3) * dt(R_d)
    return light.L_e * (spec + diff)


def direct_image(inp: O.Inputs, materials: dict[int, O.ShadingMaterial], lights: list[O.LightSetup],
                 estimator: str = "mc", prefilter: bool = False, shading_rate: int | None = None,
                 integrate=None) -> np.ndarray:
    """§5-§7: D(p) = sum over p's representatives of (count / S^2) L_o(representative), L_o by the
    Monte Carlo estimator (shading §11) or the analytic one (§4), the normal and shininess from the
    prefiltered lookup (§6) when ``prefilter``; [H, W, 3] in the working dtype.

    ``integrate(points, shapes) -> [P, 4]`` replaces :func:`integrals` (the exact definition) when
    given: :mod:`.ltc_errors` passes a runtime's approximation to measure its error on a case."""
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    m = inp.manifest
    W, H = m.resolution
    S = max(m.ss_geometry, m.ss_uv)
    k = check_shading_rate(shading_rate, S)
    dt = inp.dtype
    reps = _representatives(inp, materials, k, prefilter)
    shapes = {L.index: light_shape(l, inp.c) for L in lights for l in m.lights if l.index == L.index}
    # visibility per (representative, light): None = occluded page (the light is skipped)
    vis = [[O.visibility_bits(inp.vis[L.index], L.num_samples, m.page_size, r.gx, r.gy) for L in lights] for r in reps]
    integral = {}
    if estimator == "analytic":
        todo = [(q, li) for q, r in enumerate(reps) if r.x.any() for li in range(len(lights)) if vis[q][li] is not None]
        f64 = lambda v: np.asarray(v, dtype=np.float64)  # noqa: E731
        vals = (integrate or integrals)(
            [_Point(f64(reps[q].x), f64(reps[q].n), f64(reps[q].Nh), float(reps[q].s)) for q, _ in todo],
            [shapes[lights[li].index] for _, li in todo])
        integral = {key: vals[t] for t, key in enumerate(todo)}
    image = np.zeros((H, W, 3), dtype=dt)
    for q, r in enumerate(reps):
        if not r.x.any():
            continue  # shading §11: x = 0 has no w_o; L_o = 0
        mat = materials[r.sid]
        if estimator == "mc":
            wo = O._normalize(-r.x)
            mat_s = replace(mat, s=dt(r.s) if dt == np.float32 else float(r.s))
            parts = [O.light_contribution(r.x, r.n, r.Nh, wo, mat_s, L, vis[q][li]) for li, L in enumerate(lights)
                     if vis[q][li] is not None]
        else:
            parts = []
            for li, L in enumerate(lights):
                V = vis[q][li]
                if V is None:
                    continue
                lit = int(inp.vis[L.index].page_class[r.gy // m.page_size, r.gx // m.page_size]) == PAGE_LIT
                parts.append(_analytic_radiance(r, mat, L, V, lit, integral[(q, li)], dt))
        if not parts:
            continue
        L_o = O._sum(np.stack(parts), axis=0)
        px, py = r.pixel
        image[py, px] = image[py, px] + dt(r.weight) / dt(S * S) * L_o
    return image
