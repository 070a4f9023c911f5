"""``relight ltc-fit``: fit the LTC table of relight/ltc.py (issue #12) -- reproducible, numpy only.

Steps (all float64, deterministic: fixed quadrature rules and lattices, no random numbers):

1. Grid. alpha_i = alpha_min + (1 - alpha_min) (i/(n_alpha-1))^p with alpha_min = sqrt(2/(1e6+2))
   (s = 1e6, look.md's bound), alpha = sqrt(2/(s+2)); mu_j = 1 - (j/(n_mu-1))^2 (j = n_mu-1 is the
   limit mu_o -> 0+, where f stays finite: G' -> n.h/(2 w_o.h)).
2. E1 = int_H f dw and E5 = int_H f (1-h.w_i)^5 dw by nested Gauss-Legendre quadrature in the
   half-vector domain (:func:`lobe_moments`): w_i = reflect(w_o, h), dw_i = 4 (w_o.h) dh, and
   u = (n.h)^(s+2) turns (s+2)(n.h)^s dh into du dphi / (n.h), so the peak of any s is spread over
   u in (0, 1). For each u the phi-range with n.w_i > 0 and the kinks of G' (min of three
   branches) are closed form; the outer u-integral is split at every u where they change (found
   by scanning and bisection) and each piece is integrated with a tanh-sinh rule (algebraic end
   singularities do not slow it down).
3. LTC fit per node: M = R_y(theta) [[a, 0, b], [0, c, 0], [0, 0, 1]]; the model density is
   D_ltc restricted to n.w > 0 and divided by its mass there (``horizon``). Nelder-Mead on
   (theta, log a, log c, b) minimises int |D_model - f/E1|^p dw (p = FIT_POWER; Heitz used 3),
   estimated with mixture importance sampling on a fixed Fibonacci lattice (BRDF-sampled and
   LTC-sampled halves). Continuation: the alpha = 1 row (s = 0) node by node from mu = 1 (start:
   the cosine) towards mu = 0; then row by row towards alpha_min, each row batched and started
   from the row before (:func:`fit_table`).
4. Validation (:func:`validate`, seeded lights): LTC polygon integrals vs an adaptive cubature of
   the true lobe, disc polygon error, the IB3 approximation, E1/E5 between the nodes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["lobe_moments", "fit_table", "main"]

S_MAX = 1e6  # look.md: the largest shininess
ALPHA_MIN = math.sqrt(2.0 / (S_MAX + 2.0))


def _gauss(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on (0, 1)."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def _tanh_sinh(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Double-exponential (tanh-sinh) rule on (0, 1) with n nodes: exact-to-rounding convergence for
    integrands that are analytic inside and have algebraic singularities at the ends."""
    big_t = 3.2
    t = np.linspace(-big_t, big_t, n)
    h = t[1] - t[0]
    q = 0.5 * math.pi * np.sinh(t)
    x = 0.5 * (1.0 + np.tanh(q))
    w = 0.5 * h * 0.5 * math.pi * np.cosh(t) / np.cosh(q) ** 2
    # nodes that round to an end point carry no weight worth keeping and would hit the singularity
    keep = (x > 0) & (x < 1)
    return x[keep], w[keep]


def _phi_kinks(mu: float, c: np.ndarray, A: np.ndarray) -> list[np.ndarray]:
    """cos(phi) values (A cos(phi) = K) where the integrand in phi changes form, per c:
    K0: n.w_i = 0 (range end), K1: 1/(4mu) = n.h/(2 w_o.h), K2: n.w_i = mu, K3: 1/(4mu) = third branch."""
    with np.errstate(divide="ignore", invalid="ignore"):
        k0 = mu / (2 * c) - mu * c
        k1 = mu * c
        k2 = mu / c - mu * c
        k3 = 2 * c * mu / (4 * c * c - 1) - mu * c
        return [k / A for k in (k0, k1, k2, k3)]


def _u_breaks(mu: float, s: float) -> np.ndarray:
    """u = c^(s+2) where a kink position of :func:`_phi_kinks` crosses cos(phi) = +-1 or meets another."""
    so = math.sqrt(max(0.0, 1.0 - mu * mu))
    t = np.linspace(0.0, 0.5 * math.pi, 20001)[1:-1]
    out = [0.0, 1.0]

    def funcs(tt):
        c, sh = np.cos(tt), np.sin(tt)
        a = so * sh
        with np.errstate(divide="ignore", invalid="ignore"):
            ks = [mu / (2 * c) - mu * c, mu * c, mu / c - mu * c, 2 * c * mu / (4 * c * c - 1) - mu * c]
        # a kink crossing cos(phi) = +-1, two kinks (or a kink and the range end K0) meeting, the pole of K3
        pairs = [ks[i] - ks[j] for i in range(len(ks)) for j in range(i)]
        return [k - a for k in ks] + [k + a for k in ks] + pairs + [4 * c * c - 1 + 0 * a]

    vals = funcs(t)
    for fi in range(len(vals)):
        v = vals[fi]
        idx = np.nonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0)[0]
        for k in idx:
            lo, hi = t[k], t[k + 1]
            flo = v[k]
            for _ in range(80):
                mid = 0.5 * (lo + hi)
                fm = funcs(np.array([mid]))[fi][0]
                if np.sign(fm) == np.sign(flo):
                    lo, flo = mid, fm
                else:
                    hi = mid
            out.append(math.cos(0.5 * (lo + hi)) ** (s + 2.0))
    u = np.unique(np.clip(np.array(out), 0.0, 1.0))
    return u


