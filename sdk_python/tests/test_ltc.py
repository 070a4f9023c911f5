"""The LTC table and the numpy references of relight/ltc.py (issue #12): invariants and accuracy
against quadratures that do not use the fit (relight_tools.ltc_fit.polygon_quadrature: adaptive
cubature of the true lobe; lobe_moments: nested half-vector quadrature)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from relight.ltc import (clip_polygon, directional_albedo, disc_polygon_local, horizon_mass, ib3_approximation,
                         lambert_polygon_integral, load_ltc_table, lookup, ltc_polygon_integral, specular_lobe)

ltc_fit = pytest.importorskip("relight_tools.ltc_fit")

#: E1/E5 are stored as float32 (relative rounding 6e-8) from a quadrature converged to < 1e-13; the
#: independent cubature (rtol 1e-8 per refinement) agrees to ~1e-7 of E1 (measured 4e-8 .. 3.5e-7 on
#: the hemisphere for s = 0 .. 300 while writing it). 1e-6 of E1 holds both with margin.
E_TOL = 1e-6
#: LTC polygon integral vs the true lobe, |approx - exact| / E1 (I1) or / E5 (I5). The json's
#: validation (672 lights, s = 0 .. 1e6, mu_o = 0.05 .. 1, relight ltc-fit seed 12) measured
#: max 0.1478 and mean 0.0115 for I1, max 0.7685 for I5 (the Fresnel-weighted lobe has another
#: shape than the LTC fitted to f: the model's known weakness). The tolerances add 50 % to the
#: maxima for the test's own 18 lights (another seed); the mean gets a factor 3 (few lights).
LTC_I1_ERROR_OVER_E_MEASURED = 0.1478
LTC_I5_ERROR_OVER_E_MEASURED = 0.7685
LTC_I1_MEAN_MEASURED = 0.0115
LTC_I1_ERROR_OVER_E = 1.5 * LTC_I1_ERROR_OVER_E_MEASURED
LTC_I5_ERROR_OVER_E = 1.5 * LTC_I5_ERROR_OVER_E_MEASURED
LTC_I1_MEAN = 3.0 * LTC_I1_MEAN_MEASURED
#: Lambert's edge formula is exact: only the cubature (rtol 1e-9) and rounding remain.
LAMBERT_TOL = 1e-8
#: Clipping by N^ makes the cubature integrand discontinuous (an indicator): the adaptive cubature
#: converges only to ~1e-6 of the integral there (measured while writing: < 3e-7).
LAMBERT_CLIP_TOL = 1e-5

Z = np.array([0.0, 0.0, 1.0])
#: A square of half-size 1e7 at height 1: the hemisphere but for a band of elevation < 1e-7 rad
#: (solid angle < 2 pi * 1.5e-7; a polygon with every vertex on the horizon is ambiguous: either side).
HEMISPHERE = np.array([[1e7, 1e7, 1.0], [-1e7, 1e7, 1.0], [-1e7, -1e7, 1.0], [1e7, -1e7, 1.0]])
#: The band holds 2 pi * 1.5e-7 * D_model(horizon) of the model: measured deficits <= 1.4e-7 relative
#: on the cells below (and s = 1e6, mu = 0.05; s = 0, mu = 1e-4); 1e-5 leaves room for D_model ~ 10.
HEMISPHERE_TOL = 1e-5
#: The hemisphere as a fan around the pole (for the cubature, whose flat triangles must not contain the origin).
HEMISPHERE_FAN = np.array([[0, 0, 1.0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [1, 0, 0]])


def _wo(mu: float) -> np.ndarray:
    return np.array([math.sqrt(max(0.0, 1.0 - mu * mu)), 0.0, mu])


def test_table_loads_with_documented_layout():
    t = load_ltc_table()
    g = t.meta["grid"]
    assert t.minv.shape == (g["nAlpha"], g["nMu"], 3, 3)
    assert np.all(t.minv[..., 1, 1] == 1.0)
    assert t.alpha[0] == pytest.approx(math.sqrt(2.0 / (1e6 + 2.0)))
    assert t.alpha[-1] == 1.0 and t.mu[0] == 1.0 and t.mu[-1] == 0.0
    assert np.all(np.isfinite(t.minv)) and np.all(np.linalg.det(t.minv) > 0)  # horizon_mass needs det > 0
    assert "status" not in t.meta  # the provisional (E-only) table carried a status line
    assert t.meta["layout"]["channels"] == ["m00", "m02", "m20", "m22", "E1", "E5"]


@pytest.mark.parametrize("s,mu", [(0.0, 1.0), (0.0, 0.3), (10.0, 0.7), (300.0, 0.2), (1e4, 0.9), (1e6, 0.5)])
def test_moments_against_independent_cubature(s, mu):
    """Stored E1, E5 at grid nodes vs the adaptive cubature of the lobe over the whole hemisphere."""
    t = load_ltc_table()
    i = int(np.argmin(np.abs(t.alpha - math.sqrt(2.0 / (s + 2.0)))))
    j = int(np.argmin(np.abs(t.mu - mu)))
    a, m = float(t.alpha[i]), float(t.mu[j])
    s_node = 2.0 / (a * a) - 2.0
    # a change of variables only (any invertible matrix gives the same integral): the node's LTC makes it smooth
    pull = np.linalg.inv(lookup(s_node, m).minv)
    e1, e5 = ltc_fit.lobe_polygon_quadrature(HEMISPHERE_FAN, m, max(s_node, 0.0), pull, rtol=1e-8)
    assert abs(t.e1[i, j] - e1) <= E_TOL * e1
    assert abs(t.e5[i, j] - e5) <= E_TOL * e1


def test_moments_closed_forms():
    """E1(s = 0, mu = 1) = 3/8 (derived: G' = min(1/4, (2c^2-1)/2) with u = c^2 gives
    int_{1/2}^{3/4} 2(2u-1) du + 1/4); E1(mu -> 0+) = 1 for every s (G' -> n.h/(2 w_o.h), the
    Jacobian 4 w_o.h cancels it: 2 int D (n.h) dh over half the hemisphere); E5 <= E1 <= 1."""
    t = load_ltc_table()
    assert t.e1[-1, 0] == pytest.approx(0.375, rel=1e-7)
    assert np.allclose(t.e1[:, -1], 1.0, rtol=1e-7)
    assert np.all(t.e1 <= 1.0 + 1e-7) and np.all(t.e5 <= t.e1) and np.all(t.e5 >= 0)


def test_lookup_is_vectorised_and_clamped():
    s = np.array([[-5.0, 0.0, 1e6, 5e7]])
    mu = np.array([[1.5], [1.0], [0.0], [-0.2]])
    lk = lookup(s, mu)
    assert lk.e1.shape == (4, 4) and lk.minv.shape == (4, 4, 3, 3) and lk.horizon.shape == (4, 4)
    t = load_ltc_table()
    assert lk.e1[0, 0] == lk.e1[1, 1] == t.e1[-1, 0]  # s < 0 -> 0, mu > 1 -> 1
    assert lk.e1[3, 3] == lk.e1[2, 2] == t.e1[0, -1]  # s > 1e6 -> 1e6, mu < 0 -> 0
    assert np.all(directional_albedo(s, mu, 1.0) == lk.e1)
    assert np.allclose(directional_albedo(s, mu, 0.0), lk.e5)


def test_directional_albedo_mixes_e1_e5():
    lk = lookup(37.0, 0.4)
    assert directional_albedo(37.0, 0.4, 0.04) == pytest.approx(0.04 * lk.e1 + 0.96 * lk.e5, rel=1e-15)


@pytest.mark.parametrize("s,mu", [(0.0, 1.0), (3.0, 0.5), (200.0, 0.1), (5e5, 0.8), (17.0, 0.05)])
def test_hemisphere_light_gives_e_exactly(s, mu):
    """Normalisation: the model is renormalised by the LTC mass above n.w = 0, so a light covering
    the hemisphere gives (E1, E5); this also checks horizon_mass against the edge formula."""
    lk = lookup(s, mu)
    r = ltc_polygon_integral(HEMISPHERE, Z, _wo(mu), s)
    assert r[0] == pytest.approx(float(lk.e1), rel=HEMISPHERE_TOL)
    assert r[1] == pytest.approx(float(lk.e5), rel=HEMISPHERE_TOL)
    assert 0.5 < float(lk.horizon) <= 1.0
    assert float(horizon_mass(np.eye(3))) == 1.0


def test_ltc_against_true_lobe():
    """LTC polygon integrals of random rect and disc lights vs the cubature of the true lobe."""
    rng = np.random.default_rng(2024)
    e1_err, e5_err = [], []
    for s, mu in [(0.0, 0.9), (10.0, 0.4), (370.0, 0.7), (1e4, 0.2), (1e6, 0.6), (2e3, 0.05)]:
        lk = lookup(s, mu)
        pull = np.linalg.inv(lk.minv)
        for kind, poly, _, _ in ltc_fit.validation_polygons(mu, s, rng, 3, disc_k=128):
            p = clip_polygon(poly, Z)
            ex1, ex5 = ltc_fit.lobe_polygon_quadrature(p, mu, s, pull)
            ap1, ap5 = ltc_polygon_integral(poly, Z, _wo(mu), s)
            e1_err.append(abs(ap1 - ex1) / float(lk.e1))
            e5_err.append(abs(ap5 - ex5) / float(lk.e5))
    assert max(e1_err) <= LTC_I1_ERROR_OVER_E
    assert np.mean(e1_err) <= LTC_I1_MEAN
    assert max(e5_err) <= LTC_I5_ERROR_OVER_E


def test_recorded_validation_is_the_one_the_tolerance_comes_from():
    """A refitted table with larger errors must come with a new derivation of LTC_ERROR_OVER_E."""
    v = load_ltc_table().meta["validation"]["all"]
    assert v["I1"]["errorOverE"]["max"] <= LTC_I1_ERROR_OVER_E_MEASURED + 1e-4
    assert v["I5"]["errorOverE"]["max"] <= LTC_I5_ERROR_OVER_E_MEASURED + 1e-4
    assert v["I1"]["errorOverE"]["mean"] <= LTC_I1_MEAN_MEASURED + 1e-4


def test_cubature_does_not_depend_on_the_pull_matrix():
    """The reference is the integral of the true lobe whatever change of variables it uses."""
    poly = np.array([[-0.6, -0.2, 0.7], [-0.2, -0.25, 0.75], [-0.25, 0.3, 0.8], [-0.65, 0.2, 0.72]])
    a = ltc_fit.lobe_polygon_quadrature(poly, 0.6, 20.0, np.eye(3), rtol=1e-9)
    m = np.array([[0.4, 0.0, -0.3], [0.0, 0.35, 0.0], [0.1, 0.0, 1.0]])
    b = ltc_fit.lobe_polygon_quadrature(poly, 0.6, 20.0, m, rtol=1e-9)
    assert b[0] == pytest.approx(a[0], rel=1e-6) and b[1] == pytest.approx(a[1], rel=1e-6)


def test_lambert_exact():
    rng = np.random.default_rng(7)
    for _ in range(6):
        c = rng.normal(size=3)
        c[2] = abs(c[2]) + 0.3
        u = rng.normal(size=3)
        u -= (u @ c) / (c @ c) * c
        u /= np.linalg.norm(u)
        v = np.cross(c / np.linalg.norm(c), u)
        xy = disc_polygon_local(0.2 + rng.random(), 5)
        poly = c + xy[:, :1] * u + xy[:, 1:] * v
        p = clip_polygon(poly, Z)
        ref, _ = ltc_fit.cosine_polygon_quadrature(p, 0.5, rtol=1e-10)
        assert lambert_polygon_integral(poly, Z) == pytest.approx(ref, rel=LAMBERT_TOL, abs=1e-14)
        assert lambert_polygon_integral(poly[::-1], Z) == pytest.approx(ref, rel=LAMBERT_TOL, abs=1e-14)


def test_lambert_clipped_by_both_planes():
    """A rect straddling the n plane and the N^ plane: clip, then Lambert, vs the cubature of
    cos_i [N^.w > 0] over the part above n (the indicator is what chi' does)."""
    n_hat = np.array([0.3, 0.0, 1.0]) / math.hypot(0.3, 1.0)
    poly = np.array([[-0.5, -0.5, -0.3], [1.2, -0.5, -0.3], [1.2, 0.6, 0.8], [-0.5, 0.6, 0.8]])
    got = lambert_polygon_integral(poly, Z, N_hat=n_hat)
    p = clip_polygon(poly, Z)

    def integrand(w):
        return (np.maximum(w[..., 2], 0.0) * (w @ n_hat > 0))[..., None]

    ref = float(ltc_fit.polygon_quadrature(p, integrand, np.eye(3), rtol=1e-9, max_level=16)[0])
    assert got == pytest.approx(ref, rel=LAMBERT_CLIP_TOL)
    assert got < lambert_polygon_integral(poly, Z)


def test_ib3_exact_for_a_small_light():
    """IB1 (1 - phi(w_F)) is exact as the light shrinks to a point: a light of 1e-3 rad."""
    mu = 0.3
    d = np.array([-0.5, 0.2, 0.84])
    d /= np.linalg.norm(d)
    u = np.cross(d, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    poly = d + 1e-3 * (disc_polygon_local(1.0, 8)[:, :1] * u + disc_polygon_local(1.0, 8)[:, 1:] * v)
    ib1, ib3 = ltc_fit.cosine_polygon_quadrature(clip_polygon(poly, Z), mu, rtol=1e-10)
    assert ib3_approximation(poly, Z, _wo(mu)) == pytest.approx(ib3, rel=1e-5)
    assert lambert_polygon_integral(poly, Z) == pytest.approx(ib1, rel=1e-8)


def test_specular_lobe_matches_shading_stable_form():
    """specular_lobe is shading.md's f_spec cos_i with F = 1 (stable form), straight from §10."""
    rng = np.random.default_rng(3)
    n = np.array([0.0, 0.0, 1.0])
    for _ in range(20):
        wo = rng.normal(size=3)
        wo[2] = abs(wo[2])
        wo /= np.linalg.norm(wo)
        wi = rng.normal(size=3)
        wi[2] = abs(wi[2])
        wi /= np.linalg.norm(wi)
        s = float(rng.choice([0.0, 5.0, 300.0]))
        h = (wi + wo) / np.linalg.norm(wi + wo)
        d = (s + 2) / (2 * math.pi) * max(0.0, n @ h) ** s
        g = min(1.0, 2 * (n @ h) * (n @ wo) / (wo @ h), 2 * (n @ h) * (n @ wi) / (wo @ h))
        want = d * g / (4 * (n @ wo) * (n @ wi)) * (n @ wi)
        assert specular_lobe(wi, n, wo, s) == pytest.approx(want, rel=1e-12)
        assert specular_lobe(wi, n, wo, s, fresnel=True) == pytest.approx(want * (1 - wo @ h) ** 5, rel=1e-12)


def test_disc_polygon_has_the_disc_area():
    for k in (3, 8, 32):
        xy = disc_polygon_local(0.7, k)
        area = 0.5 * abs(np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1]))
        assert area == pytest.approx(math.pi * 0.49, rel=1e-13)
        assert xy[0, 1] == 0.0 and xy[0, 0] > 0


def test_nothing_behind_the_view():
    assert np.all(ltc_polygon_integral(HEMISPHERE, Z, np.array([1.0, 0.0, -0.1]) / math.hypot(1, 0.1), 10.0) == 0)
