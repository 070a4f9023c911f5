"""Invariants of the oracle: analytic integrals, symmetries and the spec's worked checks — so that the
reference the suite trusts is itself checked against something other than its own output."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import relight
from relight import synthetic
from relight.model import Light

from relight_conformance import oracle
from relight_conformance.scenes import disc_samples

#: Quadrature of the normalisation integral with 20000 midpoint steps in theta: the integrand
#: cos^(s+1) theta sin theta is smooth; the midpoint rule error is ~(pi/2)^3 / (24 * 20000^2) * max|f''|
#: ~1e-9 * s^2, below 1e-6 for s <= 30 and checked at looser 1e-4 for s up to 1000.
_QUAD_STEPS = 20000


@pytest.mark.parametrize("s", [0.0, 1.0, 10.0, 100.0, 1000.0])
def test_blinn_phong_is_normalized(s: float) -> None:
    """∫ D(n.h) (n.h) dω_h over the hemisphere = 1 for the normalized Blinn-Phong lobe."""
    th = (np.arange(_QUAD_STEPS) + 0.5) * (math.pi / 2) / _QUAD_STEPS
    D = oracle.D_blinn_phong(s, np.cos(th))
    integral = float((D * np.cos(th) * np.sin(th)).sum() * (math.pi / 2) / _QUAD_STEPS * 2 * math.pi)
    assert integral == pytest.approx(1.0, abs=1e-4)


def test_blinn_phong_guards() -> None:
    """§15.5: 0 for n.h <= 0 also at s = 0 (no 0^0, no NaN); huge s underflows to 0, not NaN."""
    v = oracle.D_blinn_phong(0.0, np.array([-0.5, 0.0, 0.5]))
    assert v[0] == 0 and v[1] == 0 and v[2] == pytest.approx(1 / math.pi)
    big = oracle.D_blinn_phong(1e7, np.array([0.99, 1.0]))
    assert big[0] == 0.0 and big[1] == pytest.approx((1e7 + 2) / (2 * math.pi))


def test_schlick_limits() -> None:
    assert oracle.F_schlick(0.04, np.array([1.0]))[0] == pytest.approx(0.04)
    assert oracle.F_schlick(0.04, np.array([0.0]))[0] == pytest.approx(1.0)
    assert oracle.F_schlick(0.3, np.array([-0.2]))[0] == pytest.approx(1.0)  # max(0, h.wi)


def _random_unit(rng: np.random.Generator, n: int, hemisphere: np.ndarray) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.where((v @ hemisphere)[:, None] < 0, -v, v)


def test_stable_form_equals_torrance_sparrow() -> None:
    """§11's f_spec cos_i (no division by n.wi) equals F D G / (4 (n.wo)(n.wi)) * (n.wi)."""
    rng = np.random.default_rng(0)
    n = np.array([0.0, 0.0, 1.0])
    wo = _random_unit(rng, 1, n)[0]
    wi = _random_unit(rng, 500, n)
    h = (wi + wo) / np.linalg.norm(wi + wo, axis=1, keepdims=True)
    nh, nwi, woh, nwo = h @ n, wi @ n, h @ wo, float(n @ wo)
    F = oracle.F_schlick(0.05, (h * wi).sum(1))
    D = oracle.D_blinn_phong(40.0, nh)
    G = np.minimum(1, np.minimum(2 * nh * nwo / woh, 2 * nh * nwi / woh))
    textbook = F * D * G / (4 * nwo * nwi) * nwi
    np.testing.assert_allclose(oracle.fspec_cos_i(F, D, nh, nwo, nwi, woh), textbook, rtol=1e-12)


def test_brdf_is_reciprocal() -> None:
    """f(wi, wo) = f(wo, wi) for the whole blended model (F uses h.wi = h.wo, G is symmetric)."""
    rng = np.random.default_rng(1)
    n = np.array([0.0, 0.0, 1.0])
    mat = oracle.ShadingMaterial(np.array([0.6, 0.4, 0.2]), 0.7, 0.04, 80.0, None, np.ones(2), 0.0, np.zeros(2))
    for _ in range(50):
        a, b = _random_unit(rng, 2, n)
        fab = oracle.f_cos_i(mat, n, a, b[None], np.array([b @ n]))[0] / (b @ n)
        fba = oracle.f_cos_i(mat, n, b, a[None], np.array([a @ n]))[0] / (a @ n)
        np.testing.assert_allclose(fab, fba, rtol=1e-10)