def _inner(mu: float, s: float, u: np.ndarray, n_inner: int) -> tuple[np.ndarray, np.ndarray]:
    """The phi-integrals F1(u), F5(u) of :func:`lobe_moments` (float64 [nu] each)."""
    lu = np.log(u) / (s + 2.0)
    c = np.exp(lu)
    omc = -np.expm1(lu)  # 1 - c without cancellation
    sh = np.sqrt(omc * (1.0 + c))
    so = math.sqrt(max(0.0, 1.0 - mu * mu))
    A = so * sh
    B = mu * c
    # phi-range [0, phimax] with n.w_i = 2 (w_o.h) c - mu > 0, w_o.h = A cos(phi) + B.
    kin = _phi_kinks(mu, c, A)
    flat = A <= 0  # n.w_i does not depend on phi
    ok_all = 2 * B * c - mu > 0
    cmax = np.clip(np.where(flat, np.where(ok_all, -2.0, 2.0), kin[0]), -1.0, 1.0)
    phimax = np.arccos(cmax)
    pts = [np.zeros_like(c), phimax]
    for k in kin[1:]:
        kk = np.where(flat | ~np.isfinite(k), 2.0, k)
        pts.append(np.minimum(np.arccos(np.clip(kk, -1.0, 1.0)), phimax))
    brk = np.sort(np.stack(pts, axis=1), axis=1)  # [nu, 5]
    xi, wi = _gauss(n_inner)
    f1 = np.zeros_like(c)
    f5 = np.zeros_like(c)
    for p in range(brk.shape[1] - 1):
        lo, hi = brk[:, p:p + 1], brk[:, p + 1:p + 2]
        phi = lo + (hi - lo) * xi
        wphi = (hi - lo) * wi
        woh = A[:, None] * np.cos(phi) + B[:, None]
        cos_i = 2 * woh * c[:, None] - mu
        good = (cos_i > 0) & (woh > 0)
        woh_s = np.where(good, woh, 1.0)
        g2 = c[:, None] / (2 * woh_s) * (np.minimum(1.0, cos_i / mu) if mu > 0 else 1.0)
        gp = np.minimum(0.25 / mu, g2) if mu > 0 else g2
        val = np.where(good, 4 * woh_s * gp / c[:, None], 0.0)
        f1 += np.sum(val * wphi, axis=1)
        f5 += np.sum(val * (1.0 - woh_s) ** 5 * wphi, axis=1)
    return f1, f5


def lobe_moments(mu: float, s: float, n_outer: int = 48, n_inner: int = 32) -> tuple[float, float]:
    """(E1, E5) of the lobe at mu_o = ``mu`` in [0, 1] and shininess ``s`` (float64, see module doc).

    E = (1/pi) int_0^1 du int_0^phimax dphi 4 (w_o.h) G' / (n.h) [* (1 - w_o.h)^5], with
    h = (sin t cos phi, sin t sin phi, cos t), cos t = u^(1/(s+2)), w_o = (sin theta_o, 0, mu).
    """
    ub = _u_breaks(mu, s)
    xo, wo_ = _tanh_sinh(n_outer)
    us, uw = [], []
    for a, b in zip(ub[:-1], ub[1:]):
        if b - a <= 0:
            continue
        us.append(a + (b - a) * xo)
        uw.append((b - a) * wo_)
    u = np.concatenate(us)
    w_u = np.concatenate(uw)
    keep = u > 0  # a node that underflows to u = 0 (n.h = 0) carries no weight
    u, w_u = u[keep], w_u[keep]
    f1, f5 = _inner(mu, s, u, n_inner)
    return float(np.sum(f1 * w_u) / math.pi), float(np.sum(f5 * w_u) / math.pi)


def grid_nodes(n_alpha: int, n_mu: int, alpha_power: float) -> tuple[np.ndarray, np.ndarray]:
    """Node values (alpha ascending from ALPHA_MIN to 1, mu descending from 1 to 0), float64."""
    i = np.arange(n_alpha, dtype=np.float64) / (n_alpha - 1)
    j = np.arange(n_mu, dtype=np.float64) / (n_mu - 1)
    return ALPHA_MIN + (1.0 - ALPHA_MIN) * i ** alpha_power, 1.0 - j * j


def shininess_of(alpha: float) -> float:
    """s with sqrt(2/(s+2)) = alpha."""
    return 2.0 / (alpha * alpha) - 2.0


def moments_table(alpha: np.ndarray, mu: np.ndarray, progress=None) -> tuple[np.ndarray, np.ndarray]:
    """E1, E5 (float64 [n_alpha, n_mu]) at every node by :func:`lobe_moments`."""
    e1 = np.zeros((alpha.size, mu.size))
    e5 = np.zeros_like(e1)
    for i, a in enumerate(alpha):
        s = shininess_of(float(a))
        for j, m in enumerate(mu):
            e1[i, j], e5[i, j] = lobe_moments(float(m), s)
        if progress:
            progress(f"E1/E5: alpha {i + 1}/{alpha.size} (s = {s:.6g})")
    return e1, e5


