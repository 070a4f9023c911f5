"""The indirect terms of the bake (relight_tools.indirect, spec/indirect.md) against independent truths:

* an analytic one: inside a sphere of diffuse albedo rho lit by a small disc, every point receives
  the same irradiance from each bounce order (a sphere's form factor dA/A does not depend on the
  receiver), so with the sphere split into a lower and an upper half the exact terms are known;
* Mitsuba's own ``path`` integrator: the terms of a demo scene summed over all terms equal the total
  indirect irradiance it estimates from the same points (energy conservation of the split);
* the scene's integrator depth is what the bake uses (issue #13 item 3).
"""

from __future__ import annotations

import itertools
import math
from math import comb
from pathlib import Path

import numpy as np
import pytest

from relight import open_bundle
from relight_tools.bake import BakeOptions, band_frame, bake, shadow_offset
from relight_tools.indirect import (
    FOLDS, IndirectTracer, bounce_cap, bundle_scheme, collect, effective_albedo, project, scene_depths, study_scheme,
    term_list,
)
from relight_tools.mitsuba_env import mitsuba
from relight_tools.render import AovRenderer
from relight_tools.scene import load_scene
from relight_tools.scenes import SCENES, write_ply

#: Light disc radius and radiance inside the unit sphere (world units).
DISC_R = 0.02
DISC_L = 2500.0
#: Albedos of the lower and upper half (per channel: the split must hold channel by channel).
RHO_LOW = (0.5, 0.3, 0.7)
RHO_UP = (0.8, 0.6, 0.4)
#: Tessellation of each half: rings x segments. A facet deviates from the sphere by half its angle
#: delta = (pi / 2) / RINGS at most; the form factor's two cosines and the distance change by
#: O(delta^2) relative: (pi / 96)^2 ~ 1.1e-3. The disc blocks (pi r^2) / (4 pi) ~ 1e-4 of the view.
RINGS, SEGMENTS = 48, 192
GEOMETRY_TOL = 3e-3
#: Standard errors allowed between an estimate and its truth: a 5-sigma event has probability
#: 6e-7, so a correct tracer never fails; and every test first checks that its standard error is
#: small enough (POWER_REL) for a real error of a few percent to show.
Z_MAX = 5.0
POWER_REL = 0.01