def test_lambert_disc_irradiance_matches_analytic() -> None:
    """A Lambertian point on the axis of a parallel disc light of radius r at height h receives
    E = pi L r^2 / (h^2 + r^2), so L_o = rho L r^2 / (h^2 + r^2). 4096 stratified samples estimate
    it to ~1e-3 (the integrand is smooth; stratified error falls like N^-3/4)."""
    r, h, L = 0.5, 1.3, 7.0
    pts = disc_samples(4096, r, np.random.default_rng(3))
    M = np.eye(4)  # local -Z = world -Z: the disc at height h faces down onto the point
    M[:3, 3] = (0.0, 0.0, h)
    light = Light("D", "disk", M, pts, radius=r, intensity=L, index=0)
    c = np.array([0.0, -2.0, 1.0])  # camera somewhere above the plane
    setup = oracle.light_setup(light, (1, 1, 1), 1.0, c)
    x = np.zeros(3) - c
    rho = np.array([0.5, 0.25, 0.8])
    mat = oracle.ShadingMaterial(rho, 0.0, 0.04, 10.0, None, np.ones(2), 0.0, np.zeros(2))
    Nz = np.array([0.0, 0.0, 1.0])
    got = oracle.light_contribution(x, Nz, Nz, -x / np.linalg.norm(x), mat, setup, np.ones(len(pts), bool))
    np.testing.assert_allclose(got, rho * L * r * r / (h * h + r * r), rtol=2e-3)


def test_normal_code_decoding() -> None:
    """§6: flat codes are exact, c and 256 - c are opposite, code 0 clamps to -1."""
    np.testing.assert_array_equal(oracle.decode_normal_codes(np.array([128, 128, 255], np.uint8)), [0, 0, 1])
    np.testing.assert_array_equal(oracle.decode_normal_codes(np.array([32768, 32768, 65535], np.uint16)), [0, 0, 1])
    c = np.arange(1, 256, dtype=np.uint8)
    np.testing.assert_array_equal(oracle.decode_normal_codes(c), -oracle.decode_normal_codes((256 - c.astype(int)).astype(np.uint8)))
    assert oracle.decode_normal_codes(np.array([0], np.uint8))[0] == -1.0


def test_texel_normalisation_fallback() -> None:
    v = np.array([[0.0, 0.0, 0.0], [np.nan, 0, 1], [np.inf, 0, 1], [0, 3.0, 4.0]])
    np.testing.assert_array_equal(oracle.normalize_texels(v), [[0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0.6, 0.8]])


def test_bilinear_centres_wrap_and_midpoints() -> None:
    """§5: at a texel centre the result is that texel (exactly, when the centre is exact in binary:
    power-of-two map sizes), repeat wrap, and the edge halfway between the last and first texel."""
    rng = np.random.default_rng(4)
    t = rng.normal(size=(2, 4, 3))
    for j in range(2):
        for i in range(4):
            u = np.array([(i + 0.5) / 4, 1 - (j + 0.5) / 2])  # the texel's centre
            np.testing.assert_array_equal(oracle.tex_bilinear(t, u), t[j, i])
            np.testing.assert_array_equal(oracle.tex_bilinear(t, u + np.array([2.0, -3.0])), t[j, i])
    mid = oracle.tex_bilinear(t, np.array([1.0 / 4, 1 - 0.5 / 2]))  # between texels (0, 0) and (1, 0)
    np.testing.assert_allclose(mid, 0.5 * (t[0, 0] + t[0, 1]), rtol=1e-15)
    wrap = oracle.tex_bilinear(t, np.array([0.0, 1 - 0.5 / 2]))  # left edge: halfway to the last column
    np.testing.assert_allclose(wrap, 0.5 * (t[0, 3] + t[0, 0]), rtol=1e-15)
    t5 = rng.normal(size=(3, 5, 3))
    np.testing.assert_allclose(oracle.tex_bilinear(t5, np.array([2.5 / 5, 1 - 1.5 / 3])), t5[1, 2], rtol=1e-12)


