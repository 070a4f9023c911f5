"""The analytic oracle (relight_conformance.analytic_oracle, spec/analytic.md) against independent
ground truth: closed forms (a small far rect, a disc on its axis, the full specular lobe at normal
view as a 1D integral), the closed-form rect IB1 against the quadrature, a brute-force area sum
for off-centre lobes, the ratio estimator's page rules, the mip pyramid, footprint, trilinear
lookup and Toksvig, shading cells, and the analytic image as the many-sample limit of the Monte
Carlo one. Every reference figure is computed here, none is typed in."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import relight
from relight.model import PAGE_LIT

from relight_conformance import analytic_oracle as A
from relight_conformance import oracle as O
from relight_conformance.build import DEFAULT_CASES_DIR


def _plane(centre, n_l, e1) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    n_l = np.asarray(n_l, float) / np.linalg.norm(n_l)
    e1 = np.asarray(e1, float) - np.dot(e1, n_l) * n_l
    e1 /= np.linalg.norm(e1)
    return np.asarray(centre, float), e1, np.cross(-n_l, e1), n_l


def _rect(centre, n_l, e1, hw: float, hh: float) -> A.LightShape:
    c, e1, e2, n_l = _plane(centre, n_l, e1)
    return A.LightShape("rect", c, e1, e2, n_l, half=(hw, hh))


def _disc(centre, n_l, e1, radius: float) -> A.LightShape:
    c, e1, e2, n_l = _plane(centre, n_l, e1)
    return A.LightShape("disk", c, e1, e2, n_l, radius=radius)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _gauss(f, a: float, b: float, pieces: int = 400, order: int = 20) -> float:
    """Composite Gauss-Legendre (numpy's nodes), independent of the oracle's integrator."""
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(a, b, pieces + 1)
    lo, hi = edges[:-1, None], edges[1:, None]
    t = (lo + hi) / 2 + (hi - lo) / 2 * x
    return float(((hi - lo) / 2 * w * f(t)).sum())


# -- IB1 -----------------------------------------------------------------------------------------


def test_small_far_rect_is_cosine_times_solid_angle() -> None:
    x = np.array([0.2, -1.0, -2.0])
    n = _unit([0.2, 1.0, 0.1])
    centre = x + np.array([0.5, 3.0, -1.0])
    to = _unit(centre - x)
    light = _rect(centre, _unit([0.3, -1.0, 0.4]), [1, 0, 0], 1e-3, 5e-4)
    d2 = float(np.dot(centre - x, centre - x))
    expect = float(n @ to) * (2e-3 * 1e-3) * float(-light.n_l @ to) / d2
    got = A.integrals([(x, n, n, 10.0)], [light])[0, 2]
    assert got == pytest.approx(expect, rel=1e-6)  # (size / distance)^2 ~ 1e-7 from the point form


@pytest.mark.parametrize("n, N, centre, emit", [
    ([0.1, 0.99, 0.05], [0, 1, 0], [0.3, 0.5, -2.5], [0.1, -1, 0.3]),  # lit, unclipped
    ([0.6, 0.8, 0.0], [0, 1, 0], [1.5, -0.7, -2.0], [-1, 0.2, 0]),  # clipped by the stored normal's plane
    ([0.162, 0.975, 0.155], [0, 1, 0], [0.818, -1.038, -2.377], [-0.856, 0.206, 0.474]),  # clipped by both planes
    ([0.0, 1.0, 0.0], [0, 1, 0], [0.1, -1.0 + 2e-4, -1.9], [0, -1, 0]),  # 2e-4 above the surface
    ([0.0, 1.0, 0.0], [0, 1, 0], [0.0, -0.996, -5.5], [0, 0, 1]),  # grazing: cos_i ~ 1e-3
])
def test_rect_ib1_quadrature_equals_closed_form(n, N, centre, emit) -> None:
    x = np.array([0.1, -1.0, -2.0])
    light = _rect(centre, emit, [1, 0, 0.2], 0.4, 0.2)
    pt = (x, _unit(n), _unit(N), 60.0)
    closed = A.integrals([pt], [light])[0, 2]
    quad = A.integrals([pt], [light], closed_form=False)[0, 2]
    assert closed > 0
    assert quad == pytest.approx(closed, rel=1e-9)


@pytest.mark.parametrize("h", [0.7, 2e-4])
def test_disc_on_its_axis(h: float) -> None:
    """A disc of radius R seen from its axis at distance h: IB1 = pi R^2 / (R^2 + h^2)."""
    R = 0.4
    x = np.array([0.2, -1.2, -1.0])
    up = np.array([0.0, 1.0, 0.0])
    light = _disc(x + h * up, -up, [1, 0, 0], R)
    assert A.integrals([(x, up, up, 60.0)], [light])[0, 2] == pytest.approx(math.pi * R * R / (R * R + h * h),
                                                                              rel=1e-10)


def test_lights_behind_or_facing_away_give_zero() -> None:
    x = np.array([0.0, -1.0, -2.0])
    up = np.array([0.0, 1.0, 0.0])
    below = _rect(x - up, up, [1, 0, 0], 0.3, 0.3)  # under the surface: N^.w < 0 everywhere
    away = _rect(x + up, up, [1, 0, 0], 0.3, 0.3)  # x is behind the one-sided light
    assert not A.integrals([(x, up, up, 10.0)] * 2, [below, away]).any()


# -- IA1, IA2, IB3 --------------------------------------------------------------------------------


@pytest.mark.parametrize("s", [0.0, 10.0, 1e4, 1e6])
def test_full_lobe_at_normal_view_is_a_1d_integral(s: float) -> None:
    """n = w_o and a disc covering the hemisphere: with theta the angle of w from n, h is at theta/2,
    n.h = h.w = cos(theta/2), G' = min(1/4, cos(theta)/2) and phi = (1 - cos(theta/2))^5, so
    IA1 = 2 pi int_0^{pi/2} cos^s(theta/2) G' sin(theta) d theta, and likewise IA2 and IB3."""
    x = np.array([0.0, 0.0, -2.0])
    n = np.array([0.0, 0.0, 1.0])  # w_o = normalize(-x) = n
    light = _disc(x + n, -n, [1, 0, 0], 1e7)  # misses only 1e-7 rad at the horizon

    def parts(t: np.ndarray) -> list[np.ndarray]:
        c2 = np.cos(t / 2)
        g = np.minimum(0.25, np.cos(t) / 2)
        phi = (1 - c2) ** 5
        lobe = np.exp(s * np.log(c2)) * g * 2 * np.pi * np.sin(t)
        return [lobe, lobe * phi, np.cos(t) * 2 * np.pi * np.sin(t), (1 - phi) * np.cos(t) * 2 * np.pi * np.sin(t)]

    width = min(math.pi / 3, 40 / math.sqrt(s + 1))  # resolve the lobe, and the kink of G' at theta = pi/3
    expect = [_gauss(lambda t: parts(t)[k], 0, width) + _gauss(lambda t: parts(t)[k], width, math.pi / 3)
              + _gauss(lambda t: parts(t)[k], math.pi / 3, math.pi / 2) for k in range(4)]
    got = A.integrals([(x, n, n, s)], [light])[0]
    assert got == pytest.approx(expect, rel=1e-7, abs=1e-300)
    assert got[2] == pytest.approx(math.pi, rel=1e-12)


def _brute(x, n, N, s, light, m: int) -> np.ndarray:
    """Midpoint sum over an m x m grid on the rect light, in area form (shading.md §11's integrand)."""
    ha, hb = light.half
    a = ((np.arange(m) + 0.5) / m * 2 - 1) * ha
    b = ((np.arange(m) + 0.5) / m * 2 - 1) * hb
    wo = -x / np.linalg.norm(x)
    nwo = n @ wo
    out = np.zeros(4)
    for rows in np.array_split(np.arange(m), 20):
        A_, B_ = np.meshgrid(a, b[rows])
        d = light.centre + A_[..., None] * light.e1 + B_[..., None] * light.e2 - x
        dist = np.linalg.norm(d, axis=-1)
        w = d / dist[..., None]
        ci, cl = w @ n, -(w @ light.n_l)
        ok = (ci > 0) & (w @ N > 0) & (cl > 0)
        hv = w + wo
        h = hv / np.linalg.norm(hv, axis=-1)[..., None]
        nh, hw = h @ n, (h * w).sum(-1)
        phi = (1 - hw) ** 5
        ws = nh ** s * np.minimum(np.minimum(1 / (4 * nwo), nh / (2 * hw)), nh * ci / (2 * hw * nwo))
        jac = cl / dist ** 2 * (2 * ha / m) * (2 * hb / m)
        for k, v in enumerate((ws, ws * phi, ci, ci * (1 - phi))):
            out[k] += np.where(ok, v * jac, 0).sum()
    return out


@pytest.mark.parametrize("s, offset", [(60.0, 0.0), (1e3, 0.03), (1e4, 0.09)])
def test_lobes_match_a_brute_force_area_sum(s: float, offset: float) -> None:
    """A rect facing the mirror direction, the lobe centred (offset 0), off centre, and just past the
    edge (0.09 > half width 0.08): the quadrature agrees with a 2000^2 midpoint sum to its error."""
    x = np.array([0.0, -1.0, -2.0])
    n = np.array([0.0, 1.0, 0.0])
    wo = -x / np.linalg.norm(x)
    r = 2 * (n @ wo) * n - wo
    light = _rect(x + r + np.array([offset, 0.0, 0.0]), -r, [1, 0, 0], 0.08, 0.05)
    got = A.integrals([(x, n, n, s)], [light])[0]
    assert got == pytest.approx(_brute(x, n, n, s, light, 2000), rel=2e-5)


def test_specular_integrals_vanish_when_the_camera_is_behind_the_normal() -> None:
    x = np.array([0.0, 1.0, -2.0])  # w_o points down, n up: n.w_o < 0
    n = np.array([0.0, 1.0, 0.0])
    light = _rect(x + np.array([0.0, 1.0, -0.5]), [0, -1, 0.2], [1, 0, 0], 0.3, 0.3)
    I = A.integrals([(x, n, n, 30.0)], [light])[0]
    assert I[0] == I[1] == 0 and I[2] > 0 and 0 < I[3] <= I[2]


# -- the ratio estimator ------------------------------------------------------------------------


def _light_setup(n_samples: int, seed: int = 3) -> O.LightSetup:
    rng = np.random.default_rng(seed)
    y = np.array([0.0, 1.0, -2.0]) + rng.uniform(-0.3, 0.3, (n_samples, 3)) * [1, 0, 1]
    return O.LightSetup("L", 0, 0.36, np.array([0.0, -1.0, 0.0]), y, np.ones(3), n_samples)


def test_ratio_is_one_when_all_visible_and_zero_when_none() -> None:
    L = _light_setup(40)
    x = np.array([0.05, -0.5, -2.1])
    n = _unit([0.1, 1.0, 0.0])
    N = np.array([0.0, 1.0, 0.0])
    wo = -x / np.linalg.norm(x)
    assert A.ratio(x, n, N, wo, 80.0, L, np.ones(40, bool)) == (1.0, 1.0)
    assert A.ratio(x, n, N, wo, 80.0, L, np.zeros(40, bool)) == (0.0, 0.0)
    V = np.arange(40) % 3 == 0
    R_s, R_d = A.ratio(x, n, N, wo, 80.0, L, V)
    assert 0 < R_s < 1 and 0 < R_d < 1 and R_s != R_d  # the two weights differ


def test_ratio_without_contributing_samples_is_the_visible_fraction() -> None:
    L = _light_setup(10)
    x = np.array([0.0, 3.0, -2.0])  # above the light's samples: N^.w_i < 0 for all of them
    N = np.array([0.0, 1.0, 0.0])
    wo = -x / np.linalg.norm(x)
    V = np.array([1, 1, 1, 0, 0, 0, 0, 0, 0, 0], bool)
    assert A.ratio(x, N, N, wo, 10.0, L, V) == (0.3, 0.3)


# -- prefiltering ---------------------------------------------------------------------------------


def _texels(h: int, w: int, seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return O.normalize_texels(rng.normal(size=(h, w, 3)) * [0.4, 0.4, 1.0] + [0, 0, 1.2])


def test_mip_pyramid_sizes_means_and_wrap() -> None:
    t = _texels(3, 5)
    levels = A.mip_pyramid(t)
    assert [lv.shape[:2] for lv in levels] == [(3, 5), (2, 3), (1, 2), (1, 1)]
    # level 1 texel (i=2, j=1): columns 4 and 5 % 5 = 0, rows 2 and 3 % 3 = 0
    assert np.array_equal(levels[1][1, 2], (t[2, 4] + t[2, 0] + t[0, 4] + t[0, 0]) / 4)
    assert np.linalg.norm(levels[-1][0, 0]) < 1  # not renormalised


def test_level_zero_is_the_bilinear_lookup_and_levels_blend_linearly() -> None:
    t = _texels(8, 6)
    levels = A.mip_pyramid(t)
    rng = np.random.default_rng(7)
    for u in rng.uniform(-3, 3, (20, 2)):
        assert np.array_equal(A.tex_trilinear(levels, u, 0.0), O.tex_bilinear(t, u))
        a, b = O.tex_bilinear(levels[1], u), O.tex_bilinear(levels[2], u)
        assert np.allclose(A.tex_trilinear(levels, u, 1.25), 0.75 * a + 0.25 * b, rtol=0, atol=1e-15)
        top = len(levels) - 1
        assert np.array_equal(A.tex_trilinear(levels, u, float(top)), O.tex_bilinear(levels[top], u))


def test_constant_map_keeps_the_shininess() -> None:
    v = _unit([0.3, -0.2, 0.9])
    levels = A.mip_pyramid(np.broadcast_to(v, (16, 16, 3)).copy())
    Nh, Tp = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    B = np.cross(Nh, Tp)
    for lam in (0.0, 1.5, 4.0):
        m = A.tex_trilinear(levels, np.array([0.37, 0.81]), lam)
        n, s2 = A.prefiltered_normal(Nh, Tp, B, m, 0.3, 5000.0)
        assert s2 == pytest.approx(5000.0, rel=1e-9)
        assert np.allclose(n, O.perturbed_normal(Nh, Tp, B, v, 0.3), atol=1e-14)


def test_toksvig_widens_with_shorter_vectors() -> None:
    assert A.toksvig(1.0, 300.0) == 300.0
    assert A.toksvig(0.5, 1.0) == pytest.approx(0.5 / 1.0)  # l s / (l + s (1 - l)) = 0.5 / 1
    assert A.toksvig(0.9, 1e6) == pytest.approx(9.0, rel=1e-5)  # a sharp lobe is limited by the spread
    assert A.toksvig(0.7, 0.0) == 0.0
    n, s2 = A.prefiltered_normal(np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0]),
                                 np.zeros(3), 0.0, 200.0)
    assert s2 == 0.0 and np.array_equal(n, np.array([0.0, 1.0, 0.0]))  # |m_bar| = 0: flat, Toksvig's limit s' = 0


