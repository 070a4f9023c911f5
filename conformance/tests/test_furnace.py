"""White furnace of the oracle's BRDF (spec/shading.md §10.1, §10.2): the directional albedo
int f cos_i dw_i of the 1.0 model and of the energy-compensated variant, by fp64 quadrature of
oracle.f_cos_i over the incoming hemisphere.

Two independent integrations meet here: the furnace integrates f_cos_i over w_i (a product
Gauss rule in (theta_i, phi_i)); the oracle's E_spec integrates over the half vector with its own
panels (oracle.specular_albedo_terms). The compensated furnace is 1 only if both agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from relight_conformance import oracle

#: Gauss-Legendre nodes in theta_i on [0, pi/2] and in phi_i on [0, pi] (the integrand is even in
#: phi_i about the plane of w_o). The s = 200 lobe is ~0.2 rad wide in w_i, ~90 nodes across it.
FURNACE_THETA_NODES = 480
FURNACE_PHI_NODES = 960
#: Quadrature error of the furnace integral: measured when written as the change from doubling both
#: node counts, at most 3e-6 over the materials and angles below (the lobe's kinks, where G switches
#: branch, limit the rule to algebraic convergence); 2e-5 leaves a 6x margin.
FURNACE_QUAD_TOL = 2e-5
#: Error of oracle.specular_albedo_terms (3e-8, its docstring) plus FURNACE_QUAD_TOL.
ALBEDO_AGREEMENT_TOL = FURNACE_QUAD_TOL + 1e-7

#: The issue's material (issue 13 item 2): rho = 1, r = 0.5, s = 200. R0 = 0 reproduces the issue's
#: figures to their two decimals (the SDK's usual R0 = 0.04 gives 1.28 at 88 degrees, see the spec).
ISSUE_MATERIAL = dict(rho=1.0, r=0.5, R0=0.0, s=200.0)


def _material(rho: float, r: float, R0: float, s: float, compensated: bool = False) -> oracle.ShadingMaterial:
    return oracle.ShadingMaterial(np.full(3, rho), r, R0, s, None, np.ones(2), 0.0, np.zeros(2),
                                  energy_compensation=compensated)


def directional_albedo(mat: oracle.ShadingMaterial, view_deg: float, nt: int = FURNACE_THETA_NODES,
                       nphi: int = FURNACE_PHI_NODES) -> float:
    """int_{n.wi > 0} f cos_i dw_i (the red channel) for w_o at ``view_deg`` from the normal n = z."""
    mu = math.cos(math.radians(view_deg))
    n = np.array([0.0, 0.0, 1.0])
    wo = np.array([math.sqrt((1 - mu) * (1 + mu)), 0.0, mu])
    x, w = np.polynomial.legendre.leggauss(nt)
    th, wth = (x + 1) * math.pi / 4, w * math.pi / 4
    x, w = np.polynomial.legendre.leggauss(nphi)
    ph, wph = (x + 1) * math.pi / 2, w * math.pi / 2
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    weight = (2.0 * wth[:, None] * wph[None, :] * np.sin(TH)).reshape(-1)  # 2: phi in [-pi, pi]
    wi = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1).reshape(-1, 3)
    fc = oracle.f_cos_i(mat, n, wo, wi, wi @ n)
    return float((fc[:, 0] * weight).sum())


def test_furnace_quadrature_converged() -> None:
    """The furnace rule's own error: doubling the nodes moves the grazing 1.0 albedo by < the tolerance."""
    mat = _material(**ISSUE_MATERIAL)
    a = directional_albedo(mat, 88.0)
    b = directional_albedo(mat, 88.0, 2 * FURNACE_THETA_NODES, 2 * FURNACE_PHI_NODES)
    assert abs(a - b) < FURNACE_QUAD_TOL / 2


