"""The analytic estimator, prefiltering and shading cells of the torch renderer (spec/analytic.md).

Fast paths against slow references: the segment-list polygon integrals (relight.render.analytic)
against relight.ltc's numpy references (Sutherland-Hodgman clipping, Lambert's formula, the LTC
integral) on random configurations; the one-pass ratio sums against two pair_sums calls; the
mip pyramid, footprint and shading cells against loops written out here; a cell render against the
full-rate render of a bundle whose subsamples were replaced by their cell's representative. The
ratio estimator's invariants (lit pages exactly 1, fully occluded exactly 0) and the analytic
estimator against Monte Carlo with many samples on an unshadowed room.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
import torch

import relight
from relight import ltc
from relight.cli import main
from relight.model import PAGE_LIT, PAGE_MIXED, PAGE_OCCLUDED, LightVisibility
from relight.render import Renderer
from relight.render import analytic as A
from relight.render import prefilter as PF
from relight.render.renderer import InvalidRequest
from relight.render.shading import pair_sums, pair_sums_ratio, perturb_normals
from relight.synthetic import make_room

#: float64 fast path vs the float64 references: the same quantity computed two ways (segment
#: clipping with exact k scaling vs Sutherland-Hodgman and normalised vertices). Measured over 200
#: random configurations: relative error <= 6.1e-13 on values above 1e-3 of their scale (below),
#: absolute error <= 8.3e-16 of the scale; the bounds leave >= 100x.
F64_REL = 1e-10
#: ... absolute part, relative to the integral's scale: the light's angular perimeter
#: sum_e theta_e (every edge term is at most that), in LTC space for the A slots.
F64_ABS = 1e-13
#: float32 fast path vs the float64 references, relative part: each edge term theta_e u_e carries
#: a few float32 roundings (~2^-24 * 4 = 2.4e-7 relative), and the sum over the edges cancels
#: (the result is smaller than the terms by the light's angular size, or by cos_i at grazing
#: light); measured worst 1.3e-4 relative to (|value| + 1e-3 scale).
F32_REL = 1e-4
#: ... absolute part, relative to the scale (angular perimeter): a sliver left by clipping is a sum
#: of nearly cancelling edge and chord terms, so its absolute error is that of the terms,
#: ~2^-24 x (a few) x theta. Measured worst 3.4e-7 x scale; 2e-6 leaves 6x. With both parts the
#: measured worst error is 0.07 of the bound.
F32_ABS = 2e-6


def _rotation(rng: np.random.Generator, mirror: bool) -> np.ndarray:
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.linalg.det(q))
    return q @ np.diag([1.0, 1.0, -1.0]) if mirror else q


def _random_table(rng: np.random.Generator) -> ltc.LtcTable:
    """A table with random (but det > 0) M^-1 and E values: exercises the mapping of the segments
    by Q and its cofactor much harder than a fitted table."""
    na, nm = 6, 7
    pay = np.zeros((na, nm, 6), np.float32)
    pay[..., 0] = 0.5 + rng.random((na, nm))
    pay[..., 1] = 0.6 * rng.standard_normal((na, nm))
    pay[..., 2] = 0.3 * rng.standard_normal((na, nm))
    pay[..., 3] = 0.5 + rng.random((na, nm))
    bad = pay[..., 0] * pay[..., 3] - pay[..., 1] * pay[..., 2] < 0.1
    pay[..., 2] = np.where(bad, 0.0, pay[..., 2])  # det(M^-1) > 0, as a fitted table has
    pay[..., 4] = 0.5 + rng.random((na, nm))
    pay[..., 5] = 0.2 * rng.random((na, nm))
    return ltc.table_from_arrays(pay, {"version": 1, "grid": {"nAlpha": na, "nMu": nm, "alphaPower": 2.0,
                                                              "alphaMin": 0.01}})


def _configuration(rng: np.random.Generator, trial: int, m: int, dtype: torch.dtype):
    """One light (rect or disc, random pose, mirrored half the time) and m random shading points:
    N^ towards the light mostly, n tilted from N^ (so both clips happen), w_o above n."""
    shape = "disk" if trial % 2 else "rect"
    M = np.eye(4)
    M[:3, :3] = _rotation(rng, mirror=trial % 4 >= 2) * (0.3 + rng.random())
    M[:3, 3] = rng.standard_normal(3) * 2
    poly = A.light_polygon(shape, 0.1 + rng.random(), 0.1 + rng.random(), 0.1 + rng.random(), M,
                           torch.device("cpu"), dtype=dtype)
    c_l = M[:3, 3]
    n_l = M[:3, :3] @ np.array([0.0, 0.0, -1.0])
    n_l /= np.linalg.norm(n_l)
    x = c_l + rng.standard_normal((m, 3)) * 1.5
    Nh = rng.standard_normal((m, 3))
    Nh /= np.linalg.norm(Nh, axis=1, keepdims=True)
    Nh = np.where(((c_l - x) * Nh).sum(1, keepdims=True) < 0, -Nh, Nh)
    n = Nh + 0.4 * rng.standard_normal((m, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    wo = rng.standard_normal((m, 3))
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    wo = np.where((wo * n).sum(1, keepdims=True) < 0, -wo, wo)
    X = x - c_l
    nwo = (n * wo).sum(1)
    xl = np.c_[X, X @ n_l]
    sub = np.c_[n, Nh, wo, nwo, 1 / nwo, (x * x).sum(1)]
    return poly, X, xl, sub, n, Nh, wo


def _perimeter(P: np.ndarray) -> float:
    """sum_e theta_e of the polygon P [K, 3] seen from the origin (float64)."""
    v = P / np.linalg.norm(P, axis=1, keepdims=True)
    w = np.roll(v, -1, axis=0)
    return float(np.arctan2(np.linalg.norm(np.cross(v, w), axis=1), (v * w).sum(1)).sum())


def _compare_polygon_integrals(dtype: torch.dtype, rel: float, abs_: float, trials: int) -> float:
    rng = np.random.default_rng(7)
    worst = 0.0
    for trial in range(trials):
        table = load_table() if trial % 3 == 0 else _random_table(rng)
        lt = A.LtcTensors.from_table(table, torch.device("cpu"))
        lt.grid = lt.grid.to(dtype)
        poly, X, xl, sub, n, Nh, wo = _configuration(rng, trial, 24, dtype)
        s = float(rng.choice([0.0, 3.0, 50.0, 1000.0, 1e5]))
        out = A.analytic_sums(poly, torch.tensor(xl, dtype=dtype), torch.tensor(sub, dtype=dtype),
                              torch.tensor(s, dtype=dtype), s, lt).double().numpy()
        off = poly.offsets.double().numpy()
        for i in range(len(xl)):
            P = off - X[i]
            if xl[i, 3] <= 0:
                ref = np.zeros(4)
            else:
                ia = ltc.ltc_polygon_integral(P, n[i], wo[i], s, Nh[i], table) * 2 * math.pi / (s + 2)
                ref = np.array([ia[0], ia[1], ltc.lambert_polygon_integral(P, n[i], Nh[i]),
                                ltc.ib3_approximation(P, n[i], wo[i], Nh[i])])
            # the LTC integral's scale: E / horizon * 2 pi / (s + 2) times the perimeter in LTC space
            lk = ltc.lookup(s, min(max(float(sub[i, 9]), 0.0), 1.0), table)
            loc = P @ ltc.local_frame(n[i], wo[i]).T @ lk.minv.T
            scale_a = max(float(lk.e1), float(lk.e5)) / float(lk.horizon) * 2 * math.pi / (s + 2) * _perimeter(loc)
            scale = np.nan_to_num(np.array([scale_a, scale_a, _perimeter(P), _perimeter(P)]))
            err = np.abs(out[i] - ref)
            bound = rel * np.abs(ref) + abs_ * scale
            assert (err <= bound).all(), (trial, i, s, out[i], ref, err / np.maximum(scale, 1e-300))
            worst = max(worst, float((err / np.maximum(bound, 1e-300)).max()))
    return worst


_TABLE: list = []


def load_table() -> ltc.LtcTable:
    if not _TABLE:
        _TABLE.append(ltc.load_ltc_table())
    return _TABLE[0]


def test_polygon_integrals_in_float64_equal_the_references() -> None:
    """The algorithm: segment-list clipping (no compaction, exact k scaling, chords appended), the
    cofactor mapping of great-circle normals into LTC space, the vertex winding for mirrored
    transforms, the row classes (no clipping where every vertex is above every plane) -- all
    exact, so in float64 the fast path equals Sutherland-Hodgman + the edge formula."""
    _compare_polygon_integrals(torch.float64, F64_REL, F64_ABS, 60)


def test_polygon_integrals_in_float32_are_within_rounding_of_the_references() -> None:
    _compare_polygon_integrals(torch.float32, F32_REL, F32_ABS, 60)


#: A light seen at an angle delta ~ 1e-5 rad, computed in float64 rows (analytic.FLOAT64_BELOW_ANGLE),
#: against the small-light limit IB1 = A cos_i cos_l / d^2, whose own relative error is
#: O(delta^2) ~ 1e-10 (relight.ltc's reference normalises the vertices and so loses ~2^-53 / delta^2
#: ~ 1e-6 here; the fast path keeps the edge normals exact). In float64 the two agree to 3e-11;
#: the result is returned in float32 (rounding 2^-24 = 6e-8), so 2e-7; the float32 path is off by
#: ~1e-3 here (~2^-24 / delta) and fails it.
TINY_LIGHT_REL = 2e-7


def test_tiny_light_rows_are_integrated_in_float64() -> None:
    rng = np.random.default_rng(11)
    lt = A.LtcTensors.from_table(_random_table(rng), torch.device("cpu"))
    M = np.eye(4)
    M[:3, :3] = _rotation(rng, mirror=False)
    M[:3, 3] = [0.3, 2.0, -1.0]
    n_l = M[:3, :3] @ np.array([0.0, 0.0, -1.0])
    for shape, area in (("disk", math.pi * 1e-10), ("rect", 2e-10)):
        poly = A.light_polygon(shape, 1e-5, 2e-5, 1e-5, M, torch.device("cpu"))
        x = M[:3, 3] + n_l * 1.5 + rng.standard_normal((16, 3)) * 0.4  # on the emitting side
        X = x - M[:3, 3]
        d = np.linalg.norm(X, axis=1)
        Nh = -X / d[:, None] + 0.3 * rng.standard_normal((16, 3))
        Nh /= np.linalg.norm(Nh, axis=1, keepdims=True)
        wo = -x / np.linalg.norm(x, axis=1, keepdims=True)
        nwo = (Nh * wo).sum(1)
        sub = np.c_[Nh, Nh, wo, nwo, 1 / nwo, (x * x).sum(1)]
        xl64 = torch.tensor(np.c_[X, X @ n_l])
        out = A.analytic_sums(poly, xl64.float(), torch.tensor(sub, dtype=torch.float32), torch.tensor(10.0), 10.0, lt,
                              xl64=xl64).double().numpy()
        n32 = torch.tensor(sub[:, :3], dtype=torch.float32).double().numpy()  # the normal the kernel saw
        ref = area * ((X / d[:, None]) @ n_l) * ((-X / d[:, None]) * n32).sum(1) / d ** 2
        assert (ref > 0).all()
        np.testing.assert_allclose(out[:, 2], ref, rtol=TINY_LIGHT_REL, atol=0)


def test_disc_polygon_is_the_regular_kgon_of_the_disc_area() -> None:
    M = np.eye(4)
    M[:3, :3] = np.diag([2.0, 2.0, 2.0])
    poly = A.light_polygon("disk", 0.5, 0, 0, M, torch.device("cpu"), dtype=torch.float64)
    v = poly.offsets.numpy()
    assert v.shape == (A.DISC_POLYGON_VERTICES, 3) and np.all(v[:, 2] == 0)
    area = 0.5 * np.abs(np.cross(v, np.roll(v, -1, 0))[:, 2].sum())
    assert area == pytest.approx(math.pi * 1.0 ** 2, rel=1e-12)  # radius 0.5 scaled by 2
    local = ltc.disc_polygon_local(0.5, A.DISC_POLYGON_VERTICES) * 2.0
    assert {tuple(np.round(p, 12)) for p in v[:, :2]} == {tuple(np.round(p, 12)) for p in local}


# ----------------------------------------------------------------------------------------- ratio
def test_ratio_sums_are_pair_sums_with_and_without_visibility() -> None:
    rng = np.random.default_rng(3)
    m, k = 40, 70
    xl = torch.tensor(np.c_[rng.standard_normal((m, 3)), rng.random(m) + 0.1], dtype=torch.float32)
    n = rng.standard_normal((m, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    wo = rng.standard_normal((m, 3))
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    nwo = (n * wo).sum(1)
    sub = torch.tensor(np.c_[n, n, wo, nwo, np.where(nwo > 0, 1 / np.where(nwo > 0, nwo, 1), 0), rng.random(m) + 1],
                       dtype=torch.float32)
    smp = torch.tensor(np.r_[rng.standard_normal((3, k)) * 0.3, rng.random((1, k)) + 1, np.zeros((1, k))],
                       dtype=torch.float32)
    words = torch.tensor(rng.integers(-2 ** 31, 2 ** 31, (m, 3)), dtype=torch.int32)
    bits = torch.arange(k, dtype=torch.int32)
    for shin in (torch.tensor(20.0), torch.tensor(rng.random((m, 1)) * 100, dtype=torch.float32)):
        r = pair_sums_ratio(xl, sub, smp, shin, words, bits)
        with_v = pair_sums(xl, sub, smp, shin, words, bits)
        without = pair_sums(xl, sub, smp, shin)
        assert torch.equal(r[:, 0], with_v[:, 0]) and torch.equal(r[:, 2], with_v[:, 2])
        assert torch.equal(r[:, 1], without[:, 0]) and torch.equal(r[:, 3], without[:, 2])
        vis = ((words[:, (bits >> 5).long()] >> (bits & 31)) & 1).sum(1)
        assert torch.equal(r[:, 4], vis.to(torch.float32))
    rs, rd = A.ratio_factors(r, k)
    assert ((rs >= 0) & (rs <= 1 + 1e-6)).all() and ((rd >= 0) & (rd <= 1 + 1e-6)).all()
    for fill, want in ((-1, 1.0), (0, 0.0)):  # every bit 1 (padding bits too) / every bit 0
        rr = pair_sums_ratio(xl, sub, smp, torch.tensor(20.0), torch.full_like(words, fill), bits)
        rs, rd = A.ratio_factors(rr, k)
        assert (rs == want).all() and (rd == want).all()
    zero = torch.zeros(3, 5)
    zero[:, 4] = torch.tensor([0.0, 7.0, 70.0])
    rs, rd = A.ratio_factors(zero, 70)  # no contributing sample: the plain visible fraction
    assert rs.squeeze(1).tolist() == pytest.approx([0.0, 0.1, 1.0]) and torch.equal(rs, rd)


def _as_mixed(d, light: int, src_class: int, bit: int):
    """The bundle with every page of class ``src_class`` of one light turned into a mixed page
    whose N sample bits are all ``bit`` (padding bits 0)."""
    vis = d.visibility[light]
    n = d.lights[light].num_samples
    words = (n + 31) // 32
    row = np.zeros(words, np.uint32)
    if bit:
        for k in range(n):
            row[k // 32] |= np.uint32(1 << (k % 32))
    P = d.page_size
    cls = vis.page_class.copy()
    idx = vis.page_index.copy()
    pool = [vis.pool]
    sel = np.argwhere(cls == src_class)
    for t, (py, px) in enumerate(sel):
        cls[py, px] = PAGE_MIXED
        idx[py, px] = vis.pool.shape[0] + t
    pool.append(np.broadcast_to(row, (len(sel), P, P, words)).copy())
    new = list(d.visibility)
    new[light] = LightVisibility(cls, idx, np.concatenate(pool).astype(np.uint32))
    return replace(d, visibility=new), len(sel)


@pytest.fixture(scope="module")
def room_data():
    return make_room(width=24, height=32, ss_geometry=1, ss_uv=2, samples=40, page_size=2, rect_light=True)


def test_ratio_is_exactly_one_on_all_visible_and_zero_on_all_occluded_mixed_pages(room_data) -> None:
    """A mixed page whose bits are all 1 must shade exactly like a lit page (R = 1, however the
    samples fall), and one whose bits are all 0 like an occluded page (R = 0)."""
    look = {"relightLook": "1.0", "surfaces": {"Floor": {"shininess": 40, "reflectivity": 0.7}}}
    base = Renderer(room_data, estimator="analytic", threads=1).render(look)
    for src, bit in ((PAGE_LIT, 1), (PAGE_OCCLUDED, 0)):
        for light in (0, 1):
            d, count = _as_mixed(room_data, light, src, bit)
            assert count > 0
            r = Renderer(d, estimator="analytic", threads=1)
            img = r.render(look)
            assert r.stats.ratio_rows > 0
            if bit:  # the same rows in the same batches, times R = 1.0: bit for bit
                np.testing.assert_array_equal(img, base)
            else:
                # R = 0 removes the light exactly, but the other rows of a batch change: torch's
                # vectorised atan2 and the scalar one of a batch's tail elements differ by an ulp
                np.testing.assert_allclose(img, base, rtol=1e-6, atol=0)


# ------------------------------------------------------------------------------------ prefilter
def _slow_pyramid(t: np.ndarray) -> list[np.ndarray]:
    levels = [t]
    while levels[-1].shape[:2] != (1, 1):
        p = levels[-1]
        H, W = p.shape[:2]
        q = np.zeros((-(-H // 2), -(-W // 2), 3))
        for j in range(q.shape[0]):
            for i in range(q.shape[1]):
                q[j, i] = sum(p[(2 * j + b) % H, (2 * i + a) % W] for a in (0, 1) for b in (0, 1)) / 4
        levels.append(q)
    return levels


def _slow_bilinear(t: np.ndarray, u: float, v: float) -> np.ndarray:
    H, W = t.shape[:2]
    xi, eta = u * W - 0.5, (1 - v) * H - 0.5
    i0, j0 = math.floor(xi), math.floor(eta)
    fx, fy = xi - i0, eta - j0
    g = lambda i, j: t[j % H, i % W]  # noqa: E731
    return ((1 - fx) * (1 - fy) * g(i0, j0) + fx * (1 - fy) * g(i0 + 1, j0) + (1 - fx) * fy * g(i0, j0 + 1)
            + fx * fy * g(i0 + 1, j0 + 1))


def _unit_texels(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    t = rng.standard_normal((h, w, 3)) * [0.4, 0.4, 0.1] + [0, 0, 1]
    return t / np.linalg.norm(t, axis=-1, keepdims=True)


@pytest.mark.parametrize("h,w", [(5, 3), (1, 4), (8, 8), (7, 1)])
def test_mip_pyramid_and_trilinear_lookup_match_slow_references(h: int, w: int) -> None:
    rng = np.random.default_rng(h * 10 + w)
    t = _unit_texels(rng, h, w)
    pyr = PF.mip_pyramid(torch.tensor(t, dtype=torch.float32))
    slow = _slow_pyramid(t.astype(np.float32).astype(np.float64))
    slow[0] = slow[0] / np.linalg.norm(slow[0], axis=-1, keepdims=True)
    slow = _slow_pyramid(slow[0])
    assert pyr.top == len(slow) - 1
    for l, ref in enumerate(slow):
        np.testing.assert_allclose(pyr.level(l).numpy(), ref, rtol=0, atol=1e-15)
    uv = rng.random((30, 2)) * 4 - 2
    lam = rng.random(30) * (pyr.top + 0.5)
    got = PF.sample_trilinear(pyr, torch.tensor(uv), torch.tensor(lam)).numpy()
    for q in range(30):
        lm = min(lam[q], pyr.top)
        l0 = math.floor(lm)
        f = lm - l0
        ref = (1 - f) * _slow_bilinear(slow[l0], *uv[q]) + f * _slow_bilinear(slow[min(l0 + 1, pyr.top)], *uv[q])
        np.testing.assert_allclose(got[q], ref, rtol=0, atol=1e-14)


def test_toksvig() -> None:
    ln = torch.tensor([1.0, 0.999, 0.5, 0.0, 1.2], dtype=torch.float64)
    got = PF.toksvig(ln, 100.0).tolist()
    want = [100.0, 0.999 * 100 / (0.999 + 100 * 0.001), 0.5 * 100 / (0.5 + 50), 0.0, 100.0]
    assert got == pytest.approx(want, rel=1e-14)
    assert PF.toksvig(ln, 0.0).tolist() == [0.0] * 5


def test_prefiltered_lookup_below_one_texel_is_the_bilinear_lookup() -> None:
    """Footprint < 1 texel: lambda = 0, the trilinear lookup is §5's bilinear one, and the normal is
    perturb_normals' (float64 vs float32 arithmetic: 1e-6)."""
    rng = np.random.default_rng(4)
    tex = torch.tensor(_unit_texels(rng, 12, 10), dtype=torch.float32)
    m = 64
    N = torch.tensor(rng.standard_normal((m, 3)), dtype=torch.float32)
    N = N / N.norm(dim=1, keepdim=True)
    T = torch.tensor(rng.standard_normal((m, 3)), dtype=torch.float32)
    Tp = T - (N * T).sum(1, keepdim=True) * N
    Tp = Tp / Tp.norm(dim=1, keepdim=True)
    uv = torch.tensor(rng.random((m, 2)) * 3, dtype=torch.float32)
    uvt = ((2.0, 1.5), 30.0, (0.1, -0.2))
    # neighbours 1e-3 UV away: 1e-3 * 2 * 12 texels < 1
    nb = uv[:, None, :] + torch.tensor([[1e-3, 0], [-1e-3, 0], [0, 1e-3], [0, -1e-3]], dtype=torch.float32)
    ok = torch.ones(m, 4, dtype=torch.bool)
    pyr = PF.mip_pyramid(tex)
    lam = PF.footprint_lambda(uv, nb, ok, *uvt, 10, 12, 1.0, pyr.top)
    assert torch.equal(lam, torch.zeros(m, dtype=torch.float64))
    n_pf, length = PF.prefiltered_normals(pyr, uv, lam, N, Tp, *uvt)
    n_bl = perturb_normals(tex, uv, N, Tp, *uvt)
    assert (n_pf - n_bl).abs().max() < 1e-6
    assert ((length > 0.5) & (length <= 1)).all()
    # the renderer's tensor-parameter forms (compiled on request) give the same normals
    T = PF.uv_transform_tensor(*uvt, torch.device("cpu"))
    n_rows, s_rows = PF.prefilter_rows(pyr.texels, pyr.width, pyr.height, pyr.offset, uv, nb, ok, T, N, Tp,
                                       torch.tensor(50.0, dtype=torch.float64), 10, 12, 1.0)
    assert torch.equal(n_rows, n_pf) and torch.equal(s_rows[:, 0], PF.toksvig(length, 50.0).float())
    lvl0 = PF.mip_pyramid(tex, max_levels=1)
    assert lvl0.top == 0 and torch.equal(lvl0.texels, pyr.level(0).reshape(-1, 3))
    assert torch.equal(PF.bilinear_rows(lvl0.texels, lvl0.width, lvl0.height, lvl0.offset, uv, T, N, Tp), n_pf)


