"""The shading math of spec/shading.md as torch functions (one code path for CPU and CUDA).

Everything here works on flat batches. Shapes: ``m`` shading subsamples, ``k`` light samples.
All float tensors are float32 on the renderer's device unless stated otherwise.

The per-(subsample, sample) work is factored so that nothing that a Look can change cheaply is
inside it. For one light and one subsample the spec's sum (§11, stable form) is

    L_o = (A/N) L_e * sum_k chi_k [ r * F * D * G' * cos_l / dist^2
                                    + rho/pi * (1 - r F) * cos_i * cos_l / dist^2 ]

with F = R0 + (1 - R0) phi, phi = (1 - h.w_i)^5, D = (s + 2)/(2 pi) * (n.h)^s and
G' = min(1/(4 n.w_o), n.h / (2 w_o.h), (n.h)(n.w_i) / (2 (w_o.h)(n.w_o))). Writing
Ws = (n.h)^s G' cos_l / dist^2 and Wd = cos_i cos_l / dist^2, the four sums

    A1 = sum chi Ws,  A2 = sum chi phi Ws,  B1 = sum chi Wd,  B3 = sum chi (1 - phi) Wd

give the exact result for *any* rho, r, R0 and light multipliers:

    L_o = (A/N) L_e * [ r (s+2)/(2 pi) (R0 A1 + (1 - R0) A2) + rho/pi ((1 - r) B1 + r (1 - R0) B3) ]

(using 1 - rF = (1 - r) + r (1 - R0)(1 - phi); every term is a sum of non-negative parts, so no
cancellation). They depend only on the geometry, the visibility, the perturbed normal n and the
shininess s: :func:`pair_sums` computes them, :func:`combine` applies material and light.
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "LIGHT_COLUMNS",
    "SUB_COLUMNS",
    "SAMPLE_ROWS",
    "DIST_GUARD_REL",
    "pair_sums",
    "pair_sums_ratio",
    "pair_sums_grouped",
    "GEO_COLUMNS",
    "MEMBER_COLUMNS",
    "combine_weights",
    "tangent_frame",
    "sample_bilinear_repeat",
    "perturb_normals",
]

#: Columns of the light-dependent per-subsample input of :func:`pair_sums` (float32 [m, 4]).
LIGHT_COLUMNS = (
    "x'x", "x'y", "x'z",  # position relative to the light's centre (x - c_l), camera-relative axes
    "nlx",  # n_l . (x - c_l): signed distance of x from the light's plane (cos_l = (nlx - nly)/dist)
)
#: Columns of the light-independent per-subsample input of :func:`pair_sums` (float32 [m, 12]).
SUB_COLUMNS = (
    "nx", "ny", "nz",  # perturbed unit normal n
    "Nx", "Ny", "Nz",  # stored unit normal N^
    "wox", "woy", "woz",  # unit direction to the camera, w_o = normalize(-x)
    "nwo",  # n . w_o
    "inv_nwo",  # 1 / (n . w_o) where n . w_o > 0, else 0 (f_spec = 0 there, §10)
    "xx",  # |x|^2, x camera-relative (distance guard, §15.3)
)
#: Rows of the per-sample input of :func:`pair_sums` (float32 [5, k]).
SAMPLE_ROWS = (
    "y'x", "y'y", "y'z",  # sample position relative to the light's centre, y_{l,k} - c_l
    "yy",  # |y_{l,k}|^2, camera-relative (distance guard)
    "nly",  # n_l . (y - c_l): 0 up to rounding; +inf marks a padding sample (never contributes)
)
#: §11 / §15.3: a sample closer than this times max(|x|, |y|) contributes nothing.
DIST_GUARD_REL = 1e-12


def pair_sums(xl: torch.Tensor, sub: torch.Tensor, smp: torch.Tensor, shininess: torch.Tensor,
              words: torch.Tensor | None = None, bits: torch.Tensor | None = None) -> torch.Tensor:
    """The four per-subsample sums A1, A2, B1, B3 over one chunk of one light's samples.

    Args:
        xl: float32 [m, 4], columns :data:`LIGHT_COLUMNS` (for this light).
        sub: float32 [m, 12], columns :data:`SUB_COLUMNS`.
        smp: float32 [5, k], rows :data:`SAMPLE_ROWS`.
        shininess: float32 0-d tensor, the surface's s (a tensor so a compiled kernel does not
            specialise on its value).
        words: int32 [m, K] the pool words of the subsamples (mixed pages), or None where every
            sample is visible (lit pages; occluded pages are never passed in).
        bits: int32 [k] the light-sample index of each column of ``smp`` (with ``words``): V is
            bit ``bits % 32`` of word ``bits // 32`` (bundle.md §6.5).

    Returns:
        float32 [m, 4]: (A1, A2, B1, B3), see the module docstring.

    Pure element-wise work plus four reductions over k, so ``torch.compile`` fuses it into one
    loop. The conditions of chi come first (§15.7); vectorised, the BRDF terms are still evaluated
    for every pair, and each summed term is selected with ``torch.where`` after its last product,
    so values of non-contributing pairs (inf or NaN: dist = 0, log of a negative n.h) never reach
    the sums.
    """
    ok, ws, wd, phi = _pair_terms(xl, sub, smp, shininess)
    if words is not None and bits is not None:
        ok = ok & _visible(words, bits)
    # Select with where *after* every product: for a dropped pair any factor may be inf or NaN
    # (dist = 0: inv = inf), and 0 * NaN would leak into the sums.
    zero = torch.zeros((), dtype=ws.dtype, device=ws.device)
    return torch.stack([torch.where(ok, ws, zero).sum(1), torch.where(ok, ws * phi, zero).sum(1),
                        torch.where(ok, wd, zero).sum(1), torch.where(ok, wd * (1.0 - phi), zero).sum(1)], dim=1)


def _visible(words: torch.Tensor, bits: torch.Tensor) -> torch.Tensor:
    """bool [m, k]: V of each (row, sample): bit ``bits % 32`` of word ``bits // 32`` (bundle.md §6.5)."""
    w = words[:, (bits >> 5).long()]
    return ((w >> (bits & 31)) & 1) != 0