def test_height_map_slopes() -> None:
    """§7: a height rising to the right tilts the normal to -x; rising down the image tilts it to +y."""
    i = np.arange(8, dtype=float)
    ramp_x = np.tile(0.1 * i, (4, 1))
    t = oracle.height_texel_normals(ramp_x, 2.0)
    np.testing.assert_allclose(t[1, 3], np.array([-0.2, 0, 1]) / math.hypot(0.2, 1))
    ramp_down = np.tile(0.1 * np.arange(6, dtype=float)[:, None], (1, 4))
    t = oracle.height_texel_normals(ramp_down, 2.0)
    np.testing.assert_allclose(t[2, 1], np.array([0, 0.2, 1]) / math.hypot(0.2, 1))


def test_rotation_compensation_example() -> None:
    """§8's check: theta = 90°, m = (1, 0, z) must turn into -B."""
    Nh, Tp, B = oracle.tangent_frame(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.3]))
    np.testing.assert_allclose(np.cross(Nh, Tp), B)
    n = oracle.perturbed_normal(Nh, Tp, B, np.array([1.0, 0.0, 1e-9]), math.pi / 2)
    np.testing.assert_allclose(n, -B, atol=1e-8)
    u = oracle.uv_transform(np.array([0.3, 0.7]), np.ones(2), math.pi / 2, np.zeros(2))
    np.testing.assert_allclose(u, [-0.7, 0.3])