def test_footprint_matches_a_slow_reference() -> None:
    rng = np.random.default_rng(5)
    m = 50
    uv = rng.random((m, 2)).astype(np.float32)
    nb = (uv[:, None, :] + rng.standard_normal((m, 4, 2)) * 0.05).astype(np.float32)
    ok = rng.random((m, 4)) < 0.7
    uvt = ((3.0, 2.0), 75.0, (0.5, 0.25))
    W, H, cell, top = 64, 32, 2.0, 6
    got = PF.footprint_lambda(torch.tensor(uv), torch.tensor(nb), torch.tensor(ok), *uvt, W, H, cell, top).numpy()
    th = math.radians(75.0)

    def up(p):
        a, b = p[0] * 3.0, p[1] * 2.0
        return np.array([math.cos(th) * a - math.sin(th) * b + 0.5, math.sin(th) * a + math.cos(th) * b + 0.25])

    for q in range(m):
        here = up(uv[q].astype(np.float64))
        axes = []
        for pair in ((0, 1), (2, 3)):
            ls = [np.hypot(*((up(nb[q, a].astype(np.float64)) - here) * [W, -H])) for a in pair if ok[q, a]]
            axes.append(min(ls) if ls else 0.0)
        fp = cell * max(axes)
        lam = 0.0 if fp <= 0 else min(max(math.log2(fp), 0.0), top)
        assert got[q] == pytest.approx(lam, abs=1e-12)


