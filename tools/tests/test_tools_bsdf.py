"""The ``relight`` Mitsuba BSDF against spec/shading.md: integrals, reciprocity, sampling consistency,
normal maps, two-sidedness. The independent reference is the numpy evaluator in spec_direct.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from spec_direct import brdf_cos, perturbed_normal

from relight_tools.bsdf import load_map_normals
from relight_tools.mitsuba_env import mitsuba
from relight_tools.scenes import SCENE_DIR, WALL_MAP

#: Midpoint quadrature in (cos theta, phi) of a smooth integrand on a 2048 x 512 grid: error ~1e-6;
#: float32 evaluation adds ~1e-7 per term, summed in float64. 2e-4 relative is generous.
QUAD_TOL = 2e-4
#: float32 plugin vs float64 numpy, pointwise, relative to the largest value: float32 rounding of the
#: directions (~6e-8) amplified by (n.h)^s with s <= 300 (d/dx x^s = s x^(s-1)) -> ~2e-5; 2e-4 margin.
POINT_TOL = 2e-4
#: The shininess-300 lobe is ~0.06 rad wide; a 4096 x 1024 grid resolves it to ~1e-3 relative.
PDF_QUAD_TOL = 2e-3
#: Monte Carlo acceptance: |mean - integral| < 5 standard errors (two-sided p ~ 6e-7).
MC_SIGMAS = 5.0

MATERIALS = [
    dict(base_color=(0.3, 0.5, 0.7), reflectivity=0.0, r0=0.04, shininess=0.0),
    dict(base_color=(0.78, 0.79, 0.80), reflectivity=0.6, r0=0.04, shininess=300.0),
    dict(base_color=(0.56, 0.52, 0.46), reflectivity=0.3, r0=0.04, shininess=40.0),
    dict(base_color=(0.2, 0.2, 0.2), reflectivity=1.0, r0=0.9, shininess=5.0),
]


def _bsdf(mi, m: dict, normal_map: str | None = None):
    d = {"type": "relight", "base_color": mi.ScalarColor3f(*m["base_color"]), "reflectivity": m["reflectivity"],
         "r0": m["r0"], "shininess": m["shininess"]}
    if normal_map:
        d["normal_map"] = normal_map
    return mi.load_dict(d)


def _si(mi, wo_spec: np.ndarray, n: int, T=(1.0, 0.0, 0.0), uv=None, frame=None):
    """Surface interactions in an identity local frame (or ``frame`` = (s, t, n) rows, world)."""
    import drjit as dr

    si = dr.zeros(mi.SurfaceInteraction3f, n)
    if frame is None:
        si.sh_frame = mi.Frame3f(mi.Vector3f(1, 0, 0), mi.Vector3f(0, 1, 0), mi.Vector3f(0, 0, 1))
    else:
        s, t, nn = (mi.Vector3f(*[f[:, k].astype(np.float32) for k in range(3)]) for f in frame)
        si.sh_frame = mi.Frame3f(s, t, nn)
    wo_spec = np.broadcast_to(wo_spec, (n, 3))
    si.wi = mi.Vector3f(*[wo_spec[:, k].astype(np.float32) for k in range(3)])
    T = np.broadcast_to(np.asarray(T, np.float64), (n, 3))
    si.dp_du = mi.Vector3f(*[T[:, k].astype(np.float32) for k in range(3)])
    if uv is not None:
        si.uv = mi.Point2f(uv[:, 0].astype(np.float32), uv[:, 1].astype(np.float32))
    return si


def _vec(mi, a: np.ndarray):
    return mi.Vector3f(*[a[:, k].astype(np.float32) for k in range(3)])


def _np3(v) -> np.ndarray:
    return np.stack([np.asarray(v[k], np.float64) for k in range(3)], -1)


def _grid(n_mu: int, n_phi: int, full_sphere: bool = False):
    lo = -1.0 if full_sphere else 0.0
    mu = lo + (np.arange(n_mu) + 0.5) * (1.0 - lo) / n_mu
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    M, F = np.meshgrid(mu, phi, indexing="ij")
    st = np.sqrt(1 - M * M)
    d = np.stack([st * np.cos(F), st * np.sin(F), M], -1).reshape(-1, 3)
    dw = (1.0 - lo) / n_mu * 2 * np.pi / n_phi
    return d, dw


def _numpy_fcos(m: dict, wo: np.ndarray, wi: np.ndarray, n=None) -> np.ndarray:
    k = wi.shape[0]
    nn = np.tile([0.0, 0.0, 1.0], (1, 1)) if n is None else n[None]
    out, _ = brdf_cos(nn, np.array([[0.0, 0.0, 1.0]]), wo[None], wi[None], np.array([m["base_color"]], float),
                      np.array([m["reflectivity"]]), np.array([m["r0"]]), np.array([m["shininess"]]))
    return out[0].reshape(k, 3)


WO = np.array([0.35, -0.2, 0.915])
WO = WO / np.linalg.norm(WO)


def test_lambert_albedo_is_base_color():
    mi = mitsuba()
    m = MATERIALS[0]
    b = _bsdf(mi, m)
    d, dw = _grid(2048, 512)
    val = _np3(b.eval(mi.BSDFContext(), _si(mi, WO, len(d)), _vec(mi, d), True))
    assert np.allclose(val.sum(0) * dw, m["base_color"], rtol=QUAD_TOL)


@pytest.mark.parametrize("m", MATERIALS[1:])
def test_eval_equals_the_spec_formula_pointwise_and_integrated(m):
    mi = mitsuba()
    b = _bsdf(mi, m)
    d, dw = _grid(2048, 512)
    val = _np3(b.eval(mi.BSDFContext(), _si(mi, WO, len(d)), _vec(mi, d), True))
    ref = _numpy_fcos(m, WO, d)
    assert np.abs(val - ref).max() <= POINT_TOL * ref.max()
    assert np.allclose(val.sum(0) * dw, ref.sum(0) * dw, rtol=QUAD_TOL)
    # the Lambert part alone integrates to (1 - r) rho exactly (the r = 0 case is the test above)
    lam = dict(m, reflectivity=0.0)
    lam_val = _np3(_bsdf(mi, lam).eval(mi.BSDFContext(), _si(mi, WO, len(d)), _vec(mi, d), True))
    assert np.allclose((1 - m["reflectivity"]) * lam_val.sum(0) * dw,
                       (1 - m["reflectivity"]) * np.asarray(m["base_color"]), rtol=QUAD_TOL)


@pytest.mark.parametrize("m", MATERIALS)
def test_reciprocity(m):
    mi = mitsuba()
    b = _bsdf(mi, m)
    rng = np.random.default_rng(1)
    a = rng.normal(size=(5000, 3))
    a[:, 2] = np.abs(a[:, 2]) + 0.05
    c = rng.normal(size=(5000, 3))
    c[:, 2] = np.abs(c[:, 2]) + 0.05
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    ctx = mi.BSDFContext()
    f_ac = _np3(b.eval(ctx, _si(mi, a, len(a)), _vec(mi, c), True)) / c[:, 2:3]
    f_ca = _np3(b.eval(ctx, _si(mi, c, len(c)), _vec(mi, a), True)) / a[:, 2:3]
    assert np.abs(f_ac - f_ca).max() <= POINT_TOL * max(f_ac.max(), 1e-12)


@pytest.mark.parametrize("m", MATERIALS)
def test_sample_and_pdf_are_consistent(m):
    import drjit as dr

    mi = mitsuba()
    b = _bsdf(mi, m)
    ctx = mi.BSDFContext()
    # pdf integrates to 1 over the sphere
    d, dw = _grid(4096, 1024, full_sphere=True)
    pdf = np.asarray(b.pdf(ctx, _si(mi, WO, len(d)), _vec(mi, d), True), np.float64)
    assert abs(pdf.sum() * dw - 1.0) < PDF_QUAD_TOL
    # sample(): pdf and weight agree with pdf() and eval(); E[weight] = integral of eval
    n = 1 << 20
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(3, n)
    si = _si(mi, WO, n)
    bs, w = b.sample(ctx, si, sampler.next_1d(), sampler.next_2d(), True)
    wo = _np3(bs.wo)
    w = _np3(w)
    p_s = np.asarray(bs.pdf, np.float64)
    p_q = np.asarray(b.pdf(ctx, si, bs.wo, True), np.float64)
    f_q = _np3(b.eval(ctx, si, bs.wo, True))
    ok = p_s > 0
    assert ok.mean() > 0.5
    assert np.allclose(p_s[ok], p_q[ok], rtol=1e-4)
    assert np.allclose(w[ok], f_q[ok] / p_s[ok, None], rtol=1e-3, atol=1e-6)
    grid, gw = _grid(2048, 512)
    integral = _np3(b.eval(ctx, _si(mi, WO, len(grid)), _vec(mi, grid), True)).sum(0) * gw
    mean, se = w.mean(0), w.std(0) / math.sqrt(n)
    assert (np.abs(mean - integral) < MC_SIGMAS * se + QUAD_TOL * integral).all(), (mean, integral, se)
    assert np.allclose(np.linalg.norm(wo[ok], axis=1), 1.0, atol=1e-5)
    del dr


def test_normal_map_matches_the_spec_perturbation():
    mi = mitsuba()
    m = dict(base_color=(0.7, 0.6, 0.5), reflectivity=0.6, r0=0.04, shininess=40.0)
    path = str(SCENE_DIR / WALL_MAP)
    b = _bsdf(mi, m, normal_map=path)
    tex = load_map_normals(path, height=False, height_scale=1.0)
    rng = np.random.default_rng(5)
    n = 20000
    uv = rng.uniform(-2, 3, size=(n, 2))
    # a tangent not orthogonal to the normal (Gram-Schmidt must handle it); identity shading frame
    T = np.c_[np.ones(n), rng.uniform(-0.3, 0.3, n), rng.uniform(-0.5, 0.5, n)]
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    wi = rng.normal(size=(n, 3))
    wi[:, 2] = np.abs(wi[:, 2])
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    si = _si(mi, WO, n, T=T, uv=uv)
    val = _np3(b.eval(mi.BSDFContext(), si, _vec(mi, wi), True))
    Nh = np.tile([0.0, 0.0, 1.0], (n, 1))
    nrm = perturbed_normal(Nh, T, uv, tex)
    ref, _ = brdf_cos(nrm, Nh, np.tile(WO, (n, 1)), wi[:, None, :], np.tile(m["base_color"], (n, 1)),
                      np.full(n, m["reflectivity"]), np.full(n, m["r0"]), np.full(n, m["shininess"]))
    ref = ref[:, 0]
    # texels in float32 and float32 bilinear weights move n by ~1e-6: POINT_TOL still holds
    assert np.abs(val - ref).max() <= POINT_TOL * ref.max()
    assert np.abs(nrm - Nh).max() > 0.1, "the map must actually tilt some normals"


def test_flat_normal_map_is_a_no_op(tmp_path):
    from relight_tools.mapgen import write_png16

    mi = mitsuba()
    flat = tmp_path / "flat.png"
    write_png16(flat, np.tile(np.array([32768, 32768, 65535], np.uint16), (8, 8, 1)))
    m = MATERIALS[1]
    d, _ = _grid(256, 64)
    rng = np.random.default_rng(2)
    uv = rng.uniform(0, 4, size=(len(d), 2))
    si = _si(mi, WO, len(d), T=(1.0, 0.2, 0.1), uv=uv)
    a = _np3(_bsdf(mi, m).eval(mi.BSDFContext(), si, _vec(mi, d), True))
    c = _np3(_bsdf(mi, m, normal_map=str(flat)).eval(mi.BSDFContext(), si, _vec(mi, d), True))
    assert np.array_equal(a, c)


def test_two_sided_mirror_symmetry():
    mi = mitsuba()
    m = MATERIALS[2]
    b = _bsdf(mi, m)
    d, _ = _grid(128, 64, full_sphere=True)
    up = _np3(b.eval(mi.BSDFContext(), _si(mi, WO, len(d)), _vec(mi, d), True))
    mirror = np.array([1.0, 1.0, -1.0])
    down = _np3(b.eval(mi.BSDFContext(), _si(mi, WO * mirror, len(d)), _vec(mi, d * mirror), True))
    assert np.allclose(up, down, rtol=1e-6, atol=1e-9)
    assert up[d[:, 2] < 0].max() == 0.0, "no light from behind the surface"


def test_invalid_parameters_are_refused():
    mi = mitsuba()
    with pytest.raises(Exception, match="reflectivity"):
        mi.load_dict({"type": "relight", "reflectivity": 2.0})
    with pytest.raises(Exception, match="not found"):
        mi.load_dict({"type": "relight", "normal_map": "/nonexistent/map.png"})


def test_uv_rotation_is_reduced_mod_360_before_radians():
    """shading.md §4: rotationDeg is reduced exactly modulo 360, so a huge angle keeps its exact
    residue (360 * 2^40 + 30 degrees is exactly representable, ulp 2^-4, and is 30 degrees)."""
    mi = mitsuba()
    huge = 360.0 * 2.0 ** 40 + 30.0
    b = mi.load_dict({"type": "relight", "uv_rotation_deg": huge})
    assert b.uv_rot == math.radians(30.0)