def test_furnace_1_0_gains_energy_at_grazing_view() -> None:
    """§10.1: the 1.0 model reflects more than it receives at grazing view. The issue's figures
    (1.00 up to 45 degrees, 1.09 at 75, 1.29 at 88) are the measured albedos rounded to two decimals;
    and the gain grows monotonically from 45 degrees on."""
    mat = _material(**ISSUE_MATERIAL)
    views = [0.0, 30.0, 45.0, 60.0, 75.0, 85.0, 88.0]
    a = {v: directional_albedo(mat, v) for v in views}
    assert [round(a[v], 2) for v in (0.0, 30.0, 45.0)] == [1.00, 1.00, 1.00]
    assert round(a[75.0], 2) == 1.09
    assert round(a[88.0], 2) == 1.29
    assert all(a[u] < a[v] for u, v in zip(views[2:], views[3:]))
    # §10.1: the gain is r (E_spec + Dbar - 1), Dbar = int (1 - F) cos_i/pi dw_i the 1.0 diffuse
    # weight's mean: the lobe reflects E_spec while the diffuse term keeps Dbar, far more than 1 - E_spec
    mu = math.cos(math.radians(88.0))
    e = oracle.specular_albedo(200.0, mu, 0.0)
    d_bar = directional_albedo(_material(1.0, 1.0, 0.0, 200.0), 88.0) - directional_albedo(_material(0.0, 1.0, 0.0, 200.0), 88.0)
    assert d_bar > 0.9 and 1.0 - e < 0.4
    assert a[88.0] - 1.0 == pytest.approx(0.5 * (e + d_bar - 1.0), abs=ALBEDO_AGREEMENT_TOL)


@pytest.mark.parametrize("s", [0.0, 5.0, 200.0, 1e4, 1e6])
def test_specular_lobe_alone_never_exceeds_one(s: float) -> None:
    """§10.2: E5 <= E1 <= 1 for every view: with F <= 1 and G <= G1(w_o), E1 is at most the
    projected-area integral of the V-cavity G1, which is exactly n.w_o / n.w_o = 1."""
    for mu in [1e-6, 1e-3, 0.01, 0.05, 0.1, 0.2, 0.4, 0.7, 1.0]:
        e1, e5 = oracle.specular_albedo_terms(s, mu)
        assert 0.0 <= e5 <= e1 <= 1.0 + 1e-7, (s, mu, e1, e5)
    assert oracle.specular_albedo_terms(s, 0.0) == (0.0, 0.0)
    assert oracle.specular_albedo_terms(s, -0.3) == (0.0, 0.0)


@pytest.mark.parametrize("s,R0,view", [(0.0, 0.04, 60.0), (10.0, 0.5, 80.0), (200.0, 0.04, 88.0),
                                       (200.0, 0.04, 45.0), (1000.0, 0.9, 86.0)])
def test_specular_albedo_matches_integration_over_wi(s: float, R0: float, view: float) -> None:
    """oracle.specular_albedo (over h, its own panels) equals the furnace integral of the pure
    specular lobe (rho = 0, r = 1) over w_i: two independent quadratures of one definition."""
    got = directional_albedo(_material(0.0, 1.0, R0, s), view)
    assert oracle.specular_albedo(s, math.cos(math.radians(view)), R0) == pytest.approx(got, abs=ALBEDO_AGREEMENT_TOL)


@pytest.mark.parametrize("r,R0,s", [(0.5, 0.0, 200.0), (0.5, 0.04, 200.0), (1.0, 0.04, 200.0), (1.0, 0.9, 10.0),
                                    (0.3, 0.04, 1000.0)])
def test_furnace_compensated_conserves_energy(r: float, R0: float, s: float) -> None:
    """§10.2: with energy compensation the white furnace is 1 at every view (rho = 1), in particular
    never above 1 + tolerance; and the variant equals the 1.0 model where the gain is nil."""
    comp = _material(1.0, r, R0, s, compensated=True)
    for view in (0.0, 45.0, 75.0, 85.0, 88.0, 89.5):
        a = directional_albedo(comp, view)
        assert a <= 1.0 + ALBEDO_AGREEMENT_TOL, (view, a)
        assert a == pytest.approx(1.0, abs=ALBEDO_AGREEMENT_TOL), (view, a)
    grey = _material(0.5, r, R0, s, compensated=True)
    mu = math.cos(math.radians(80.0))
    e = oracle.specular_albedo(s, mu, R0)
    assert directional_albedo(grey, 80.0) == pytest.approx(r * e + 0.5 * (1.0 - r * e), abs=ALBEDO_AGREEMENT_TOL)