def test_shading_cells_match_a_slow_reference() -> None:
    rng = np.random.default_rng(6)
    W, S = 5, 4
    for k in (1, 2, 4):
        cov = rng.random((3 * S, W * S)) < 0.6
        subs = np.flatnonzero(cov.ravel())
        subs = subs[rng.permutation(subs.size)]  # any order
        rep, count = PF.shading_cells(subs, W, S, k)
        c = S // k
        want = {}
        for j0 in range(0, 3 * S, c):
            for i0 in range(0, W * S, c):
                cells = [(j, i) for j in range(j0, j0 + c) for i in range(i0, i0 + c) if cov[j, i]]
                if cells:
                    j, i = cells[0]
                    want[j * W * S + i] = len(cells)
        assert sorted(rep.tolist()) == rep.tolist()
        assert {int(subs[r]): int(n) for r, n in zip(rep, count)} == want


def _cell_bundle(d, k: int):
    """The bundle in which every covered UV subsample of a shading cell takes the (u, v) of the
    cell's representative of its surface (ssGeometry 1: the geometry is per pixel already), so that
    its full-rate render is the k-rate render of ``d``."""
    assert d.ss_geometry == 1
    S = d.ss_uv
    c = S // k
    uv = d.uv.uv.copy()
    uid = d.uv.surface_id
    gid = d.geometry.surface_id
    H, W = gid.shape
    for py in range(H):
        for px in range(W):
            for cb in range(k):
                for ca in range(k):
                    first = {}
                    for b in range(c):
                        for a in range(c):
                            j, i = py * S + cb * c + b, px * S + ca * c + a
                            sid = int(uid[j, i])
                            if sid == 0 or sid != int(gid[py, px]):
                                continue
                            first.setdefault(sid, (j, i))
                            uv[j, i] = uv[first[sid]]
    return replace(d, uv=replace(d.uv, uv=uv))