def write_table(out_dir: Path, payload: np.ndarray, meta: dict) -> tuple[Path, Path]:
    """Write ``ltc_relight_1.json`` (meta, sorted keys, 2-space indent) and ``ltc_relight_1.f32``
    (payload as little-endian float32, C order) into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    pj = out_dir / "ltc_relight_1.json"
    pf = out_dir / "ltc_relight_1.f32"
    pf.write_bytes(np.ascontiguousarray(payload, dtype="<f4").tobytes())
    pj.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return pj, pf


def _lattice(n_points: int) -> np.ndarray:
    """Fibonacci lattice in [0, 1)^2 (float64 [N, 2]), N a Fibonacci number, shifted by half a cell."""
    f = [1, 1]
    while f[-1] < n_points:
        f.append(f[-1] + f[-2])
    n, g = f[-1], f[-2]
    i = np.arange(n, dtype=np.float64)
    return np.stack([(i + 0.5) / n, np.mod((i * g + 0.5) / n, 1.0)], axis=1)


def _lobe_local(w: np.ndarray, mu, s) -> np.ndarray:
    """f(w) in the local frame. w: float64 [..., 3] unit; mu, s: float or float64 arrays broadcasting
    against w[..., 0] (mu >= 0; mu = 0 is the limit mu -> 0+, where G' = n.h / (2 w_o.h))."""
    mu = np.asarray(mu, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    so = np.sqrt(np.maximum(0.0, 1.0 - mu * mu))
    cos_i = w[..., 2]
    hx, hy, hz = w[..., 0] + so, w[..., 1], w[..., 2] + mu
    hl = np.sqrt(hx * hx + hy * hy + hz * hz)
    ok = (cos_i > 0) & (hl > 0)
    hl = np.where(ok, hl, 1.0)
    nh = np.minimum(hz / hl, 1.0)
    woh = 0.5 * hl
    pos = mu > 0
    mu_s = np.where(pos, mu, 1.0)
    g2 = nh / (2 * woh) * np.where(pos, np.minimum(1.0, cos_i / mu_s), 1.0)
    g = np.where(pos, np.minimum(0.25 / mu_s, g2), g2)
    with np.errstate(divide="ignore"):
        d = np.where(nh > 0, np.exp(s * np.log(np.where(nh > 0, nh, 1.0))), 0.0)
    return np.where(ok, (s + 2.0) / (2.0 * math.pi) * d * g, 0.0)


def ltc_matrices(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, M^-1, det M) of fit parameters x = (theta, log a, log c, b) (float64 [B, 4]):
    M = R_y(theta) [[a, 0, b], [0, c, 0], [0, 0, 1]], det M = a c > 0."""
    th, la, lc, b = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    ct, st = np.cos(th), np.sin(th)
    a, c = np.exp(la), np.exp(lc)
    z = np.zeros_like(th)
    o = np.ones_like(th)
    r = np.stack([np.stack([ct, z, st], -1), np.stack([z, o, z], -1), np.stack([-st, z, ct], -1)], -2)
    t = np.stack([np.stack([a, z, b], -1), np.stack([z, c, z], -1), np.stack([z, z, o], -1)], -2)
    ti = np.stack([np.stack([1 / a, z, -b / a], -1), np.stack([z, 1 / c, z], -1), np.stack([z, z, o], -1)], -2)
    return r @ t, ti @ np.swapaxes(r, -1, -2), a * c


def _ltc_density(w: np.ndarray, minv: np.ndarray, det_m: np.ndarray) -> np.ndarray:
    """D_ltc(w) = max(0, z')/pi / (det M |M^-1 w|^3), w' = M^-1 w / |M^-1 w|; w [B, N, 3], minv [B, 3, 3]."""
    q = w @ np.swapaxes(minv, -1, -2)
    ql = np.sqrt(np.sum(q * q, axis=-1))
    return np.maximum(q[..., 2], 0.0) / (math.pi * det_m[:, None] * ql ** 4)


def horizon_of(minv: np.ndarray) -> np.ndarray:
    """Mass of the LTC above n.w = 0 (relight.ltc.horizon_mass), minv [..., 3, 3]."""
    a, c = minv[..., 0, 0], minv[..., 2, 0]
    return 0.5 * (1.0 + a / np.sqrt(a * a + c * c))


class _Cells:
    """B fit problems solved together (one alpha row): fixed BRDF samples per cell, shared lattice.

    ``error(X)`` (X: float64 [B, 4]) is Heitz's L3 error int |D_model - f/E1|^3 dw per cell, estimated
    with mixture importance sampling: N BRDF-sampled and N LTC-sampled directions, each weighted by
    1 / (p_brdf + p_ltc) / N. D_model = D_ltc [n.w > 0] / horizon.
    """

    def __init__(self, mu: np.ndarray, s: float, e1: np.ndarray, lattice: np.ndarray, power: float = 3.0):
        self.power = float(power)
        self.mu = np.asarray(mu, dtype=np.float64)[:, None]
        self.s = float(s)
        self.e1 = np.asarray(e1, dtype=np.float64)[:, None]
        so = np.sqrt(np.maximum(0.0, 1.0 - self.mu * self.mu))
        self.wo = np.stack([so, np.zeros_like(so), self.mu], -1)  # [B, 1, 3]
        u1, u2 = lattice[:, 0], lattice[:, 1]
        lc = np.log(u1) / (self.s + 2.0)
        c = np.exp(lc)
        sh = np.sqrt(-np.expm1(lc) * (1.0 + c))
        h = np.stack([sh * np.cos(2 * math.pi * u2), sh * np.sin(2 * math.pi * u2), c], axis=1)[None]  # [1, N, 3]
        woh = np.sum(h * self.wo, -1)
        wi = 2.0 * woh[..., None] * h - self.wo
        self.valid_b = woh > 0  # reflections through h with w_o.h <= 0 are not samples of the lobe
        wi = np.where(self.valid_b[..., None], wi, np.array([0.0, 0.0, 1.0]))
        self.wb = wi / np.linalg.norm(wi, axis=-1, keepdims=True)
        self.fb = _lobe_local(self.wb, self.mu, self.s) / self.e1
        self.pb = self._brdf_pdf(self.wb)
        r = np.sqrt(u1)
        self.wc = np.stack([r * np.cos(2 * math.pi * u2), r * np.sin(2 * math.pi * u2), np.sqrt(1.0 - u1)], axis=1)
        self.n = lattice.shape[0]

    def _brdf_pdf(self, w: np.ndarray) -> np.ndarray:
        hv = w + self.wo
        hl = np.sqrt(np.sum(hv * hv, -1))
        ok = hl > 0
        hl = np.where(ok, hl, 1.0)
        nh = hv[..., 2] / hl
        with np.errstate(divide="ignore"):
            d = np.where(nh > 0, np.exp((self.s + 1.0) * np.log(np.where(nh > 0, nh, 1.0))), 0.0)
        return np.where(ok & (nh > 0), (self.s + 2.0) / (2 * math.pi) * d / (2.0 * hl), 0.0)

    def error(self, x: np.ndarray) -> np.ndarray:
        m, minv, det = ltc_matrices(x)
        hz = horizon_of(minv)[:, None]
        wl = self.wc[None] @ np.swapaxes(m, -1, -2)
        wl /= np.linalg.norm(wl, axis=-1, keepdims=True)
        fl = _lobe_local(wl, self.mu, self.s) / self.e1
        dl_b = _ltc_density(self.wb, minv, det)
        dl_l = _ltc_density(wl, minv, det)
        mb = np.where(self.wb[..., 2] > 0, dl_b / hz, 0.0)
        ml = np.where(wl[..., 2] > 0, dl_l / hz, 0.0)
        pl_b = self._brdf_pdf(wl)
        eb = np.where(self.valid_b, np.abs(mb - self.fb) ** self.power / (self.pb + dl_b), 0.0)
        el = np.abs(ml - fl) ** self.power / (pl_b + dl_l)
        err = (np.sum(eb, -1) + np.sum(el, -1)) / self.n
        return np.where(hz[:, 0] > 1e-6, err, 1e30)


def nelder_mead(fun, x0: np.ndarray, step: np.ndarray, iters: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Nelder-Mead (reflection 1, expansion 2, contraction 1/2, shrink 1/2) on B problems in lockstep.

    fun: float64 [B, n] -> [B]; x0: [B, n] starts; step: [B, n] initial simplex edges. Every
    iteration evaluates the reflected, expanded and contracted points of every problem (3 batched
    calls) and the shrunk simplex where a problem needs it. Deterministic. Returns (x [B, n], f [B]).
    """
    bsz, n = x0.shape
    xs = np.repeat(x0[:, None, :], n + 1, axis=1)
    for i in range(n):
        xs[:, i + 1, i] += step[:, i]
    fs = np.stack([fun(xs[:, k]) for k in range(n + 1)], axis=1)
    ar = np.arange(bsz)
    for _ in range(iters):
        order = np.argsort(fs, axis=1, kind="stable")
        xs = np.take_along_axis(xs, order[..., None], axis=1)
        fs = np.take_along_axis(fs, order, axis=1)
        cen = np.mean(xs[:, :-1], axis=1)
        worst = xs[:, -1]
        xr = cen + (cen - worst)
        xe = cen + 2.0 * (cen - worst)
        fr = fun(xr)
        fe = fun(xe)
        outside = fr < fs[:, -1]
        xc = np.where(outside[:, None], cen + 0.5 * (xr - cen), cen + 0.5 * (worst - cen))
        fc = fun(xc)
        new_x = worst.copy()
        new_f = fs[:, -1].copy()
        shrink = np.zeros(bsz, dtype=bool)
        best = fr < fs[:, 0]
        use_e = best & (fe < fr)
        use_r = (best & ~use_e) | (~best & (fr < fs[:, -2]))
        contract = ~best & ~(fr < fs[:, -2])
        use_c = contract & (fc < np.minimum(fr, fs[:, -1]))
        shrink = contract & ~use_c
        new_x[use_e], new_f[use_e] = xe[use_e], fe[use_e]
        new_x[use_r], new_f[use_r] = xr[use_r], fr[use_r]
        new_x[use_c], new_f[use_c] = xc[use_c], fc[use_c]
        xs[:, -1] = new_x
        fs[:, -1] = new_f
        if shrink.any():
            for k in range(1, n + 1):
                xk = np.where(shrink[:, None], xs[:, 0] + 0.5 * (xs[:, k] - xs[:, 0]), xs[:, k])
                fk = fun(xk)
                xs[:, k] = xk
                fs[:, k] = np.where(shrink, fk, fs[:, k])
    i = np.argmin(fs, axis=1)
    return xs[ar, i], fs[ar, i]


def polygon_quadrature(poly_local: np.ndarray, integrand, pull: np.ndarray, rtol: float = 1e-7,
                       order: int = 6, max_level: int = 14) -> np.ndarray:
    """int over a convex spherical polygon of ``integrand`` (float64 [..., 3] unit w -> [..., k]),
    by adaptive cubature; float64 [k].

    poly_local: float64 [K, 3] vertices (any winding, within an open hemisphere). pull: any
    invertible 3x3 matrix P used only as a change of variables w = P w' / |P w'|
    (dw = |det P| / |P w'|^3 dw'): with the fitted LTC matrix M the integrand in w' is nearly a
    clamped cosine, smooth and wide even for s = 1e6; the result does not depend on P beyond the
    cubature error. The pulled-back polygon is split into a fan of spherical triangles, each
    parametrised from the flat triangle q(u, v) = A + u (B - A) + u v (C - B)
    (dw' = u |det(A,B,C)| / |q|^3 du dv) and integrated with an order x order Gauss rule; a
    triangle is split into four (edge midpoints) until the parent and the sum of its children agree
    (first component) to rtol of the running total / sqrt(number of active triangles).
    """
    p = np.asarray(poly_local, dtype=np.float64)
    pinv = np.linalg.inv(pull)
    det_p = abs(np.linalg.det(pull))
    v = p @ pinv.T
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    tri = np.stack([np.repeat(v[:1], v.shape[0] - 2, 0), v[1:-1], v[2:]], axis=1)  # [T, 3, 3]
    x, w = _gauss(order)
    uu, vv = np.meshgrid(x, x, indexing="ij")
    uu, vv = uu.ravel(), vv.ravel()
    ww = np.outer(w, w).ravel()

    def estimate(t: np.ndarray) -> np.ndarray:
        a, b, c = t[:, 0:1], t[:, 1:2], t[:, 2:3]
        q = a + uu[None, :, None] * (b - a) + (uu * vv)[None, :, None] * (c - b)
        ql = np.linalg.norm(q, axis=-1)
        dw = uu[None] * np.abs(np.linalg.det(t))[:, None] / ql ** 3
        y = (q / ql[..., None]) @ pull.T
        yl = np.linalg.norm(y, axis=-1)
        g = integrand(y / yl[..., None]) * (det_p / yl ** 3 * dw * ww[None])[..., None]
        return np.sum(g, 1)

    def children(t: np.ndarray) -> np.ndarray:
        a, b, c = t[:, 0], t[:, 1], t[:, 2]

        def mid(x1, x2):
            m = x1 + x2
            return m / np.linalg.norm(m, axis=-1, keepdims=True)

        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        return np.concatenate([np.stack(k, 1) for k in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))], 0)

    cur = tri
    est = estimate(cur)
    done = np.zeros(est.shape[1])
    for _ in range(max_level):
        ch = children(cur)
        ce = estimate(ch)
        nt = cur.shape[0]
        csum = ce[:nt] + ce[nt:2 * nt] + ce[2 * nt:3 * nt] + ce[3 * nt:]
        total = done + np.sum(csum, 0)
        bad = np.abs(csum[:, 0] - est[:, 0]) > rtol * abs(total[0]) / max(1.0, math.sqrt(nt))
        done = done + np.sum(csum[~bad], 0)
        if not bad.any():
            return done
        idx = np.nonzero(bad)[0]
        sel = np.concatenate([idx, idx + nt, idx + 2 * nt, idx + 3 * nt])
        cur, est = ch[sel], ce[sel]
        if cur.shape[0] > 200000:
            break
    return done + np.sum(est, 0)


def lobe_polygon_quadrature(poly_local: np.ndarray, mu: float, s: float, pull: np.ndarray,
                            rtol: float = 1e-7) -> tuple[float, float]:
    """Reference (int_P f dw, int_P f (1-h.w_i)^5 dw) of the TRUE lobe over a polygon in the local
    frame (already clipped to z >= 0), by :func:`polygon_quadrature` (independent of the fit)."""
    if np.asarray(poly_local).shape[0] < 3:
        return 0.0, 0.0
    so = math.sqrt(max(0.0, 1.0 - mu * mu))

    def integrand(wl):
        f1 = _lobe_local(wl, mu, s)
        hx, hy, hz = wl[..., 0] + so, wl[..., 1], wl[..., 2] + mu
        woh = 0.5 * np.sqrt(hx * hx + hy * hy + hz * hz)
        return np.stack([f1, f1 * (1.0 - woh) ** 5], -1)

    r = polygon_quadrature(poly_local, integrand, pull, rtol)
    return float(r[0]), float(r[1])


def cosine_polygon_quadrature(poly_local: np.ndarray, mu: float, rtol: float = 1e-8) -> tuple[float, float]:
    """Reference (IB1, IB3) = int_P cos_i dw, int_P (1 - phi) cos_i dw over a polygon in the local
    frame (clipped to z >= 0), phi = (1 - h.w_i)^5, by :func:`polygon_quadrature` (pull = I)."""
    if np.asarray(poly_local).shape[0] < 3:
        return 0.0, 0.0
    so = math.sqrt(max(0.0, 1.0 - mu * mu))

    def integrand(wl):
        hx, hy, hz = wl[..., 0] + so, wl[..., 1], wl[..., 2] + mu
        woh = 0.5 * np.sqrt(hx * hx + hy * hy + hz * hz)
        c = np.maximum(wl[..., 2], 0.0)
        return np.stack([c, c * (1.0 - (1.0 - woh) ** 5)], -1)

    r = polygon_quadrature(poly_local, integrand, np.eye(3), rtol)
    return float(r[0]), float(r[1])


def lobe_width(s: float) -> float:
    """Rough angular half-width of the reflected lobe (radians): 2 theta_h with theta_h ~ 1/sqrt(s+1)."""
    return min(1.0, 2.0 / math.sqrt(s + 1.0))


def _rot_towards(d: np.ndarray, angle: float, azimuth: float) -> np.ndarray:
    """The unit vector at ``angle`` from unit ``d``, at ``azimuth`` around it."""
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = a - (a @ d) * d
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(d, t1)
    return math.cos(angle) * d + math.sin(angle) * (math.cos(azimuth) * t1 + math.sin(azimuth) * t2)


def validation_polygons(mu: float, s: float, rng: np.random.Generator, count: int,
                        disc_k: int = 256) -> list[tuple[str, np.ndarray, float, tuple]]:
    """Validation lights for one (mu, s) in the local frame: (kind, polygon [K, 3], angular radius,
    (centre, in-plane unit axes u and v, disc radius)).

    Each light is a rect (aspect 1..3, random in-plane rotation) or a disc (a regular ``disc_k``-gon
    of the disc's area) at distance 1 along a centre direction d, its plane tilted from facing the
    point by up to 60 degrees. d is, with probability 2/3, the mirror direction rotated by
    k * lobe_width(s), k in {0, 0.5, 1, 2, 4}, at a random azimuth, else uniform in the upper
    hemisphere; the angular radius is one of {0.1, 0.5, 1, 3} * lobe_width(s) or {0.3, 1.0} rad.
    """
    so = math.sqrt(max(0.0, 1.0 - mu * mu))
    mirror = np.array([-so, 0.0, mu])
    beta = lobe_width(s)
    out = []
    for _ in range(count):
        if rng.random() < 2.0 / 3.0:
            d = _rot_towards(mirror, float(rng.choice([0.0, 0.5, 1.0, 2.0, 4.0])) * beta, rng.random() * 2 * math.pi)
        else:
            z = rng.random()
            ph = rng.random() * 2 * math.pi
            r = math.sqrt(1 - z * z)
            d = np.array([r * math.cos(ph), r * math.sin(ph), z])
        if d[2] <= 0.01:
            d = np.array([d[0], d[1], 0.01])
            d /= np.linalg.norm(d)
        rho = float(rng.choice([0.1 * beta, 0.5 * beta, beta, 3 * beta, 0.3, 1.0]))
        rho = min(rho, 1.2)
        normal = _rot_towards(-d, math.radians(60.0) * rng.random(), rng.random() * 2 * math.pi)
        a = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = a - (a @ normal) * normal
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(normal, e1)
        rot = rng.random() * 2 * math.pi
        u = math.cos(rot) * e1 + math.sin(rot) * e2
        v = np.cross(normal, u)
        half = math.tan(rho)
        if rng.random() < 0.5:
            asp = 1.0 + 2.0 * rng.random()
            hw, hh = half * math.sqrt(asp), half / math.sqrt(asp)
            xy = np.array([[hw, hh], [-hw, hh], [-hw, -hh], [hw, -hh]])
            kind = "rect"
        else:
            from relight.ltc import disc_polygon_local

            xy = disc_polygon_local(half, disc_k)
            kind = "disc"
        poly = d[None] + xy[:, :1] * u[None] + xy[:, 1:] * v[None]
        out.append((kind, poly, rho, (d, u, v, half)))
    return out


#: Fit settings (the table's json records them). FIT_POWER: exponent of the fitted error
#: int |D_model - f/E1|^p dw; p = 1 gave lower polygon-integral errors than Heitz's p = 3 on
#: test cells (s = 0, 30, 1000). FIT_POINTS: lattice size of each half of the mixture estimator.
FIT_POWER = 1.0
FIT_POINTS = 1000
FIT_ITERS = (150, 100)  # Nelder-Mead iterations of the two passes (initial edges 0.05 and 0.01)


def fit_table(alpha: np.ndarray, mu: np.ndarray, e1: np.ndarray, stride: int = 1, progress=None) -> np.ndarray:
    """Fit parameters x = (theta, log a, log c, b) (float64 [n_alpha, n_mu, 4]) at the nodes
    (i, j) with i, j multiples of ``stride`` (NaN elsewhere; see :func:`minv_channels`).

    Continuation: the alpha = 1 row (s = 0) is fitted node by node from mu = 1 (start: the
    cosine, M = I) towards mu = 0, each from the previous; every further row (decreasing alpha)
    starts from the row before with a and c scaled by the ratio of the alphas, all of its nodes
    in one batched Nelder-Mead.
    """
    lat = _lattice(FIT_POINTS)
    ia = list(range(0, alpha.size, stride))[::-1]
    jm = list(range(0, mu.size, stride))
    if ia[0] != alpha.size - 1 or jm[-1] != mu.size - 1:
        raise ValueError(f"stride {stride} does not divide the grid ({alpha.size} x {mu.size} nodes)")
    xs = np.full((alpha.size, mu.size, 4), np.nan)
    t0 = time.time()
    prev = None
    for n_row, i in enumerate(ia):
        s = shininess_of(float(alpha[i]))
        if prev is None:
            row = []
            x = np.zeros((1, 4))
            for j in jm:
                cells = _Cells(mu[j:j + 1], s, e1[i, j:j + 1], lat, power=FIT_POWER)
                for it, st in zip(FIT_ITERS, (0.05, 0.01)):
                    x, _ = nelder_mead(cells.error, x, np.full((1, 4), st), it)
                row.append(x[0])
            x = np.array(row)
        else:
            x = prev.copy()
            x[:, 1:3] += math.log(float(alpha[i]) / float(alpha[ia[n_row - 1]]))
            cells = _Cells(mu[jm], s, e1[i, jm], lat, power=FIT_POWER)
            for it, st in zip(FIT_ITERS, (0.05, 0.01)):
                x, f = nelder_mead(cells.error, x, np.full(x.shape, st), it)
        xs[i, jm] = x
        prev = x
        if progress:
            progress(f"fit: row {n_row + 1}/{len(ia)} (alpha {alpha[i]:.5g}, s = {s:.6g}), {time.time() - t0:.0f} s")
    return xs


def minv_channels(xs: np.ndarray, mu: np.ndarray, stride: int = 1) -> np.ndarray:
    """Stored channels (m00, m02, m20, m22) of M^-1 R_m / (M^-1 R_m)[1,1] (float64 [n_alpha, n_mu, 4]) from
    the fit parameters of :func:`fit_table`: M^-1 relative to the mirror frame, R_m(mu) turning z into
    (-sqrt(1-mu^2), 0, mu) (relight.ltc.lookup multiplies R_m^T back on). Nodes between the fitted ones (stride > 1) get the linear
    interpolation of the channels along mu, then along alpha: exactly what the runtime's bilinear
    lookup of the coarser grid of fitted nodes gives there."""
    na, nm = xs.shape[:2]
    ch = np.full((na, nm, 4), np.nan)
    ia = list(range(0, na, stride))
    jm = list(range(0, nm, stride))
    for i in ia:
        _, minv, _ = ltc_matrices(xs[i, jm])
        m_j = mu[jm]
        so = np.sqrt(np.maximum(0.0, 1.0 - m_j * m_j))
        z = np.zeros_like(m_j)
        r_m = np.stack([np.stack([m_j, z, -so], -1), np.stack([z, z + 1, z], -1), np.stack([so, z, m_j], -1)], -2)
        minv = minv @ r_m
        minv = minv / minv[:, 1:2, 1:2]
        ch[i, jm] = np.stack([minv[:, 0, 0], minv[:, 0, 2], minv[:, 2, 0], minv[:, 2, 2]], -1)
        for j0, j1 in zip(jm[:-1], jm[1:]):
            for j in range(j0 + 1, j1):
                f = (j - j0) / (j1 - j0)
                ch[i, j] = (1 - f) * ch[i, j0] + f * ch[i, j1]
    for i0, i1 in zip(ia[:-1], ia[1:]):
        for i in range(i0 + 1, i1):
            f = (i - i0) / (i1 - i0)
            ch[i] = (1 - f) * ch[i0] + f * ch[i1]
    return ch


#: Validation set: shininess and mu_o values (off the grid nodes as well as on them), lights per cell.
VALIDATION_S = (0.0, 1.0, 10.0, 37.0, 100.0, 370.0, 1000.0, 3700.0, 1e4, 3.7e4, 1e5, 1e6)
VALIDATION_MU = (1.0, 0.8, 0.6, 0.43, 0.25, 0.1, 0.05)
VALIDATION_LIGHTS = 8
#: A light counts as "significant" for the relative error when its exact integral is at least this
#: fraction of E1 (smaller ones are reported by their error relative to E1 only).
SIGNIFICANT = 1e-2
DISC_KS = (8, 12, 16, 24, 32, 48, 64, 96)
MOMENT_POINTS = 400
SPEC_R0 = 0.04  # the specular term R0 I1 + (1 - R0) I5 for a typical dielectric (validation "specR0")
DISC_REF_K = 1024


def _stats(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"count": 0}
    return {"count": int(x.size), "max": float(np.max(x)), "mean": float(np.mean(x)),
            "p50": float(np.percentile(x, 50)), "p95": float(np.percentile(x, 95))}


def validate(table, seed: int = 12, progress=None) -> dict:
    """Measured errors of the table (see the json's ``validation.method`` for the exact definition)."""
    from relight.ltc import (clip_polygon, disc_polygon_local, ib3_approximation, lambert_polygon_integral,
                             lookup, ltc_polygon_integral)

    rng = np.random.default_rng(seed)
    z = np.array([0.0, 0.0, 1.0])
    rows = []  # (s, mu, kind, exact1, exact5, approx1, approx5, e1, e5)
    disc_rows = []  # (s, mu, K, rel LTC error vs K = DISC_REF_K, rel IB1 error) for significant discs
    ib3_rows = []  # (IB1, IB3 exact, IB3 approx)
    t0 = time.time()
    for s in VALIDATION_S:
        for mu in VALIDATION_MU:
            lk = lookup(s, mu, table)
            pull = np.linalg.inv(lk.minv)
            wo = np.array([math.sqrt(max(0.0, 1 - mu * mu)), 0.0, mu])
            for kind, poly, rho, (c, ax_u, ax_v, radius) in validation_polygons(mu, s, rng, VALIDATION_LIGHTS,
                                                                                 disc_k=DISC_REF_K):
                p = clip_polygon(poly, z)
                if p.shape[0] < 3:
                    continue
                ex1, ex5 = lobe_polygon_quadrature(p, mu, s, pull)
                ap1, ap5 = ltc_polygon_integral(poly, z, wo, s, table=table)
                rows.append((s, mu, kind == "disc", ex1, ex5, ap1, ap5, float(lk.e1), float(lk.e5)))
                ib1x, ib3x = cosine_polygon_quadrature(p, mu)
                ib3_rows.append((ib1x, ib3x, ib3_approximation(poly, z, wo)))
                if kind == "disc" and ex1 >= SIGNIFICANT * float(lk.e1):
                    # the same disc as a K-gon, against the DISC_REF_K-gon (error ~ (2 pi / K)^2 / 6 smaller)
                    ref_l = ap1
                    ref_b = lambert_polygon_integral(poly, z)
                    for k in DISC_KS:
                        xy = disc_polygon_local(radius, k)
                        pk = c[None] + xy[:, :1] * ax_u[None] + xy[:, 1:] * ax_v[None]
                        lk1 = ltc_polygon_integral(pk, z, wo, s, table=table)[0]
                        lb = lambert_polygon_integral(pk, z)
                        disc_rows.append((s, mu, k, abs(lk1 - ref_l) / ref_l, abs(lb - ref_b) / ref_b if ref_b > 0 else 0.0))
        if progress:
            progress(f"validation: s = {s:g} done ({len(rows)} lights, {time.time() - t0:.0f} s)")
    r = np.array(rows)
    out = {}
    for name, sel in (("all", np.ones(len(r), bool)), ("s<1e4", r[:, 0] < 1e4), ("s>=1e4", r[:, 0] >= 1e4)):
        q = r[sel]
        res = {}
        r0 = SPEC_R0
        spec = (r0 * q[:, 3] + (1 - r0) * q[:, 4], r0 * q[:, 5] + (1 - r0) * q[:, 6], r0 * q[:, 7] + (1 - r0) * q[:, 8])
        for tag, ex, ap, e in (("I1", q[:, 3], q[:, 5], q[:, 7]), ("I5", q[:, 4], q[:, 6], q[:, 8]),
                               ("specR0", *spec)):
            sig = ex >= SIGNIFICANT * e
            res[tag] = {"relErrorSignificant": _stats(np.abs(ap[sig] - ex[sig]) / ex[sig]),
                        "errorOverE": _stats(np.abs(ap - ex) / e)}
        out[name] = res
    d = np.array(disc_rows) if disc_rows else np.zeros((0, 5))
    disc = {}
    for k in DISC_KS:
        q = d[d[:, 2] == k]
        disc[str(k)] = {"ltcRelError": _stats(q[:, 3]), "lambertRelError": _stats(q[:, 4])}
    ok_k = [k for k in DISC_KS if disc[str(k)]["ltcRelError"].get("max", 1) < 1e-3
            and disc[str(k)]["lambertRelError"].get("max", 1) < 1e-3]
    # E1/E5 between the nodes: bilinear lookup vs lobe_moments at random (s, mu), s log-uniform in [1, 1e6]
    # (plus s = 0 .. 1 uniform), split at mu_o = 0.05 (below it E1 of sharp lobes has a dip of width ~alpha
    # towards the mu -> 0 limit E1 = 1 that the last grid interval does not resolve)
    em = []
    for k in range(MOMENT_POINTS):
        s_k = float(rng.random()) if k % 8 == 0 else float(10.0 ** (6.0 * rng.random()))
        mu_k = float(rng.random())
        lk = lookup(s_k, mu_k, table)
        x1, x5 = lobe_moments(mu_k, s_k)
        em.append((mu_k, abs(float(lk.e1) - x1) / x1, abs(float(lk.e5) - x5) / x1))
    em = np.array(em)
    out["moments"] = {}
    for name, sel in (("mu>=0.05", em[:, 0] >= 0.05), ("mu<0.05", em[:, 0] < 0.05)):
        out["moments"][name] = {"E1RelError": _stats(em[sel, 1]), "E5ErrorOverE1": _stats(em[sel, 2])}
    b = np.array(ib3_rows)
    bsel = b[:, 0] > 0
    bb = b[bsel]
    sig3 = bb[:, 1] >= SIGNIFICANT * bb[:, 0]
    out["disc"] = {"byK": disc, "smallestKBelow1e-3": ok_k[0] if ok_k else None}
    out["ib3"] = {"errorOverIB1": _stats(np.abs(bb[:, 2] - bb[:, 1]) / bb[:, 0]),
                  "relError": _stats(np.abs(bb[sig3, 2] - bb[sig3, 1]) / bb[sig3, 1])}
    return out


def build_meta(na: int, nm: int, alpha_power: float, stride: int, validation: dict | None) -> dict:
    """The table's json metadata (everything a runtime or a reader of the numbers needs)."""
    return {
        "name": "ltc_relight_1",
        "version": 1,
        "lobe": "f(w_i) = (s+2)/(2 pi) (n.h)^s G', G' = min(1/(4 n.w_o), n.h/(2 w_o.h), (n.h)(n.w_i)/(2 (w_o.h)(n.w_o))) "
                "for n.w_i > 0, n.w_o > 0: shading.md f_spec with F = 1, times cos_i",
        "frame": "(t1, t2, n): n = z, t1 = normalize(w_o - (n.w_o) n), t2 = n x t1; w_o = (sqrt(1-mu^2), 0, mu)",
        "grid": {
            "nAlpha": na, "nMu": nm, "alphaMin": ALPHA_MIN, "alphaPower": alpha_power,
            "alpha": "alpha = sqrt(2/(s+2)); node i: alpha_i = alphaMin + (1 - alphaMin) (i/(nAlpha-1))^alphaPower "
                     "(alphaMin: s = 1e6)",
            "mu": "mu = n.w_o; node j: mu_j = 1 - (j/(nMu-1))^2 (j = nMu-1: the limit mu -> 0+)",
            "lookup": "x_alpha = (nAlpha-1) ((alpha - alphaMin)/(1 - alphaMin))^(1/alphaPower), "
                      "x_mu = (nMu-1) sqrt(1 - mu), both clamped to the grid; bilinear in (x_alpha, x_mu)",
        },
        "layout": {"file": "ltc_relight_1.f32", "dtype": "float32 little-endian", "order": "C",
                   "shape": [na, nm, 6], "channels": ["m00", "m02", "m20", "m22", "E1", "E5"],
                   "minv": "M^-1 (local frame (t1, t2, n)) = [[m00, 0, m02], [0, 1, 0], [m20, 0, m22]] "
                           "[[mu, 0, so], [0, 1, 0], [-so, 0, mu]], so = sqrt(1 - mu^2), mu = n.w_o clamped to [0, 1], "
                           "with the four channels interpolated bilinearly (they are M^-1 relative to the mirror frame; "
                           "scaled so m11 = 1). Expanded: [[m00 mu - m02 so, 0, m00 so + m02 mu], [0, 1, 0], "
                           "[m20 mu - m22 so, 0, m20 so + m22 mu]]"},
        "model": "int_P f dw ~ E1 * I(M^-1 P') / horizon and int_P f (1-h.w_i)^5 dw ~ E5 * I(M^-1 P') / horizon, "
                 "P' = the light polygon clipped by the plane n.w = 0 (and N^.w = 0), I = clamped-cosine integral "
                 "of the polygon after clipping at z = 0 (edge formula), horizon = (1 + m00/sqrt(m00^2 + m20^2))/2 "
                 "of the local-frame M^-1 (layout.minv; the LTC mass above n.w = 0)",
        "moments": "E1 = int_H f dw, E5 = int_H f (1-h.w_i)^5 dw at every node: nested quadrature in the half-vector "
                   "domain (tools/relight_tools/ltc_fit.py lobe_moments: tanh-sinh 48 nodes per u-piece x Gauss 32 "
                   "per phi-piece between the closed-form kinks); going to 96 x 64 changes them by at most 1.3e-7 "
                   "of E1 (40 random (s, mu_o)), typically < 1e-12",
        "fit": {"method": "Nelder-Mead on M = R_y(theta) [[a,0,b],[0,c,0],[0,0,1]] minimising "
                          f"int |D_model - f/E1|^{FIT_POWER:g} dw (mixture importance sampling, Fibonacci lattices of "
                          f"{_lattice(FIT_POINTS).shape[0]} points per half); continuation from s = 0 (start: the cosine) "
                          "towards s = 1e6, each row warm-started from the previous",
                "power": FIT_POWER, "iterations": list(FIT_ITERS),
                "fittedStride": stride,
                "stride": "M^-1 fitted at nodes (i, j) with i, j multiples of fittedStride; the nodes between hold the "
                          "linear interpolation of the fitted channels (E1, E5 are exact at every node)"},
        "validation": validation,
    }


def run(out_dir: Path, n: int = 63, stride: int = 2, alpha_power: float = 2.0, seed: int = 12,
        moments_cache: Path | None = None, fit_cache: Path | None = None, progress=print) -> dict:
    """The whole pipeline: moments, fit, table, validation; writes the two files into ``out_dir``.

    moments_cache (npz of E1, E5) and fit_cache (npy of the fit parameters) are reused when they
    exist and written when they do not, so that a rerun of the validation alone is cheap."""
    from relight.ltc import table_from_arrays

    alpha, mu = grid_nodes(n, n, alpha_power)
    if moments_cache is not None and moments_cache.exists():
        d = np.load(moments_cache)
        if d["e1"].shape != (n, n) or not np.allclose(d["alpha"], alpha) or not np.allclose(d["mu"], mu):
            raise ValueError(f"{moments_cache}: grid does not match")
        e1, e5 = d["e1"], d["e5"]
    else:
        e1, e5 = moments_table(alpha, mu, progress)
        if moments_cache is not None:
            np.savez(moments_cache, alpha=alpha, mu=mu, e1=e1, e5=e5)
    if fit_cache is not None and fit_cache.exists():
        xs = np.load(fit_cache)
        if xs.shape != (n, n, 4):
            raise ValueError(f"{fit_cache}: grid does not match")
    else:
        xs = fit_table(alpha, mu, e1, stride=stride, progress=progress)
        if fit_cache is not None:
            np.save(fit_cache, xs)
    payload = np.concatenate([minv_channels(xs, mu, stride), e1[..., None], e5[..., None]], axis=-1)
    meta = build_meta(n, n, alpha_power, stride, None)
    # validate what the runtimes will read: the float32-rounded payload
    table = table_from_arrays(payload.astype("<f4"), meta)
    val = validate(table, seed=seed, progress=progress)
    val["method"] = (
        f"lights per (s, mu) cell: {VALIDATION_LIGHTS} from validation_polygons (rects and discs at distance 1, "
        "angular radius {0.1, 0.5, 1, 3} x lobe width or {0.3, 1.0} rad, centred on the mirror direction rotated by "
        "{0, 0.5, 1, 2, 4} lobe widths or uniform in the hemisphere, planes tilted up to 60 deg; discs as "
        f"{DISC_REF_K}-gons), numpy seed {seed}; s in {list(VALIDATION_S)}, mu_o in {list(VALIDATION_MU)} (off-node "
        "values included). exact = adaptive cubature of the true lobe over the light clipped by n.w >= 0 "
        "(ltc_fit.lobe_polygon_quadrature, rtol 1e-7); approx = relight.ltc.ltc_polygon_integral with this table "
        "(float32 payload, bilinear lookup). I1: int_P f dw against E1; I5: int_P f (1-h.w_i)^5 dw against E5. "
        f"relErrorSignificant = |approx - exact| / exact over lights with exact >= {SIGNIFICANT:g} E; "
        "errorOverE = |approx - exact| / E over all lights. disc.byK: |X(K-gon) - X(ref-gon)| / X(ref-gon) for "
        "X = LTC integral and Lambert IB1, significant discs only. specR0: the specular integral "
        f"R0 I1 + (1-R0) I5 with R0 = {SPEC_R0:g} against R0 E1 + (1-R0) E5 (what an image sees). ib3: IB3 ~ IB1 (1 - phi(w_F)) against the "
        "cubature of int_P (1-phi) cos_i dw; relError over lights with IB3 >= 1e-2 IB1. moments: the table's "
        f"bilinear E1, E5 vs lobe_moments at {MOMENT_POINTS} random (s, mu_o) (s log-uniform in [1, 1e6], every "
        "8th uniform in [0, 1]; mu_o uniform in [0, 1]), E1RelError = |dE1|/E1, E5ErrorOverE1 = |dE5|/E1.")
    meta = build_meta(n, n, alpha_power, stride, val)
    write_table(out_dir, payload, meta)
    return meta


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="relight ltc-fit", description=__doc__.splitlines()[0])
    add_arguments(ap)
    a = ap.parse_args(argv)
    return run_args(a)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("-o", "--output", required=True, help="folder for ltc_relight_1.json and ltc_relight_1.f32")
    ap.add_argument("--nodes", type=int, default=63, help="grid nodes per axis")
    ap.add_argument("--stride", type=int, default=2, help="fit M^-1 at every stride-th node (it must divide nodes-1)")
    ap.add_argument("--alpha-power", type=float, default=2.0, help="exponent p of the alpha axis")
    ap.add_argument("--seed", type=int, default=12, help="seed of the validation lights")
    ap.add_argument("--moments-cache", default=None, help="npz to reuse / store E1, E5 of the grid")
    ap.add_argument("--fit-cache", default=None, help="npy to reuse / store the fit parameters of the grid")


def run_args(a: argparse.Namespace) -> int:
    t0 = time.time()

    def progress(msg: str) -> None:
        print(f"[{time.time() - t0:7.0f} s] {msg}", flush=True)

    meta = run(Path(a.output), n=a.nodes, stride=a.stride, alpha_power=a.alpha_power, seed=a.seed,
               moments_cache=Path(a.moments_cache) if a.moments_cache else None,
               fit_cache=Path(a.fit_cache) if a.fit_cache else None, progress=progress)
    v = meta["validation"]["all"]["I1"]
    print(f"wrote {a.output}: I1 rel error (significant) max {v['relErrorSignificant']['max']:.4g} "
          f"mean {v['relErrorSignificant']['mean']:.4g}; error/E1 max {v['errorOverE']['max']:.4g}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
