"""The Mitsuba bake: validity, camera and G-buffer invariants, visibility against independent Mitsuba
ray queries, streaming page classification, the self-shadowing offset and bad-scene errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scene_util import RELIGHT_DIFFUSE, TINY_SCENES, floor_xml, run_cli, write_scene

import relight
from relight import open_bundle
from relight.visibility import build_light_visibility, dense_visibility
from relight_tools import bake as bake_mod
from relight_tools.bake import (
    BakeOptions, bake, covered_geometry, parse_precision, parse_samples, shadow_offset, shadow_origins,
)
from relight_tools.render import ray_test_pairs
from relight_tools.mitsuba_env import mitsuba
from relight_tools.scene import SceneError, load_scene
from relight_tools.scenes import SCENES, UV_METRES

#: Stored normals and tangents are half precision: components round by <= 2^-11 relative, so a
#: unit vector's length and direction move by ~1e-3 at most.
HALF_UNIT_TOL = 2e-3
#: Direction of a stored float32 camera-relative position vs the exact camera ray: float32 rounding
#: of the hit point (~1e-7 relative) plus Mitsuba's float32 camera matrix (~1e-7): 1e-5 rad leaves
#: a 50x margin and still detects a half-subsample shift (~1e-3 rad at these resolutions).
CAMERA_RAY_TOL = 1e-5
#: Fraction of (subsample, light sample) pairs that may disagree with Mitsuba's own spawn_ray_to /
#: ray_test among pairs that matter (cos > 0.01 at both ends). Only segments that pass within the
#: two offsets' difference (~1e-5 relative, i.e. tens of micrometres) of an occluder's edge can
#: differ; measured 1.5e-4 on the tiny demo scenes, so 2e-3 is a 10x margin.
VIS_MISMATCH_TOL = 2e-3
#: Positions of one subsample rendered in different crop bands: a few float32 ulps of ~3 m (2.4e-7).
BAND_POSITION_TOL = 1e-5
#: UVs are metric (scenes.UV_METRES); float32 positions (~3 m, ulp 2.4e-7) keep u, v to ~1e-6.
UV_TOL = 1e-4


def _camera_dirs(man, hs: int, ws: int) -> np.ndarray:
    """World ray directions float64 [hs, ws, 3] through subsample centres, from the USD camera only."""
    cam = man.camera
    f = cam.focal_length
    j, i = np.mgrid[0:hs, 0:ws]
    x = (2 * (i + 0.5) / ws - 1) * (cam.horizontal_aperture / 2) / f
    y = (1 - 2 * (j + 0.5) / hs) * (cam.vertical_aperture / 2) / f
    d = np.stack([x, y, -np.ones_like(x)], -1) @ np.asarray(cam.transform)[:3, :3].T
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


@pytest.mark.parametrize("name", TINY_SCENES)
def test_bake_is_valid_and_timed(tiny_bakes, name, record_property):
    r = tiny_bakes[name]
    rep = relight.validate(r.path)
    assert rep.ok, rep.to_text()
    assert not rep.warnings, rep.to_text()
    b = open_bundle(r.path)
    sc = SCENES[name]
    m = b.manifest
    assert m.resolution == (sc.width, sc.height)
    assert [l.name for l in m.lights] == list(sc.lights)
    assert [s.name for s in m.surfaces] == list(sc.surfaces)
    assert "composite:delta" in m.features and b.beauty() is not None
    assert np.isfinite(b.beauty()).all() and b.beauty().mean() > 0
    for light in m.lights:  # the exact radiance mapping
        assert light.intensity == 1.0 and light.exposure == 0.0 and light.normalize is False
    record_property("bake_seconds", r.timings["total"])
    print(f"\n{name}: bake {r.timings['total']:.2f} s ({', '.join(f'{k} {v:.2f}' for k, v in r.timings.items())})")


@pytest.mark.parametrize("name", TINY_SCENES)
def test_camera_relative_positions_follow_the_usd_camera(tiny_bakes, name):
    b = open_bundle(tiny_bakes[name].path)
    g = b.geometry()
    cov = g.surface_id != 0
    d = _camera_dirs(b.manifest, *cov.shape)[cov]
    p = g.P.astype(np.float64)[cov]
    pd = p / np.linalg.norm(p, axis=-1, keepdims=True)
    ang = np.arccos(np.clip((pd * d).sum(-1), -1, 1))
    assert ang.max() < CAMERA_RAY_TOL, ang.max()


@pytest.mark.parametrize("name", TINY_SCENES)
def test_gbuffer_invariants(tiny_bakes, name):
    b = open_bundle(tiny_bakes[name].path)
    g, u = b.geometry(), b.uv()
    m = b.manifest
    cov = g.surface_id != 0
    N, T, P = (a.astype(np.float64)[cov] for a in (g.N, g.T, g.P))
    assert np.abs(np.linalg.norm(N, axis=-1) - 1).max() < HALF_UNIT_TOL
    assert np.abs(np.linalg.norm(T, axis=-1) - 1).max() < HALF_UNIT_TOL
    assert ((N * -P).sum(-1) > 0).all(), "stored normals face the camera"
    assert np.abs((N * T).sum(-1)).max() <= 0.999
    assert set(np.unique(g.surface_id)) <= {0} | {s.surface_id for s in m.surfaces}
    assert (g.P[~cov] == 0).all() and (g.N[~cov] == 0).all()
    # the back wall of the box rooms: N = +Z, T = +X, UVs in [0, width / UV_METRES] x [0, height / UV_METRES]
    if name.startswith("bathroom"):
        back = next(s.surface_id for s in m.surfaces if s.name == "BackWall")
        half_w, height = (1.1, 2.5) if name.startswith("bathroom-small") else (2.3, 2.6)
        sel = g.surface_id == back
        assert np.abs(g.N[sel].astype(np.float64) - [0, 0, 1]).max() < HALF_UNIT_TOL
        assert np.abs(g.T[sel].astype(np.float64) - [1, 0, 0]).max() < HALF_UNIT_TOL
        uvb = u.uv[u.surface_id == back].astype(np.float64)
        assert (uvb >= -UV_TOL).all()
        assert (uvb[:, 0] <= 2 * half_w / UV_METRES + UV_TOL).all() and (uvb[:, 1] <= height / UV_METRES + UV_TOL).all()


def test_uv_buffer_matches_the_geometry_at_equal_rates(tmp_path):
    """With ss_uv == ss_geometry both buffers come from one pass: UV(P) must be the mesh's mapping."""
    sc = SCENES["bathroom-small-tiny"]
    r = bake(sc.xml, ["BackWall", "Floor"], tmp_path / "b", BakeOptions(ss_geometry=1, ss_uv=1, beauty_spp=0,
                                                                      samples={"*": 4}, progress=False))
    b = open_bundle(r.path)
    g, u = b.geometry(), b.uv()
    c = b.manifest.camera.position
    world = g.P.astype(np.float64) + c
    back = g.surface_id == 1
    assert back.any()
    assert np.abs(u.uv[back, 0] - (world[back, 0] + 1.1) / UV_METRES).max() < UV_TOL
    assert np.abs(u.uv[back, 1] - world[back, 1] / UV_METRES).max() < UV_TOL
    floor = g.surface_id == 2
    assert np.abs(u.uv[floor, 0] - (world[floor, 0] + 1.1) / UV_METRES).max() < UV_TOL
    assert np.abs(u.uv[floor, 1] - (0.3 - world[floor, 2]) / UV_METRES).max() < UV_TOL
    assert (u.surface_id == g.surface_id).all()