@pytest.mark.parametrize("estimator", ["mc", "analytic"])
def test_cell_render_is_the_full_rate_render_of_the_cell_bundle(room_data, estimator: str) -> None:
    look = {"relightLook": "1.0", "surfaces": {"Floor": {"shininess": 30}, "BackWall": {"shininess": 200}}}
    got = Renderer(room_data, estimator=estimator, shading_rate=1, threads=1).render(look)
    want = Renderer(_cell_bundle(room_data, 1), estimator=estimator, threads=1).render(look)
    # the same per-row values; count x L_o against count separate additions: float32 rounding
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)


def test_cells_at_full_rate_without_maps_equal_the_1_0_path(room_data) -> None:
    """prefilter=True with no map bound and k = S takes the cell code path but must give spec 1.0's
    image (same kernel inputs; only the accumulation order differs)."""
    look = {"relightLook": "1.0", "surfaces": {s: {"normalMap": None} for s in ("BackWall", "LeftWall", "RightWall")}}
    want = Renderer(room_data, threads=1).render(look)
    r = Renderer(room_data, prefilter=True, threads=1)
    got = r.render(look)
    assert r.stats.prefilter and r.stats.shading_rate == 2
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)


def test_prefilter_changes_only_mapped_surfaces_and_keeps_energy(room_data) -> None:
    """With the tile map at a footprint of several texels the prefiltered normal and s' differ from
    point sampling on the walls (which bind the map), not on the floor (which does not)."""
    S = room_data.ss_uv
    a = Renderer(room_data, estimator="analytic", shading_rate=1, threads=1).render(None)
    b = Renderer(room_data, estimator="analytic", shading_rate=1, prefilter=True, threads=1).render(None)
    floor = room_data.geometry.surface_id[::1, ::1] == 1
    np.testing.assert_array_equal(a[floor], b[floor])
    walls = np.isin(room_data.geometry.surface_id, [2, 3, 4])
    assert np.abs(a[walls] - b[walls]).max() > 1e-4 * np.abs(a[walls]).max()
    assert S == 2 and b[walls].sum() == pytest.approx(a[walls].sum(), rel=0.2)


