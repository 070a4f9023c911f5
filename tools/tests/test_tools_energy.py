"""The ``relight`` Mitsuba BSDF with ``energy_compensation`` (spec/shading.md §10.2): its diffuse weight
is relight.energy's lookup, its white furnace is 1, and it equals the 1.0 plugin where r = 0. The
independent reference of the integral is the conformance oracle's quadrature of E_spec."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_tools_bsdf import _grid, _np3, _si, _vec

from relight.energy import specular_albedo
from relight_tools.mitsuba_env import mitsuba

#: Midpoint rule in (cos theta_i, phi) on 4096 x 1024 cells: up to 85 degrees the change to 8192 x 2048
#: was below 3e-8 (measured; at 88 degrees it is 1e-4, so the test stops at 85). The compensated
#: furnace is 1 - r (E_spec - E_table): the table's error (3.6e-4, its json) times r = 0.5, 1.8e-4.
FURNACE_TOL = 2e-4
#: float32 evaluation of the lookup against the float64 numpy one (~1e-6).
LOOKUP_TOL = 1e-5

WHITE = dict(base_color=(1.0, 1.0, 1.0), reflectivity=0.5, r0=0.04, shininess=200.0)


def _bsdf(mi, m: dict, compensated: bool):
    return mi.load_dict({"type": "relight", "base_color": mi.ScalarColor3f(*m["base_color"]),
                         "reflectivity": m["reflectivity"], "r0": m["r0"], "shininess": m["shininess"],
                         "energy_compensation": compensated})


def _wo(view_deg: float) -> np.ndarray:
    t = math.radians(view_deg)
    return np.array([math.sin(t), 0.0, math.cos(t)])


@pytest.mark.parametrize("view", [30.0, 75.0, 85.0])
def test_furnace_is_one_with_compensation_and_above_one_without(view: float) -> None:
    mi = mitsuba()
    d, dw = _grid(4096, 1024)
    wo = _wo(view)
    a = {}
    for comp in (False, True):
        b = _bsdf(mi, WHITE, comp)
        a[comp] = float(_np3(b.eval(mi.BSDFContext(), _si(mi, wo, len(d)), _vec(mi, d), True))[:, 0].sum() * dw)
    assert a[True] == pytest.approx(1.0, abs=FURNACE_TOL)
    if view >= 75.0:
        assert a[False] > 1.05  # §10.1: 1.09 at 75 degrees, 1.21 at 85


def test_diffuse_weight_is_the_table_lookup() -> None:
    """With rho = 1 and the specular part removed (eval of rho = 1 minus eval of rho = 0), the
    plugin's diffuse weight is r (1 - E_spec(n.w_o)) + (1 - r), per w_o."""
    mi = mitsuba()
    m1 = dict(WHITE, shininess=350.0, r0=0.3)
    m0 = dict(m1, base_color=(0.0, 0.0, 0.0))
    wi = np.tile([0.0, 0.0, 1.0], (1, 1))
    for view in (0.0, 40.0, 70.0, 85.0, 89.0, 89.9):
        wo = _wo(view)
        diff = (_np3(_bsdf(mi, m1, True).eval(mi.BSDFContext(), _si(mi, wo, 1), _vec(mi, wi), True))
                - _np3(_bsdf(mi, m0, True).eval(mi.BSDFContext(), _si(mi, wo, 1), _vec(mi, wi), True)))[0, 0] * math.pi
        e = float(specular_albedo(m1["shininess"], wo[2], m1["r0"]))
        assert diff == pytest.approx(m1["reflectivity"] * (1 - e) + 1 - m1["reflectivity"], abs=LOOKUP_TOL), view


def test_without_a_dielectric_compensation_changes_nothing() -> None:
    mi = mitsuba()
    m = dict(WHITE, reflectivity=0.0, base_color=(0.3, 0.5, 0.7))
    d, _ = _grid(64, 32)
    wo = _wo(80.0)
    a = _np3(_bsdf(mi, m, False).eval(mi.BSDFContext(), _si(mi, wo, len(d)), _vec(mi, d), True))
    b = _np3(_bsdf(mi, m, True).eval(mi.BSDFContext(), _si(mi, wo, len(d)), _vec(mi, d), True))
    np.testing.assert_array_equal(a, b)


#: Mitsuba's furnace sphere at 32 x 32 pixels and 512 samples per pixel: ~1 % noise per pixel, so a
#: band of >= 40 pixels averages to ~2e-3; the oracle's a(mu_o) is interpolated from 16 views
#: (linear in angle: ~1e-3 where a bends at the rim). 1e-2 is the margin.
SPHERE_TOL = 1e-2


def test_furnace_sphere_matches_the_oracle_for_both_models() -> None:
    """relight_tools.energy_check's white-furnace sphere: Mitsuba with the plugin against the
    conformance oracle's a(mu_o), per band of view angle; the 1.0 rim is bright, the compensated
    sphere is 1 everywhere."""
    from relight_tools.energy_check import run_furnace

    out = run_furnace(res=32, spp=512, n_theta=16)
    for model, r in out.items():
        for band, v in r["by_view_angle"].items():
            if v["pixels"] >= 40:
                assert v["mitsuba"] == pytest.approx(v["predicted"], abs=SPHERE_TOL), (model, band, v)
    rim = out["1.0"]["by_view_angle"]["silhouette pixels"]
    assert rim["predicted"] > 1.05 and rim["mitsuba"] > 1.05, rim
    for v in out["compensated"]["by_view_angle"].values():
        if v["pixels"]:
            assert v["predicted"] == pytest.approx(1.0, abs=1e-4)