def test_tangent_frame_is_orthonormal_right_handed() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        N, T = rng.normal(size=3), rng.normal(size=3)
        Nh, Tp, B = oracle.tangent_frame(N, T)
        F = np.stack([Tp, B, Nh])
        np.testing.assert_allclose(F @ F.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(F) == pytest.approx(1.0)


def test_zero_distance_sample_is_skipped() -> None:
    """§11/§15.3: a sample at the shading point contributes nothing and leaves the result finite."""
    M = np.eye(4)
    light = Light("R", "rect", M, np.array([[0.0, 0.0], [0.1, 0.2]]), width=1, height=1, index=0)
    setup = oracle.light_setup(light, (1, 1, 1), 1.0, np.zeros(3))
    mat = oracle.ShadingMaterial(np.ones(3), 0.5, 0.04, 10.0, None, np.ones(2), 0.0, np.zeros(2))
    n = np.array([0.0, 0.0, -1.0])
    got = oracle.light_contribution(np.zeros(3), n, n, np.array([0.0, 0.0, -1.0]), mat, setup, np.ones(2, bool))
    assert np.isfinite(got).all()


def test_oracle_agrees_with_the_synthetic_room(tmp_path: Path) -> None:
    """relight.synthetic.make_room's beauty is, at covered subsamples, the spec's direct light under
    the base look plus 0.03 * baseColor ambient, computed by its own (independent) numpy code from
    exact float64 geometry. Stored as float32, beauty - D(base) must be that ambient to ~1e-5."""
    data = synthetic.make_room(width=20, height=24, samples=24, page_size=8, rect_light=True)
    data.precision = {"position": "float", "normal": "float", "tangent": "float", "uv": "float"}
    relight.write_bundle(tmp_path / "room", data)
    b = relight.open_bundle(tmp_path / "room")
    D = oracle.render(b, oracle.base_look(b), "direct")
    ids = b.geometry().surface_id
    albedo = {s.surface_id: np.array(s.material.base_color) for s in b.manifest.surfaces}
    covered = (ids != 0) & (ids == b.uv().surface_id)
    ambient = np.stack([0.03 * albedo[int(i)] if c else np.zeros(3) for i, c in zip(ids.ravel(), covered.ravel())])
    residual = (b.beauty().astype(np.float64) - D)[covered] - ambient.reshape(ids.shape + (3,))[covered]
    assert covered.sum() > 300
    assert np.abs(residual).max() <= 1e-5 * np.abs(D).max(), np.abs(residual).max()


def test_fresnel_mean_of_the_diffuse_albedo() -> None:
    """indirect.md: Fbar = R0 + (1 - R0)/21 is Schlick's F averaged over the cosine-weighted
    hemisphere: 2 int_0^1 (1 - mu)^5 mu dmu = 1/21 (midpoint quadrature, 20000 steps: error ~1e-9)."""
    mu = (np.arange(_QUAD_STEPS) + 0.5) / _QUAD_STEPS
    r0 = 0.04
    fbar = float(np.mean(2 * mu * (r0 + (1 - r0) * (1 - mu) ** 5)))
    assert fbar == pytest.approx(r0 + (1 - r0) / 21, abs=1e-8)
    e = oracle.SurfaceEntry((0.5, 0.25, 1.0), 0.6, r0, 50.0, None, None, 1.0)
    np.testing.assert_allclose(oracle.effective_diffuse_albedo(e), np.array([0.5, 0.25, 1.0]) * (1 - 0.6 * fbar),
                               rtol=1e-7)


def test_indirect_image_by_hand(tmp_path: Path) -> None:
    """Dind on pixels wholly covered by one surface (c = 1), with constant E per (surface, term),
    against the formula written out: (a' sum_t w_t E_t - a sum_t E_t) / pi with a = rt + r Fbar, w_t the
    product of the diffuse albedo ratios rt'/rt to the term's exponents; 0 where no re-shadable surface
    is seen."""
    from relight.model import IndirectIrradiance

    data = synthetic.make_room(width=8, height=10, samples=2, page_size=4)
    terms = [{}, {1: 1}, {2: 1}, {1: 2, 2: 1}]
    a = {sid: np.array([[0.3, 0.2, 0.1], [0.2, 0.2, 0.2], [0.1, 0.3, 0.2], [0.05, 0.02, 0.04]]) * sid
         for sid in (1, 2, 3, 4)}
    a = {sid: v.astype(np.float32).astype(np.float64) for sid, v in a.items()}  # as FLOAT channels store them
    ids = data.geometry.surface_id
    data.indirect = IndirectIrradiance(terms, {sid: np.where((ids == sid)[None, ..., None], a[sid][:, None, None, :], 0.0)
                                               .astype(np.float32) for sid in a}, "float")
    b = relight.open_bundle(relight.write_bundle(tmp_path / "room", data))
    look = oracle.resolve_look_doc({"relightLook": "1.0", "surfaces": {
        "Floor": {"baseColor": [0.1, 0.5, 0.9]}, "BackWall": {"reflectivity": 0.0, "r0": 0.5}}}, b.manifest, str(tmp_path),
        "<look>")
    base = oracle.base_look(b)
    got = oracle.indirect_image(b, oracle.load_inputs(b), look, base)

    def rt(e):
        return np.asarray(e.base_color) * (1 - e.reflectivity * (e.r0 + (1 - e.r0) / 21))

    def a_spec(e):  # indirect.md §4: diffuse plus the colourless specular reflection r Fbar
        return rt(e) + e.reflectivity * (e.r0 + (1 - e.r0) / 21)

    name = {s.surface_id: s.name for s in b.manifest.surfaces}
    kappa = {sid: rt(look.surfaces[name[sid]]) / rt(base.surfaces[name[sid]]) for sid in name}
    w = [np.prod([kappa[s] ** e for s, e in t.items()], axis=0) if t else np.ones(3) for t in terms]
    checked = 0
    for sid in a:
        new, old = a_spec(look.surfaces[name[sid]]), a_spec(base.surfaces[name[sid]])
        want = (new * sum(wt * at for wt, at in zip(w, a[sid])) - old * a[sid].sum(0)) / math.pi
        for y, x in zip(*np.nonzero(ids == sid)):
            np.testing.assert_allclose(got[y, x], want, rtol=1e-12, atol=1e-15)
            checked += 1
    assert checked > 50 and np.abs(got[ids == 0]).max(initial=0.0) == 0.0
    assert np.abs(got).max() > 0.01