# ------------------------------------------------------------------------------ against Monte Carlo
#: Analytic vs Monte Carlo with many samples on an unshadowed room (every page lit), Lambertian
#: part: IB1 is exact, so the difference is the MC error of the stored samples (stratified, 1024
#: per light) plus the disc's K-gon. Measured on pixels above 1e-2 of the peak: worst 9.0e-4,
#: 99th percentile 4.1e-4; 5e-3 leaves 5x and fails a missing cosine or a wrong light weight.
DIFFUSE_VS_MC_REL = 5e-3


def _unshadowed(d):
    vis = [LightVisibility(np.full_like(v.page_class, PAGE_LIT), np.full_like(v.page_index, 0xFFFFFFFF),
                           np.zeros((0,) + v.pool.shape[1:], np.uint32)) for v in d.visibility]
    return replace(d, visibility=vis)


def test_analytic_diffuse_matches_monte_carlo_with_many_samples() -> None:
    d = _unshadowed(make_room(width=24, height=32, ss_geometry=1, ss_uv=1, samples=1024, page_size=8,
                              rect_light=True))
    look = {"relightLook": "1.0", "surfaces": {s: {"reflectivity": 0.0} for s in ("Floor", "BackWall", "LeftWall",
                                                                                 "RightWall")}}
    mc = Renderer(d, threads=1).render(look)
    an = Renderer(d, estimator="analytic", threads=1).render(look)
    big = mc > 1e-2 * mc.max()
    rel = np.abs(an - mc)[big] / mc[big]
    assert big.sum() > 500 and rel.max() < DIFFUSE_VS_MC_REL, rel.max()