@pytest.mark.parametrize("name", TINY_SCENES)
def test_visibility_agrees_with_independent_mitsuba_queries(tiny_bakes, name):
    import drjit as dr

    mi = mitsuba()
    b = open_bundle(tiny_bakes[name].path)
    m = b.manifest
    info = load_scene(SCENES[name].xml, list(SCENES[name].surfaces))
    g = b.geometry()
    hs, ws = g.surface_id.shape
    rng = np.random.default_rng(7)
    cand = np.argwhere(g.surface_id != 0)
    pick = cand[rng.choice(len(cand), 300, replace=False)]
    # the exact hit through each subsample centre, from Mitsuba's own camera (not the aov pass)
    sen = info.scene.sensors()[0]
    fs = mi.Point2f(((pick[:, 1] + 0.5) / ws).astype(np.float32), ((pick[:, 0] + 0.5) / hs).astype(np.float32))
    ray, _ = sen.sample_ray(0.0, 0.5, fs, mi.Point2f(0.5))
    si = info.scene.ray_intersect(ray)
    x = np.stack([np.asarray(si.p[k], np.float64) for k in range(3)], 1)
    assert np.abs(x - m.camera.position - g.P[pick[:, 0], pick[:, 1]]).max() < 1e-5
    n_geo = g.N[pick[:, 0], pick[:, 1]].astype(np.float64)
    total = bad = 0
    for li, light in enumerate(m.lights):
        k = light.num_samples
        dense = dense_visibility(b.visibility(li), k, (hs, ws), m.page_size)[pick[:, 0], pick[:, 1]]
        y = (light.transform @ np.c_[light.samples, np.zeros(k), np.ones(k)].T).T[:, :3]
        idx = dr.arange(mi.UInt32, len(pick) * k)
        s2 = dr.gather(type(si), si, idx // k)
        tgt = dr.gather(mi.Point3f, mi.Point3f(*[y[:, j].astype(np.float32) for j in range(3)]), idx % k)
        theirs = ~np.asarray(info.scene.ray_test(s2.spawn_ray_to(tgt)), bool).reshape(len(pick), k)
        wi = y[None] - x[:, None]
        wi /= np.linalg.norm(wi, axis=-1, keepdims=True)
        cos_l = -(wi @ (-light.transform[:3, 2]))
        cos_n = np.einsum("nc,nkc->nk", n_geo, wi)
        matters = (cos_l > 0.01) & (cos_n > 0.01)
        total += matters.sum()
        bad += ((theirs != dense) & matters).sum()
        assert dense[matters].any(), "some samples must be visible"
    assert total > 0
    assert bad / total <= VIS_MISMATCH_TOL, (bad, total)


@pytest.mark.parametrize("name", TINY_SCENES)
def test_pages_equal_a_dense_reclassification(tiny_bakes, name):
    b = open_bundle(tiny_bakes[name].path)
    m = b.manifest
    g, u = b.geometry(), b.uv()
    hs, ws = g.surface_id.shape
    cov = covered_geometry(g.surface_id, u.surface_id, (0, hs), m.ss_geometry, m.ss_uv)
    for li, light in enumerate(m.lights):
        vis = b.visibility(li)
        dense = dense_visibility(vis, light.num_samples, (hs, ws), m.page_size)
        ref = build_light_visibility(dense & cov[..., None], cov, m.page_size)
        assert (ref.page_class == vis.page_class).all()
        assert (ref.page_index == vis.page_index).all()
        assert np.array_equal(ref.pool, vis.pool)


def test_covered_geometry_is_the_spec_rule():
    rng = np.random.default_rng(3)
    for sg, su in ((1, 2), (2, 4), (2, 2), (4, 2), (1, 4)):
        H = W = 3
        S = max(sg, su)
        sid_g = rng.integers(0, 3, size=(H * sg, W * sg)).astype(np.uint32)
        sid_u = rng.integers(0, 3, size=(H * su, W * su)).astype(np.uint32)
        brute = np.zeros_like(sid_g, dtype=bool)
        for i in range(H * S):
            for j in range(W * S):
                a, b = sid_g[i * sg // S, j * sg // S], sid_u[i * su // S, j * su // S]
                if a != 0 and a == b:
                    brute[i * sg // S, j * sg // S] = True
        assert (covered_geometry(sid_g, sid_u, (0, H * sg), sg, su) == brute).all()


def test_chunk_sizes_do_not_change_the_bundle(tmp_path, monkeypatch):
    """Streaming: small ray launches give bit-identical visibility (memory is bounded by the launch
    size, never by the whole visibility). Smaller G-buffer bands move Mitsuba's float32 film sample
    positions by rounding only (the crop offset is added in float32), so positions agree to float32
    precision and only bits of segments grazing an edge may flip."""
    sc = SCENES["curved-tiny"]
    o = BakeOptions(beauty_spp=0, samples={"*": 40}, page_size=16, progress=False)
    a = bake(sc.xml, list(sc.surfaces), tmp_path / "a", o)
    monkeypatch.setattr(bake_mod, "RAYS_PER_LAUNCH", 1000)
    c = bake(sc.xml, list(sc.surfaces), tmp_path / "c", o)
    ba, bc = open_bundle(a.path), open_bundle(c.path)
    va, vc = ba.visibility(0), bc.visibility(0)
    assert (va.page_class == vc.page_class).all() and np.array_equal(va.pool, vc.pool)
    assert np.array_equal(ba.geometry().P, bc.geometry().P)
    monkeypatch.setattr(bake_mod, "_SUBSAMPLES_PER_BAND", 3000)
    d = bake(sc.xml, list(sc.surfaces), tmp_path / "d", o)
    bd = open_bundle(d.path)
    assert np.abs(ba.geometry().P - bd.geometry().P).max() < BAND_POSITION_TOL
    shape = ba.geometry().surface_id.shape
    da = dense_visibility(va, 40, shape, 16)
    dd = dense_visibility(bd.visibility(0), 40, shape, 16)
    assert (da != dd).mean() < VIS_MISMATCH_TOL


def test_offset_prevents_self_shadowing_and_keeps_thin_occluders(tmp_path):
    # grazing light: a rectangle far to the side, 1.4 degrees above the floor, facing it (-X)
    grazing = ('<shape type="rectangle" id="Low"><transform name="to_world"><scale x="0.3" y="0.3"/>'
               '<rotate y="1" angle="-90"/><translate x="20" y="0.5"/></transform>'
               '<emitter type="area"><rgb name="radiance" value="1, 1, 1"/></emitter></shape>')
    p = write_scene(tmp_path, "grazing", floor_xml() + grazing)
    r = bake(p, ["Floor"], tmp_path / "g", BakeOptions(ss_geometry=2, ss_uv=2, beauty_spp=0, samples={"*": 16},
                                                      page_size=8, progress=False))
    b = open_bundle(r.path)
    vis = b.visibility(0)
    cov = b.geometry().surface_id != 0
    assert cov.sum() > 1000
    hs, ws = cov.shape
    page_cov = np.pad(cov, ((0, -hs % 8), (0, -ws % 8))).reshape(-(-hs // 8), 8, -(-ws // 8), 8).any(axis=(1, 3))
    assert page_cov.sum() > 10
    assert (vis.page_class[page_cov] == 1).all(), "no acne: every covered subsample sees every grazing sample"
    # thin plate 10 offsets above the floor, light overhead: floor points under it are in umbra when
    # their shadow rays start exactly as the bake starts them (shadow_origins) and end as it ends them
    h = 10 * float(shadow_offset(np.array([1.0, 0.0, 1.0])))
    plate = (f'<shape type="rectangle" id="Plate"><transform name="to_world"><scale value="0.2"/>'
             f'<rotate x="1" angle="90"/><translate y="{h}"/></transform>{RELIGHT_DIFFUSE}</shape>')
    top = ('<shape type="disk" id="Top"><transform name="to_world"><scale value="0.05"/><rotate x="1" angle="90"/>'
           '<translate y="2"/></transform><emitter type="area"><rgb name="radiance" value="1, 1, 1"/></emitter></shape>')
    info = load_scene(write_scene(tmp_path, "plate", floor_xml() + plate + top), ["Floor"])
    rng = np.random.default_rng(0)
    light = info.lights[0]
    a_ = rng.uniform(0, 2 * np.pi, 16)
    r_ = light.radius * np.sqrt(rng.uniform(0, 1, 16))
    ys = (light.transform @ np.c_[r_ * np.cos(a_), r_ * np.sin(a_), np.zeros(16), np.ones(16)].T).T[:, :3]
    xz = rng.uniform(-0.15, 0.15, size=(200, 2))
    p_under = np.c_[xz[:, 0], np.zeros(200), xz[:, 1]]
    p_out = np.c_[xz[:, 0] + 0.6, np.zeros(200), xz[:, 1]]
    up = np.tile([0.0, 1.0, 0.0], (200, 1))
    mi = mitsuba()
    y_off = float(shadow_offset(ys).max())
    assert not ray_test_pairs(mi, info.scene, shadow_origins(p_under, up), ys, y_off).any(), \
        "the offset must not lift ray origins above a plate 10 offsets high"
    assert ray_test_pairs(mi, info.scene, shadow_origins(p_out, up), ys, y_off).all()


def test_parse_options():
    assert parse_samples("64") == {"*": 64}
    assert parse_samples("32,Window=256") == {"*": 32, "Window": 256}
    assert parse_samples("Window=8") == {"*": 64, "Window": 8}
    with pytest.raises(ValueError):
        parse_samples("0")
    with pytest.raises(ValueError):
        parse_samples("x=y")
    assert parse_precision("float")["normal"] == "float"
    assert parse_precision("half") == {"position": "float", "normal": "half", "tangent": "half", "uv": "float"}
    assert parse_precision("tangent=float")["tangent"] == "float"
    with pytest.raises(ValueError):
        parse_precision("uv=half")


def test_per_light_sample_counts(tmp_path):
    sc = SCENES["bathroom-big-tiny"]
    r = bake(sc.xml, ["Floor"], tmp_path / "b", BakeOptions(samples=parse_samples("8,Window=40,Spot3=33"),
                                                          ss_geometry=1, ss_uv=1, beauty_spp=0, progress=False))
    n = {l.name: l.num_samples for l in open_bundle(r.path).manifest.lights}
    assert n["Window"] == 40 and n["Spot3"] == 33 and n["Spot0"] == 8
    with pytest.raises(SceneError, match="unknown lights"):
        bake(sc.xml, ["Floor"], tmp_path / "c", BakeOptions(samples={"*": 4, "Nope": 3}, beauty_spp=0, progress=False))


def test_base_look_overrides_default_materials(tmp_path):
    import json

    sc = SCENES["curved-tiny"]
    look = tmp_path / "base.json"
    look.write_text(json.dumps({"relightLook": "1.0", "surfaces": {
        "Floor": {"baseColor": [0.1, 0.2, 0.3], "normalMap": None, "shininess": 12.0}}}))
    r = bake(sc.xml, list(sc.surfaces), tmp_path / "b", BakeOptions(ss_geometry=1, ss_uv=1, beauty_spp=4,
                                                                  samples={"*": 4}, progress=False), base_look=look)
    b = open_bundle(r.path)
    floor = b.manifest.surface_by_name("Floor")
    assert tuple(floor.material.base_color) == pytest.approx((0.1, 0.2, 0.3)) and floor.normal_map is None
    assert floor.material.shininess == 12.0 and floor.material.reflectivity == pytest.approx(0.3)
    assert b.base_look["surfaces"]["Floor"]["baseColor"] == pytest.approx([0.1, 0.2, 0.3])
    assert b.manifest.surface_by_name("BackWall").normal_map == "maps/wall_tiles_normal.png"


# ------------------------------------------------------------------------------------------------
# Bad scene files


def _light(kind="disk", extra="", y=2.0, sid="Lamp"):
    return (f'<shape type="{kind}" id="{sid}"><transform name="to_world"><scale value="0.1"/>{extra}'
            f'<rotate x="1" angle="90"/><translate y="{y}"/></transform>'
            '<emitter type="area"><rgb name="radiance" value="5, 5, 5"/></emitter></shape>')


def _expect(tmp_path, body, surfaces, *needles):
    p = write_scene(tmp_path, "bad", body)
    with pytest.raises(SceneError) as e:
        load_scene(p, surfaces)
    msg = str(e.value)
    assert str(p) in msg, msg
    for n in needles:
        assert n in msg, msg
    return msg


def test_error_no_emitter(tmp_path):
    _expect(tmp_path, floor_xml(), ["Floor"], "no area emitter")


def test_error_unknown_surface_id(tmp_path):
    _expect(tmp_path, floor_xml() + _light(), ["Flor"], '"Flor"', "Floor")


def test_error_unsupported_emitter_shape(tmp_path):
    _expect(tmp_path, floor_xml() + _light("sphere", sid="Bulb"), ["Floor"], 'id="Bulb"', "Sphere", "line")


def test_error_non_area_emitter(tmp_path):
    body = floor_xml() + _light() + '<emitter type="point" id="Pt"><point name="position" value="0, 1, 0"/></emitter>'
    _expect(tmp_path, body, ["Floor"], "unsupported emitter type", "Pt")


def test_error_elliptical_disk(tmp_path):
    body = floor_xml() + (
        '<shape type="disk" id="Oval"><transform name="to_world"><scale x="0.2" y="0.1"/><rotate x="1" angle="90"/>'
        '<translate y="2"/></transform><emitter type="area"><rgb name="radiance" value="1, 1, 1"/></emitter></shape>')
    _expect(tmp_path, body, ["Floor"], 'id="Oval"', "elliptical")


def test_error_light_inside_geometry(tmp_path):
    box = ('<shape type="cube" id="Housing"><transform name="to_world"><scale value="0.3"/><translate y="2"/>'
           '</transform></shape>')
    _expect(tmp_path, floor_xml() + _light() + box, ["Floor"], 'id="Lamp"', "inside geometry", "Housing")


def test_error_light_as_surface_and_bad_xml(tmp_path):
    _expect(tmp_path, floor_xml() + _light(), ["Lamp"], "cannot be a re-shadable surface")
    p = tmp_path / "broken.xml"
    p.write_text("<scene version='3.0.0'><shape type='ply'></scene>")
    with pytest.raises(SceneError, match="not well-formed XML"):
        load_scene(p, ["Floor"])


def test_cli_reports_errors(tmp_path, capsys):
    p = write_scene(tmp_path, "nolight", floor_xml())
    rc = run_cli(["bake", str(p), "--surfaces", "Floor", "-o", str(tmp_path / "o"), "--quiet"])
    assert rc == 1
    assert "no area emitter" in capsys.readouterr().err
    sc = SCENES["curved-tiny"]
    rc = run_cli(["bake", str(sc.xml), "--surfaces", "Floor,BackWall", "-o", str(tmp_path / "ok"), "--quiet",
               "--beauty-spp", "2", "--samples", "4", "--ss-uv", "2"])
    assert rc == 0 and relight.validate(tmp_path / "ok").ok
    assert math.isfinite(open_bundle(tmp_path / "ok").beauty().sum())


@pytest.mark.parametrize("name", ["bathroom-small-tiny", "curved-tiny"])
def test_beauty_uses_the_base_look(tiny_bakes, name):
    """The beauty's re-shadable surfaces carry the relight BSDF with the base look's material, and
    beauty - D(base) (the indirect light the delta mode keeps) is positive on average."""
    from spec_direct import direct_image

    b = open_bundle(tiny_bakes[name].path)
    sc = SCENES[name]
    info = load_scene(sc.xml, list(sc.surfaces))
    for s in info.surfaces:
        bsdf = s.shape.bsdf()
        entry = b.base_look["surfaces"][s.name]
        assert type(bsdf).__name__ == "RelightBSDF"
        assert bsdf.rho == pytest.approx(tuple(entry["baseColor"])) and bsdf.r == pytest.approx(entry["reflectivity"])
        assert bsdf.s == pytest.approx(entry["shininess"]) and bsdf.r0 == pytest.approx(entry["r0"])
        assert (bsdf.map_path is not None) == (entry["normalMap"] is not None)
    d_base = direct_image(b)
    cov = b.geometry().surface_id.reshape(b.manifest.height, b.manifest.ss_geometry, b.manifest.width,
                                          b.manifest.ss_geometry, ).min(axis=(1, 3)) != 0
    indirect = (b.beauty().astype(np.float64) - d_base)[cov].mean(0)
    assert (indirect > 0).all(), indirect