def test_mip_level_clamps() -> None:
    assert A.mip_level(0.0, 4) == 0.0
    assert A.mip_level(0.5, 4) == 0.0
    assert A.mip_level(8.0, 4) == 3.0
    assert A.mip_level(1e9, 4) == 4.0


def _case_inputs(bundle: str) -> tuple[relight.Bundle, O.Inputs]:
    b = relight.open_bundle(DEFAULT_CASES_DIR / "bundles" / bundle)
    return b, O.load_inputs(b)


def test_footprint_is_the_uv_step_in_texels() -> None:
    """On the wall (a plane in perspective, so the UV steps change slowly across the image) the
    footprint is (cell width in UV subsamples) * the larger of the two axes' shorter neighbour
    difference, in texels of the 16 x 16 map."""
    b, inp = _case_inputs("wall-small")
    mats = O.effective_materials(b, O.load_look_file(str(DEFAULT_CASES_DIR / "looks" / "tiled.json"), b.manifest))
    mat = mats[1]
    inner = np.argwhere(inp.uid == 1)
    j, i = [int(v) for v in inner[len(inner) // 2]]

    def texels(dj: int, di: int) -> float:
        d = O.uv_transform(inp.uv[j + dj, i + di], mat.uv_scale, mat.theta, mat.uv_offset) \
            - O.uv_transform(inp.uv[j, i], mat.uv_scale, mat.theta, mat.uv_offset)
        return math.hypot(d[0] * 16, d[1] * 16)

    d_x = min(texels(0, 1), texels(0, -1))
    d_y = min(texels(1, 0), texels(-1, 0))
    assert 2 < max(d_x, d_y) < 6  # the tiled map is minified: levels 1-3 of the pyramid are read
    assert A.uv_footprint(inp, mat, i, j, 1, 2.0, (16, 16)) == pytest.approx(2 * max(d_x, d_y), rel=1e-6)
    assert A.uv_footprint(inp, mat, i, j, 99, 1.0, (16, 16)) == 0.0  # no neighbour of that surface


# -- shading cells and the image -----------------------------------------------------------------


def test_cells_cover_every_covered_subsample_once() -> None:
    _, inp = _case_inputs("ss-2-2")
    m = inp.manifest
    S = max(m.ss_geometry, m.ss_uv)
    W, H = m.resolution
    for k in (1, 2):
        total = sum(cnt for py in range(H) for px in range(W) for *_, cnt in A.shading_cells(inp, px, py, k))
        covered = sum(len(A.shading_cells(inp, px, py, S)) for py in range(H) for px in range(W))
        assert total == covered


def test_bad_shading_rates_are_refused() -> None:
    for k in (0, 3, 5, 2.5, True):
        with pytest.raises(ValueError, match="shading rate"):
            A.check_shading_rate(k, 4)
    assert A.check_shading_rate(None, 4) == 4


def test_every_subsample_with_mc_is_the_1_0_image() -> None:
    b, inp = _case_inputs("ss-2-2")
    look = O.load_look_file(str(DEFAULT_CASES_DIR / "looks" / "empty.json"), b.manifest)
    mats = O.effective_materials(b, look)
    lights = O._lights_under(inp, look)
    ref = O.direct_image(inp, mats, lights)
    got = A.direct_image(inp, mats, lights, "mc", False, 2)
    assert np.allclose(got, ref, rtol=1e-13, atol=0)


def test_lit_pages_are_unshadowed_and_occluded_pages_black() -> None:
    """Two lights with different page classes: where light 0's page is lit and light 1's occluded,
    the analytic L_o is light 0's unshadowed U of the four integrals (R = 1, no sample looked at)
    and nothing of light 1; where both are lit it is U_0 + U_1."""
    b, inp = _case_inputs("floor-per-light")
    look = O.load_look_file(str(DEFAULT_CASES_DIR / "looks" / "empty.json"), b.manifest)
    mats = O.effective_materials(b, look)
    lights = O._lights_under(inp, look)
    img = A.direct_image(inp, mats, lights, "analytic")
    m = inp.manifest
    shapes = [A.light_shape(l, inp.c) for l in sorted(m.lights, key=lambda l: l.index)]
    seen = set()
    for py in range(m.resolution[1]):
        for px in range(m.resolution[0]):
            sid = int(inp.gid[py, px])
            classes = tuple(int(v.page_class[py // m.page_size, px // m.page_size]) for v in inp.vis)
            if sid == 0 or sid != int(inp.uid[py, px]) or classes not in ((1, 0), (1, 1)) or classes in seen:
                continue
            Nh, _, _ = O.tangent_frame(inp.N[py, px], inp.T[py, px])
            mat = mats[sid]
            U = np.zeros(3)
            for li in range(len(lights)):
                if classes[li] == PAGE_LIT:
                    IA1, IA2, IB1, IB3 = A.integrals([(inp.P[py, px], Nh, Nh, mat.s)], [shapes[li]])[0]
                    U += lights[li].L_e * (mat.r * (mat.s + 2) / (2 * math.pi) * (mat.R0 * IA1 + (1 - mat.R0) * IA2)
                                           + mat.rho / math.pi * ((1 - mat.r) * IB1 + mat.r * (1 - mat.R0) * IB3))
            assert np.allclose(img[py, px], U, rtol=1e-12, atol=0)
            seen.add(classes)
    assert seen == {(1, 0), (1, 1)}


def test_analytic_is_the_many_sample_limit_of_monte_carlo() -> None:
    """4096 stratified samples on lit pages: the MC image converges to the analytic one."""
    b = relight.open_bundle(DEFAULT_CASES_DIR / "bundles" / "samples-4096")
    look = O.load_look_file(str(DEFAULT_CASES_DIR / "looks" / "empty.json"), b.manifest)
    mc = O.render(b, look, "direct")
    an = O.render(b, look, "direct", estimator="analytic")
    assert np.abs(an - mc).max() <= 2e-3 * np.abs(mc).max()  # measured 1.5e-4: 4096-sample MC noise


def test_delta_with_the_base_look_is_the_beauty(tmp_path: Path) -> None:
    b = relight.open_bundle(DEFAULT_CASES_DIR / "bundles" / "room-small")
    base = O.base_look(b)
    img = O.render(b, base, "delta", estimator="analytic", prefilter=True)
    assert np.array_equal(img, O.load_inputs(b).beauty)


# -- the runner's side of the request ------------------------------------------------------------

_UNSUPPORTING = '''
import sys
from relight_conformance import oracle_runtime
argv = sys.argv[1:]
asked = [a for a in argv if a in ("--estimator", "--prefilter", "--shading-rate")]
if asked or "{always}" == "yes":
    if "{write}" == "yes":
        open(argv[argv.index("-o") + 1], "wb").write(b"x")
    print("RELIGHT-UNSUPPORTED: estimator analytic", file=sys.stderr)
    sys.exit(2)
sys.exit(oracle_runtime.main(argv))
'''


def _runtime(tmp_path: Path, always: bool = False, write: bool = False) -> list[str]:
    import sys

    script = tmp_path / f"unsupporting_{always}_{write}.py"
    script.write_text(_UNSUPPORTING.replace("{always}", "yes" if always else "no").replace("{write}",
                                                                                           "yes" if write else "no"))
    return [sys.executable, str(script)]


def test_request_arguments_follow_the_manifest() -> None:
    from relight_conformance.runner import load_cases

    _, cases = load_cases()
    by_id = {c.id: c for c in cases}
    assert by_id["analytic/prefilter-rate-1"].request() == ["--estimator", "analytic", "--prefilter",
                                                           "--shading-rate", "1"]
    assert by_id["analytic/mc-rate-1"].request() == ["--shading-rate", "1"]
    assert by_id["lights/disc"].request() == []
    assert all(c.request() for c in cases if c.group == "analytic")


def test_unsupported_requests_are_skipped_not_failed(tmp_path: Path) -> None:
    from relight_conformance.runner import run_suite

    suite = run_suite(_runtime(tmp_path), filters=["analytic/mc-rate-1", "analytic/tiny-light", "lights/disc"],
                      report_dir=tmp_path / "report")
    status = {r.case.id: (r.passed, r.skipped) for r in suite.results}
    assert status == {"analytic/mc-rate-1": (False, True), "analytic/tiny-light": (False, True),
                      "lights/disc": (True, False)}
    assert suite.passed and not suite.failures
    assert suite.skipped[0].unsupported == "estimator analytic"
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## Skipped (unsupported)" in md and "| analytic/tiny-light | `--estimator analytic` | estimator analytic |" in md
    assert "skipped (unsupported)" in (tmp_path / "report" / "index.html").read_text()


def test_unsupported_without_a_request_or_with_an_output_fails(tmp_path: Path) -> None:
    from relight_conformance.runner import run_suite

    suite = run_suite(_runtime(tmp_path, always=True), filters=["lights/disc"])
    assert not suite.passed and "requests no option" in suite.failures[0].reason
    suite = run_suite(_runtime(tmp_path, write=True), filters=["analytic/mc-rate-1"])
    assert not suite.passed and "wrote" in suite.failures[0].reason


# -- the measured approximation errors that spec/analytic.md §8 builds on -------------------------


def test_disc_polygon_and_ib3_errors_are_as_stated() -> None:
    """The bounds the tolerances rely on (§8.1, python -m relight_conformance.analytic_errors): the
    32-gon is within 1e-5 of a disc one radius away, off by a large fraction at the rim of a disc
    1e-3 radii away, and IB3's form-factor approximation is within 3 % of IB1."""
    from relight_conformance import analytic_errors as E

    assert E.disc_error_parallel(1.0, points=12) < 1e-5
    assert E.disc_error_parallel(3e-3, points=12) > 0.1
    assert E.ib3_error(count=60)[0] < 0.03