def test_delta_mode_with_the_base_look_is_the_beauty_under_every_request(room_data) -> None:
    """spec/analytic.md §7: D(look) and D(base) under the same request, by the same code."""
    for kw in (dict(estimator="analytic"), dict(estimator="analytic", prefilter=True, shading_rate=1),
               dict(prefilter=True, shading_rate=1)):
        r = Renderer(room_data, threads=1, **kw)
        np.testing.assert_array_equal(r.render(None, "delta"), r.bundle.beauty())


# ------------------------------------------------------------------------------------ arguments
def test_bad_requests(room_data) -> None:
    with pytest.raises(ValueError, match="estimator 'ltc' is not one of 'mc', 'analytic'"):
        Renderer(room_data, estimator="ltc")
    with pytest.raises(ValueError, match="prefilter"):
        Renderer(room_data, prefilter="yes")
    for k in (3, 0, True, 1.5):
        with pytest.raises(InvalidRequest, match="one of 1, 2"):
            Renderer(room_data, shading_rate=k)
    r = Renderer(room_data, estimator="analytic", prefilter=True, shading_rate=1)
    assert (r.estimator, r.prefilter, r.shading_rate) == ("analytic", True, 1)
    assert Renderer(room_data).shading_rate == 2


def test_cli_flags(room_data, tmp_path: Path, capsys) -> None:
    path = relight.write_bundle(tmp_path / "room", room_data)
    out = tmp_path / "o.exr"
    assert main(["render", str(path), "-o", str(out), "--estimator", "analytic", "--prefilter",
                 "--shading-rate", "1"]) == 0
    err = capsys.readouterr().err
    assert out.exists() and "estimator analytic" in err and "prefiltered" in err and "shading rate 1" in err
    inp = oiio.ImageInput.open(str(out))
    img = inp.read_image(format="float")
    inp.close()
    want = Renderer(path, estimator="analytic", prefilter=True, shading_rate=1).render(None)
    np.testing.assert_array_equal(img, want)
    out2 = tmp_path / "o2.exr"
    # spec/analytic.md §1: an invalid request, not an unsupported one and not a refused bundle
    assert main(["render", str(path), "-o", str(out2), "--estimator", "analytic", "--shading-rate", "3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("relight render: --shading-rate 3:") and "one of 1, 2" in err
    assert "RELIGHT-UNSUPPORTED" not in err and not re.match(r"RB-[A-Z]+-\d+", err)
    assert not out2.exists()
    for bad in (["--estimator", "ltc"], ["--shading-rate", "0"], ["--shading-rate", "two"]):
        with pytest.raises(SystemExit) as e:
            main(["render", str(path), "-o", str(out2), *bad])
        assert e.value.code == 2
        assert not out2.exists()