def pair_sums_ratio(xl: torch.Tensor, sub: torch.Tensor, smp: torch.Tensor, shininess: torch.Tensor,
                    words: torch.Tensor, bits: torch.Tensor) -> torch.Tensor:
    """The sums of the ratio estimator (spec/analytic.md) over one chunk of one light's samples, in
    one pass: (A1 with V, A1 without V, B1 with V, B1 without V, number of samples with V = 1).

    Args as :func:`pair_sums` (``words`` and ``bits`` required: mixed pages); ``shininess`` may be
    float32 [m, 1] (a per-subsample s'). Returns float32 [m, 5]. The sums with V equal
    pair_sums(..., words, bits)[:, (0, 2)] and those without V pair_sums(...)[:, (0, 2)] exactly
    (the same terms, selected and summed in the same order)."""
    ok, ws, wd, _ = _pair_terms(xl, sub, smp, shininess)
    vis = _visible(words, bits)
    okv = ok & vis
    zero = torch.zeros((), dtype=ws.dtype, device=ws.device)
    return torch.stack([torch.where(okv, ws, zero).sum(1), torch.where(ok, ws, zero).sum(1),
                        torch.where(okv, wd, zero).sum(1), torch.where(ok, wd, zero).sum(1),
                        vis.to(ws.dtype).sum(1)], dim=1)