def _half_sphere(path: Path, upper: bool) -> None:
    """Unit half-sphere (y >= 0 or y <= 0) as a PLY with *inward* facet winding (geometric normal to
    the centre) and flat normals; no UVs needed (unit metric UVs written)."""
    th = np.linspace(0.0, math.pi / 2, RINGS + 1)  # polar angle from the pole of this half
    ph = np.linspace(0.0, 2 * math.pi, SEGMENTS + 1)
    s = 1.0 if upper else -1.0
    T, P = np.meshgrid(th, ph, indexing="ij")
    pos = np.stack([np.sin(T) * np.cos(P), s * np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    uv = np.stack([P / (2 * math.pi), T / (math.pi / 2)], -1).reshape(-1, 2)
    faces = []
    row = SEGMENTS + 1
    for i in range(RINGS):
        for j in range(SEGMENTS):
            a, b, c, d = i * row + j, i * row + j + 1, (i + 1) * row + j, (i + 1) * row + j + 1
            for tri in ((a, c, b), (b, c, d)):
                p0, p1, p2 = pos[list(tri)]
                n = np.cross(p1 - p0, p2 - p0)
                if np.linalg.norm(n) < 1e-12:
                    continue
                faces.append(tri if np.dot(n, p0 + p1 + p2) < 0 else tri[::-1])  # normal towards the centre
    write_ply(path, pos, -pos, uv, np.array(faces))


def _sphere_scene(folder: Path, max_depth: int | None) -> Path:
    for name, up in (("Low", False), ("Up", True)):
        _half_sphere(folder / f"{name}.ply", up)

    def half(name, rho):
        return (f'<shape type="ply" id="{name}"><string name="filename" value="{name}.ply"/>'
                '<boolean name="face_normals" value="true"/><bsdf type="relight">'
                f'<rgb name="base_color" value="{", ".join(map(str, rho))}"/>'
                '<float name="reflectivity" value="0.0"/></bsdf></shape>')

    integ = "" if max_depth is None else (f'<integrator type="path"><integer name="max_depth" value="{max_depth}"/>'
                                         "</integrator>")
    xml = f"""<?xml version="1.0"?>
<scene version="3.0.0">
{integ}
<sensor type="perspective"><float name="fov" value="70"/>
<transform name="to_world"><lookat origin="0.1, 0.35, 0.45" target="0.3, -0.6, -1" up="0, 1, 0"/></transform>
<film type="hdrfilm"><integer name="width" value="24"/><integer name="height" value="20"/><rfilter type="box"/></film>
</sensor>
{half("Low", RHO_LOW)}
{half("Up", RHO_UP)}
<shape type="disk" id="Lamp"><transform name="to_world"><scale value="{DISC_R}"/><rotate x="1" angle="90"/></transform>
<bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>
<emitter type="area"><rgb name="radiance" value="{DISC_L}, {DISC_L}, {DISC_L}"/></emitter></shape>
</scene>
"""
    p = folder / "sphere.xml"
    p.write_text(xml)
    return p


def _run(scheme, seq) -> int:
    """The term index a path with re-shadable diffuse bounces ``seq`` (surface ids, from x0 out) ends in."""
    col = {sid: k for k, sid in enumerate(scheme.surface_ids, start=1)}
    state = 0
    for sid in seq:
        state = int(scheme.table[state, col[sid]])
    return int(scheme.output[state])


def _sphere_truth(scheme, max_bounces: int) -> np.ndarray:
    """Exact E per term of ``scheme``, float64 [T, 3], at any point of the sphere (Low = 1, Up = 2).

    The disc emits phi = pi L pi r^2 into y < 0, all of it onto the lower half: a path whose last
    bounce (before the light) is on the upper half carries nothing. From a sphere point, the rest of
    the sphere is seen with the form factor dA/A (A = 4 pi), so a half contributes half of its uniform
    radiosity: a path x0 -> s_1 -> ... -> s_k (= Low) -> light brings
    (phi / A) rho_low prod_{i<k} (rho_{s_i} / 2) to x0, whatever x0 is."""
    e_d = math.pi * DISC_L * math.pi * DISC_R**2 / (4 * math.pi)
    rho = {1: np.array(RHO_LOW), 2: np.array(RHO_UP)}
    out = np.zeros((len(scheme.terms), 3))
    for k in range(1, max_bounces + 1):
        for seq in itertools.product((1, 2), repeat=k):
            if seq[-1] != 1:
                continue
            v = e_d * rho[1] * np.prod([rho[s] / 2 for s in seq[:-1]], axis=0)
            out[_run(scheme, seq)] += v
    return out


def _assert_close(est: np.ndarray, se: np.ndarray, truth: np.ndarray, sys_rel: float, what: str) -> None:
    assert np.all(se <= POWER_REL * np.maximum(np.abs(truth), 1e-3)), f"{what}: too noisy to test (se {se})"
    tol = Z_MAX * se + sys_rel * np.abs(truth)
    assert np.all(np.abs(est - truth) <= tol), f"{what}: {est} vs exact {truth} (tolerance {tol})"


def test_schemes() -> None:
    ids = [1, 2, 4, 7]
    for order in range(4):
        tr = bundle_scheme(ids, order, "truncate")
        # truncate: exactly the monomials of degree <= order, in term_list's order
        assert tr.terms == term_list(ids, order) and len(tr.terms) == comb(len(ids) + order, order)
        if order:
            # last: order-(D-1) prefix monomials times every power of the D-th surface up to the cap
            last = bundle_scheme(ids, order, "last", cap=6)
            assert len({tuple(sorted(t.items())) for t in last.terms}) == len(last.terms)
            assert all(sum(t.values()) <= 6 for t in last.terms) and {} in last.terms
    # the folds on explicit paths (the term index of a bounce sequence)
    tr, last = bundle_scheme(ids, 1, "truncate"), bundle_scheme(ids, 1, "last", cap=3)
    assert tr.terms[_run(tr, [2, 7, 7, 1])] == {2: 1}
    assert last.terms[_run(last, [2, 7, 7, 1])] == {2: 3}  # the tail on the first surface, capped at 3
    last2 = bundle_scheme(ids, 2, "last", cap=8)
    assert last2.terms[_run(last2, [2, 7, 1, 1, 4])] == {2: 1, 7: 4}
    assert last2.terms[_run(last2, [])] == {} and last2.terms[_run(last2, [4])] == {4: 1}
    with pytest.raises(ValueError):
        bundle_scheme(ids, 1, "nearest")


def test_study_projection() -> None:
    """The study's one trace, summed into a bundle scheme, gives every path the term that scheme's own
    machine gives it; the exact projection keeps each path's full monomial."""
    ids = [1, 2, 3]
    study = study_scheme(ids, 2, cap=5)
    rng = np.random.default_rng(0)
    for target in [bundle_scheme(ids, D, f, 5) for D in (0, 1, 2) for f in FOLDS] + [None]:
        terms, index = project(study, target)
        for _ in range(300):
            seq = list(rng.choice(ids, size=rng.integers(0, 6)))
            j = _run(study, seq)
            want = target.terms[_run(target, seq)] if target else {s: seq.count(s) for s in set(seq)}
            assert terms[index[j]] == want, (seq, target)
        E = rng.random((4, len(study.states), 3))
        np.testing.assert_allclose(collect(E, index, len(terms)).sum(1), E.sum(1))


def test_effective_albedo() -> None:
    # r = 0: the base colour; r = 1, R0 = 1: nothing diffuse; Schlick's cosine-weighted mean is 1/21
    np.testing.assert_allclose(effective_albedo((0.5, 0.2, 1.0), 0.0, 0.04), (0.5, 0.2, 1.0))
    np.testing.assert_allclose(effective_albedo((0.5, 0.5, 0.5), 1.0, 1.0), 0.0, atol=1e-15)
    mu = (np.arange(200000) + 0.5) / 200000
    np.testing.assert_allclose(2 * np.mean((1 - mu) ** 5 * mu), 1 / 21, rtol=1e-6)


@pytest.mark.parametrize("order, fold, max_depth", [(1, "last", 5), (2, "last", 5), (1, "truncate", 5)])
def test_sphere_terms_are_exact(tmp_path, order, fold, max_depth) -> None:
    """Bake the two-half sphere (the scene's max_depth 5: up to 3 bounces, so both folds act) and compare
    every stored term of the bundle with the analytic irradiance."""
    xml = _sphere_scene(tmp_path, max_depth=max_depth)
    res = bake(xml, ["Low", "Up"], tmp_path / "b", BakeOptions(
        samples={"*": 1}, ss_geometry=1, ss_uv=1, beauty_spp=1, indirect_spp=1024, indirect_order=order,
        indirect_fold=fold, progress=False))
    assert res.max_depth == max_depth  # the scene's integrator, not a default (issue #13 item 3)
    b = open_bundle(res.path)
    ind = b.indirect()
    scheme = bundle_scheme([1, 2], order, fold, max(order, bounce_cap(max_depth)))
    assert ind.terms == scheme.terms
    truth = _sphere_truth(scheme, bounce_cap(max_depth))
    sid = b.geometry().surface_id
    for s in (1, 2):
        cov = sid == s
        assert cov.sum() > 40
        for t, term in enumerate(ind.terms):
            px = ind.E[s][t][cov]  # float32 [n, 3], one independent estimate per pixel
            est, se = px.mean(0), px.std(0, ddof=1) / math.sqrt(px.shape[0])
            if not truth[t].any():
                # no path of this term exists (the constant term: emission seen from x0 is direct light;
                # paths whose last bounce is on the unlit upper half)
                assert np.all(px == 0), f"surface {s} term {term}: {est}"
            else:
                # half storage rounds each value by <= 2^-11 relative, far inside GEOMETRY_TOL
                _assert_close(est, se, truth[t], GEOMETRY_TOL, f"surface {s} term {term}")
        # outside its coverage a surface's terms are 0 (spec/indirect.md §2)
        assert np.all(ind.E[s][:, ~cov] == 0)


def _points(info, name_ss: int, every: int):
    mi = mitsuba()
    rend = AovRenderer(mi, info.scene, info.camera, name_ss, "p:position,n:sh_normal,g:geo_normal,s:shape_index")
    by_reg = {s.registry_id: s.surface_id for s in info.surfaces}
    p, n, g, sid = band_frame(rend.rows(0, rend.height), info.camera.position, by_reg)
    keep = sid != 0
    p, n, g = p[keep][::every], n[keep][::every], g[keep][::every]
    return p + shadow_offset(p)[:, None] * g, n, g


def _mitsuba_indirect(info, origins, n_sh, n_g, spp: int, max_depth: int, seed: int) -> np.ndarray:
    """Total indirect irradiance per point, float64 [n, 3], from Mitsuba's own ``path`` integrator:
    pi * mean(L(x0, w) - Le(x1)) over cosine-distributed w, where L is the path integrator's radiance
    along w with max_depth - 1 (x1 is its depth 0) and Le the emission it adds at x1 (the direct light)."""
    mi = mitsuba()
    import drjit as dr

    m = origins.shape[0]
    idx = dr.arange(mi.UInt32, m * spp)
    pt = idx // spp

    def vec(a, cls):
        return dr.gather(cls, cls(*[a[:, j].astype(np.float32) for j in range(3)]), pt)

    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, m * spp)
    d = mi.Frame3f(vec(n_sh, mi.Vector3f)).to_world(mi.warp.square_to_cosine_hemisphere(sampler.next_2d()))
    ok = dr.dot(d, vec(n_g, mi.Vector3f)) > 0
    ray = mi.Ray3f(vec(origins, mi.Point3f), d)
    integ = mi.load_dict({"type": "path", "max_depth": max_depth - 1})
    L, _, _ = integ.sample(info.scene, sampler, ray, None, ok)
    si = info.scene.ray_intersect(ray, ok)
    val = dr.select(ok, L - si.emitter(info.scene).eval(si, ok), 0.0)
    return np.stack([np.asarray(val[j], np.float64) for j in range(3)], 1).reshape(m, spp, 3).mean(1) * math.pi


@pytest.mark.parametrize("name", ["curved-tiny", "bathroom-small-tiny"])
def test_terms_sum_to_mitsuba_indirect(name) -> None:
    """Energy conservation of the split: sum over the terms (order 1, so the fold is exercised) of
    every point = Mitsuba's total indirect irradiance there. Per point the two estimates are
    independent and unbiased for the same value, so their differences average to 0 within Z_MAX
    standard errors (measured from the differences themselves)."""
    sc = SCENES[name]
    info = load_scene(sc.xml, list(sc.surfaces))
    md, rr = scene_depths(info)
    assert md == 8  # the demo scenes' integrator
    o, n, g = _points(info, 1, 37)
    spp = 256
    mi = mitsuba()
    ids = sorted(s.surface_id for s in info.surfaces)
    tracer = IndirectTracer(mi, info, bundle_scheme(ids, 1, "last", bounce_cap(md)), md, rr)
    ours = tracer.trace(o, n, g, spp, seed=3).sum(axis=1)
    ref = _mitsuba_indirect(info, o, n, g, spp, md, seed=5)
    diff = ours - ref
    est = diff.mean(0)
    se = diff.std(0, ddof=1) / math.sqrt(diff.shape[0])
    scale = ref.mean(0)
    assert o.shape[0] > 200
    assert np.all(se <= POWER_REL * scale), f"too noisy to test: se {se} of {scale}"
    assert np.all(np.abs(est) <= Z_MAX * se), f"sum of terms - Mitsuba = {est} (se {se}, mean {scale})"


def test_bake_depth_follows_the_scene(tmp_path) -> None:
    """Issue #13 item 3: the beauty and the terms use the scene's max_depth unless one is given."""
    xml = _sphere_scene(tmp_path, max_depth=3)
    info = load_scene(xml, ["Low", "Up"])
    assert scene_depths(info) == (3, 5)
    opts = dict(samples={"*": 1}, ss_geometry=1, ss_uv=1, beauty_spp=1, indirect_spp=4, progress=False)
    r = bake(xml, ["Low", "Up"], tmp_path / "a", BakeOptions(**opts))
    assert r.max_depth == 3
    # max_depth 3: only once-bounced light (no term of degree 2); the upper half's term is 0 everywhere
    ind = open_bundle(r.path).indirect()
    assert ind.terms == [{}, {1: 1}, {2: 1}]
    assert np.all(ind.E[1][2] == 0) and ind.E[1][1].any()
    r = bake(xml, ["Low", "Up"], tmp_path / "b", BakeOptions(max_depth=5, **opts))
    assert r.max_depth == 5
    unbounded = _sphere_scene(tmp_path, max_depth=None)
    assert scene_depths(load_scene(unbounded, ["Low", "Up"]))[0] == -1  # Mitsuba's default path: unbounded


def test_indirect_needs_a_beauty(tmp_path) -> None:
    xml = _sphere_scene(tmp_path, max_depth=3)
    with pytest.raises(ValueError, match="need a beauty"):
        bake(xml, ["Low", "Up"], tmp_path / "a", BakeOptions(beauty_spp=0, indirect=True, progress=False))
    r = bake(xml, ["Low", "Up"], tmp_path / "b", BakeOptions(samples={"*": 1}, ss_geometry=1, ss_uv=1, beauty_spp=1,
                                                           indirect=False, progress=False))
    b = open_bundle(r.path)
    assert r.indirect_terms == 0 and b.indirect() is None and "composite:indirect" not in b.manifest.features


def test_study_evaluation_is_the_spec_formula() -> None:
    """relight_tools.indirect_study.evaluate_indirect: 0 exactly at the base look, and spec/indirect.md §4
    written out by hand for one pixel, two surfaces and three terms."""
    from relight_tools.indirect_study import evaluate_indirect

    rng = np.random.default_rng(1)
    terms = [{}, {1: 1}, {1: 1, 2: 2}]
    E = {1: rng.random((3, 2, 2, 3)), 2: rng.random((3, 2, 2, 3))}
    cover = {1: np.array([[1.0, 0.25], [0.0, 0.5]]), 2: np.array([[0.0, 0.75], [1.0, 0.5]])}
    rt = {1: np.array([0.7, 0.6, 0.5]), 2: np.array([0.2, 0.0, 0.4])}
    assert np.all(evaluate_indirect(terms, E, cover, rt, dict(rt)) == 0)
    new = {1: np.array([0.1, 0.3, 0.9]), 2: np.array([0.4, 0.5, 0.2])}
    got = evaluate_indirect(terms, E, cover, rt, new)
    k1 = new[1] / rt[1]
    k2 = np.array([new[2][0] / rt[2][0], 1.0, new[2][2] / rt[2][2]])  # kappa := 1 where rt = 0
    w = [np.ones(3), k1, k1 * k2**2]
    y, x = 0, 1
    want = sum(cover[s][y, x] / math.pi * (new[s] * sum(w[t] * E[s][t, y, x] for t in range(3))
                                           - rt[s] * E[s][:, y, x].sum(0)) for s in (1, 2))
    np.testing.assert_allclose(got[y, x], want, rtol=1e-12)