def _pair_terms(xl: torch.Tensor, sub: torch.Tensor, smp: torch.Tensor,
                shininess: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The per-pair terms of :func:`pair_sums` without V: (chi without V, Ws, Wd, phi), each [m, k];
    Ws, Wd and phi are meaningful only where chi holds (elsewhere they may be inf or NaN)."""
    xpx, xpy, xpz = xl[:, 0:1], xl[:, 1:2], xl[:, 2:3]
    dx = smp[0:1] - xpx
    dy = smp[1:2] - xpy
    dz = smp[2:3] - xpz
    dist2 = dx * dx + dy * dy + dz * dz
    a = sub[:, 0:1] * dx + sub[:, 1:2] * dy + sub[:, 2:3] * dz  # n . d  = dist cos_i
    g = sub[:, 3:4] * dx + sub[:, 4:5] * dy + sub[:, 5:6] * dz  # N^ . d
    b = xl[:, 3:4] - smp[4:5]  # -(n_l . d) = dist cos_l
    # chi: V, cos_i > 0, N^.w_i > 0, cos_l > 0, and the distance guard (signs of the unnormalised
    # dot products equal those of the cosines: dist > 0 is part of the guard).
    guard2 = (DIST_GUARD_REL * DIST_GUARD_REL) * torch.maximum(sub[:, 11:12], smp[3:4])
    ok = (a > 0) & (g > 0) & (b > 0) & (dist2 > 0) & (dist2 >= guard2)
    inv = torch.rsqrt(dist2)
    cos_i = a * inv
    # h = (w_i + w_o) / |w_i + w_o| from its components: at grazing view and light w_i ~ -w_o, and
    # |w_i + w_o|^2 = 2 (1 + w_i.w_o) would cancel to a few ulps; the components keep it to
    # ~2^-24 / |w_i + w_o| relative. With t = 1 / |w_i + w_o|:
    # n.h = (cos_i + n.w_o) t, and h.w_i = w_o.h = |w_i + w_o| / 2 (both exact identities).
    hx = dx * inv + sub[:, 6:7]
    hy = dy * inv + sub[:, 7:8]
    hz = dz * inv + sub[:, 8:9]
    hh = hx * hx + hy * hy + hz * hz
    # hh > 0 whenever cos_i > 0 and n.w_o > 0 (§15.4); where n.w_o <= 0 it may vanish, and the
    # pair (f_spec = 0, and h undefined for F) is dropped: its cos_i is then ~0 as well.
    ok = ok & (hh > 0)
    t = torch.rsqrt(hh)
    hw = 0.5 * hh * t
    # n.h <= 1 holds exactly for unit vectors; the clamp only undoes rounding so that (n.h)^s
    # cannot overflow for huge s (it changes no value beyond float32 rounding).
    nh = torch.clamp((cos_i + sub[:, 9:10]) * t, max=1.0)
    om = 1.0 - hw
    om2 = om * om
    phi = om2 * om2 * om  # (1 - h.w_i)^5 (Schlick)
    # §15.5: (n.h)^s = exp(s log(n.h)) for n.h > 0, else 0 (no pow of negatives, no 0^0).
    d_pow = torch.where(nh > 0, torch.exp(shininess * torch.log(nh)), 0.0)
    inv_nwo = sub[:, 10:11]
    # G' of the stable form: min(1/(4 n.w_o), n.h/(2 w_o.h) * min(1, cos_i/n.w_o)), with
    # 2 w_o.h = 1/t; inv_nwo = 0 where n.w_o <= 0 makes it 0 (f_spec = 0 there).
    g_st = torch.minimum(0.25 * inv_nwo, nh * t * torch.clamp(cos_i * inv_nwo, max=1.0))
    w_l = (b * inv) * (inv * inv)  # cos_l / dist^2 (bounded: cos_l <= 1, dist^2 >= the guard)
    ws = (d_pow * g_st) * w_l
    wd = cos_i * w_l
    return ok, ws, wd, phi


#: Columns of the per-geometry-subsample input of :func:`pair_sums_grouped` (float32 [g, 7]).
GEO_COLUMNS = (
    "Nx", "Ny", "Nz",  # stored unit normal N^
    "wox", "woy", "woz",  # w_o = normalize(-x)
    "xx",  # |x|^2 (distance guard)
)
#: Columns of the per-member input of :func:`pair_sums_grouped` (float32 [g, R, 5]); a member is one
#: shading subsample of the geometry subsample; an absent member has all five columns 0.
MEMBER_COLUMNS = ("nx", "ny", "nz", "nwo", "inv_nwo")


def pair_sums_grouped(xl: torch.Tensor, geo: torch.Tensor, mem: torch.Tensor, smp: torch.Tensor,
                      shininess: torch.Tensor, words: torch.Tensor | None = None,
                      bits: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`pair_sums` for geometry subsamples that each carry R shading subsamples (ssUV > ssGeometry).

    The members of a group share the position, N^, w_o and the visibility, so everything that
    depends only on them is computed once per (geometry subsample, sample): d, dist, the guard, V,
    N^.w_i, cos_l / dist^2, the half vector h = w_i + w_o and with it h.w_i and Schlick's phi. Per
    (member, sample) remain cos_i = n.w_i, n.h, (n.h)^s and G'.

    Args:
        xl: float32 [g, 4], :data:`LIGHT_COLUMNS`.
        geo: float32 [g, 7], :data:`GEO_COLUMNS`.
        mem: float32 [g, R, 5], :data:`MEMBER_COLUMNS` (absent members: zeros, so cos_i = 0 and
            they contribute nothing).
        smp, shininess, words, bits: as for :func:`pair_sums`.

    Returns:
        float32 [g, R, 4]: (A1, A2, B1, B3) per member.

    Rounding differs from :func:`pair_sums` only in cos_i = n.(d / dist) instead of (n.d) / dist
    (one float32 rounding of each product).
    """
    xpx, xpy, xpz = xl[:, 0:1], xl[:, 1:2], xl[:, 2:3]
    dx = smp[0:1] - xpx
    dy = smp[1:2] - xpy
    dz = smp[2:3] - xpz
    dist2 = dx * dx + dy * dy + dz * dz
    g = geo[:, 0:1] * dx + geo[:, 1:2] * dy + geo[:, 2:3] * dz  # N^ . d
    b = xl[:, 3:4] - smp[4:5]  # dist cos_l
    guard2 = (DIST_GUARD_REL * DIST_GUARD_REL) * torch.maximum(geo[:, 6:7], smp[3:4])
    ok_g = (g > 0) & (b > 0) & (dist2 > 0) & (dist2 >= guard2)
    if words is not None and bits is not None:
        w = words[:, (bits >> 5).long()]
        ok_g = ok_g & (((w >> (bits & 31)) & 1) != 0)
    inv = torch.rsqrt(dist2)
    wix, wiy, wiz = dx * inv, dy * inv, dz * inv
    hx = wix + geo[:, 3:4]
    hy = wiy + geo[:, 4:5]
    hz = wiz + geo[:, 5:6]
    hh = hx * hx + hy * hy + hz * hz
    ok_g = ok_g & (hh > 0)
    t = torch.rsqrt(hh)
    hw = 0.5 * hh * t
    om = 1.0 - hw
    om2 = om * om
    phi = om2 * om2 * om
    w_l = (b * inv) * (inv * inv)
    zero = torch.zeros((), dtype=w_l.dtype, device=w_l.device)
    out = []
    # One pass per member over the shared [g, k] terms: R is a static size, so torch.compile fuses
    # the members into one loop that computes the shared part once per pair (a broadcast over an R
    # axis is fused member-major instead, recomputing it).
    for r in range(int(mem.shape[1])):
        m = mem[:, r]
        cos_i = m[:, 0:1] * wix + m[:, 1:2] * wiy + m[:, 2:3] * wiz
        ok = ok_g & (cos_i > 0)
        nh = torch.clamp((cos_i + m[:, 3:4]) * t, max=1.0)
        d_pow = torch.where(nh > 0, torch.exp(shininess * torch.log(nh)), 0.0)
        inv_nwo = m[:, 4:5]
        g_st = torch.minimum(0.25 * inv_nwo, nh * t * torch.clamp(cos_i * inv_nwo, max=1.0))
        ws = (d_pow * g_st) * w_l
        wd = cos_i * w_l
        out.append(torch.stack([torch.where(ok, ws, zero).sum(1), torch.where(ok, ws * phi, zero).sum(1),
                                torch.where(ok, wd, zero).sum(1), torch.where(ok, wd * (1.0 - phi), zero).sum(1)], dim=1))
    return torch.stack(out, dim=1)


def combine_weights(reflectivity: float, r0: float, shininess: float) -> tuple[float, float, float, float]:
    """Factors (c_A1, c_A2, c_B1, c_B3) with which the sums of :func:`pair_sums` enter L_o:
    ``spec = c_A1 A1 + c_A2 A2`` (grey) and ``diff = c_B1 B1 + c_B3 B3`` (times rho), so that
    ``L_o = (A/N) L_e (spec + rho diff)``. Computed in float64 (Python floats)."""
    r, s = float(reflectivity), float(shininess)
    ds = r * (s + 2.0) / (2.0 * math.pi)  # r (s+2)/(2 pi), computed directly (§15.5)
    return ds * r0, ds * (1.0 - r0), (1.0 - r) / math.pi, r * (1.0 - r0) / math.pi


def tangent_frame(N: torch.Tensor, T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """§3: unit normal N^ and Gram-Schmidt tangent T' from stored N, T (float32 [m, 3]).
    Returns (N^, T'), float32 [m, 3] each. Rules RB-GB-005..007 keep both well defined."""
    Nh = N / torch.linalg.vector_norm(N, dim=-1, keepdim=True)
    Tp = T - (Nh * T).sum(-1, keepdim=True) * Nh
    Tp = Tp / torch.linalg.vector_norm(Tp, dim=-1, keepdim=True)
    return Nh, Tp


def _unit_or(v: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
    """normalize(v) where |v| > 0 and every component is finite, else ``fallback`` (§6, §8, §15.6)."""
    ln = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    good = torch.isfinite(v).all(dim=-1, keepdim=True) & torch.isfinite(ln) & (ln > 0)
    return torch.where(good, v / torch.where(good, ln, torch.ones_like(ln)), fallback)


def sample_bilinear_repeat(tex: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """§5: bilinear filtering between texel centres with repeat wrap.

    Args:
        tex: float32 [Ht, Wt, 3] per-texel unit vectors, row 0 = top of the image.
        uv: float64 [m, 2] transformed coordinates u' (float64 so that the texel index and the
            fraction are exact even for UVs of many repeats).

    Returns:
        float32 [m, 3], the filtered (not yet renormalised) vector.
    """
    ht, wt = int(tex.shape[0]), int(tex.shape[1])
    xi = uv[:, 0] * wt - 0.5
    eta = (1.0 - uv[:, 1]) * ht - 0.5
    i0 = torch.floor(xi)
    j0 = torch.floor(eta)
    fx = (xi - i0).to(torch.float32)[:, None]
    fy = (eta - j0).to(torch.float32)[:, None]
    i0 = torch.remainder(i0.to(torch.int64), wt)
    j0 = torch.remainder(j0.to(torch.int64), ht)
    i1 = torch.remainder(i0 + 1, wt)
    j1 = torch.remainder(j0 + 1, ht)
    flat = tex.reshape(-1, tex.shape[-1])
    t00 = flat[j0 * wt + i0]
    t10 = flat[j0 * wt + i1]
    t01 = flat[j1 * wt + i0]
    t11 = flat[j1 * wt + i1]
    return ((1 - fx) * (1 - fy)) * t00 + (fx * (1 - fy)) * t10 + ((1 - fx) * fy) * t01 + (fx * fy) * t11


def perturb_normals(tex: torch.Tensor, uv: torch.Tensor, Nh: torch.Tensor, Tp: torch.Tensor,
                    scale: tuple[float, float], rotation_deg: float, offset: tuple[float, float]) -> torch.Tensor:
    """§4, §5, §8: the perturbed shading normal n of subsamples whose material binds a map.

    Args:
        tex: float32 [Ht, Wt, 3] decoded texel normals (§6, or §7 for height maps).
        uv: float32 [m, 2] stored (u, v); the transform is applied in float64.
        Nh, Tp: float32 [m, 3] frame from :func:`tangent_frame`.
        scale, rotation_deg, offset: the UV transform (a, theta in degrees, o).

    Returns:
        float32 [m, 3] unit n; N^ where the combination of §8 step 3 degenerates (§15.6).
    """
    # §4: reduce the angle exactly (fmod is exact) before converting: a huge finite angle would
    # overflow theta * pi / 180 (math domain error) or lose every bit of its fraction.
    th = math.fmod(float(rotation_deg), 360.0) * math.pi / 180.0
    c, s = math.cos(th), math.sin(th)
    u = uv.to(torch.float64)
    su = u[:, 0] * float(scale[0])
    sv = u[:, 1] * float(scale[1])
    up = torch.stack([c * su - s * sv + float(offset[0]), s * su + c * sv + float(offset[1])], dim=1)
    m = sample_bilinear_repeat(tex, up)
    z = torch.zeros_like(m)
    z[:, 2] = 1.0
    m = _unit_or(m, z)
    # §8 step 2: rotate the tangent-space xy by -theta.
    mx = m[:, 0:1] * c + m[:, 1:2] * s
    my = -m[:, 0:1] * s + m[:, 1:2] * c
    B = torch.linalg.cross(Nh, Tp, dim=-1)
    n = mx * Tp + my * B + m[:, 2:3] * Nh
    return _unit_or(n, Nh)
