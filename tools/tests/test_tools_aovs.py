"""``relight import-aovs``: DCC-style pass files rendered with Mitsuba from a tiny demo scene, one
shadow mask per light sample, imported, must give the bundle the bake gives."""

from __future__ import annotations

import json

import numpy as np
import OpenEXR
import pytest
from scene_util import run_cli

from relight import open_bundle
from relight.imageio import write_png
from relight.visibility import dense_visibility
from relight_tools.aovs import import_aovs
from relight_tools.bake import BakeOptions, bake, shadow_origins, shadow_offset
from relight_tools.mitsuba_env import mitsuba
from relight_tools.render import AovRenderer, ray_test_pairs
from relight_tools.scene import load_scene
from relight_tools.scenes import SCENES

SCENE = "curved-tiny"
SAMPLES = 12
#: Tangents derived from UV gradients are exact (float rounding) inside each flat, linearly mapped
#: triangle. The curved wall has 48 facets over 94 degrees, 1.96 degrees apart: a difference stencil
#: straddling a facet edge mixes the two facets' dP/du (up to ~1 degree), and the result is compared
#: with the bake's per-facet tangent; the worst case is one whole facet angle.
TANGENT_DEG_P99 = 1.5
#: The masks were traced with the bake's own origins, targets and offsets, so the bits agree except
#: where Embree's answer depends on the packet a ray was traced in: segments that graze the light's
#: own plane near their end (seen: 4 of 643200 bits, all on points behind the light, cos_l < 0).
BIT_MISMATCH_TOL = 1e-4
TANGENT_DEG_MAX = 2.5


@pytest.fixture(scope="module")
def dcc_files(tmp_path_factory):
    """Bake the scene, then write what a DCC would: passes EXR, shadow masks, description."""
    mi = mitsuba()
    root = tmp_path_factory.mktemp("dcc")
    sc = SCENES[SCENE]
    r = bake(sc.xml, list(sc.surfaces), root / "baked",
             BakeOptions(ss_geometry=2, ss_uv=2, samples={"*": SAMPLES}, beauty_spp=0, page_size=16, progress=False))
    baked = open_bundle(r.path)
    m = baked.manifest
    info = load_scene(sc.xml, list(sc.surfaces))
    rend = AovRenderer(mi, info.scene, info.camera, 2, "p:position,n:sh_normal,g:geo_normal,uv:uv,t:dp_du,s:shape_index")
    a = rend.rows(0, rend.height)
    by_reg = {s.registry_id: s.surface_id for s in info.surfaces}
    reg = np.rint(a["s"][..., 0]).astype(np.int64)
    index = np.zeros(reg.shape, np.float32)
    for k, v in by_reg.items():
        index[reg == k] = v
    index[(reg != 0) & (index == 0)] = 99  # static objects get an index of their own
    hs, ws = reg.shape
    # Blender Cycles layout: <ViewLayer>.<Pass>.<component>; no tangent pass (derived from UVs)
    ch = {f"ViewLayer.Position.{c}": a["p"][..., i] for i, c in enumerate("XYZ")}
    ch |= {f"ViewLayer.Normal.{c}": a["n"][..., i] for i, c in enumerate("XYZ")}
    ch |= {"ViewLayer.UV.U": a["uv"][..., 0], "ViewLayer.UV.V": a["uv"][..., 1], "ViewLayer.IndexOB.X": index}
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(hdr, {k: np.ascontiguousarray(v, np.float32) for k, v in ch.items()}).write(str(root / "cycles.exr"))
    # relight naming with a tangent pass
    ch2 = {f"P.{c}": a["p"][..., i] for i, c in enumerate("XYZ")} | {f"N.{c}": a["n"][..., i] for i, c in enumerate("XYZ")}
    ch2 |= {f"T.{c}": a["t"][..., i] for i, c in enumerate("XYZ")} | {"UV.U": a["uv"][..., 0], "UV.V": a["uv"][..., 1],
                                                                       "id": index}
    OpenEXR.File(hdr, {k: np.ascontiguousarray(v, np.float32) for k, v in ch2.items()}).write(str(root / "relight.exr"))
    # Arnold-style Cryptomatte instead of an id pass: rank 0 id (float bits of a hash) with coverage 1
    names = {s.surface_id: s.name for s in m.surfaces} | {99: "Static"}
    hashes = {n: 0x3F000000 + 0x1000 * i for i, n in enumerate(names.values())}
    ids = np.zeros((hs, ws), np.uint32)
    for k, n in names.items():
        ids[index == k] = hashes[n]
    cov = (index != 0).astype(np.float32)
    ch3 = {f"P.{c}": a["p"][..., i] for i, c in enumerate("RGB")} | {f"N.{c}": a["n"][..., i] for i, c in enumerate("RGB")}
    ch3 |= {"uv.R": a["uv"][..., 0], "uv.G": a["uv"][..., 1], "crypto_object00.R": ids.view(np.float32),
            "crypto_object00.G": cov, "crypto_object00.B": np.zeros_like(cov), "crypto_object00.A": np.zeros_like(cov)}
    hdr3 = dict(hdr)
    hdr3["cryptomatte/0a1b2c3/name"] = "crypto_object"
    hdr3["cryptomatte/0a1b2c3/manifest"] = json.dumps({n: f"{h:08x}" for n, h in hashes.items()})
    OpenEXR.File(hdr3, {k: np.ascontiguousarray(v, np.float32) for k, v in ch3.items()}).write(str(root / "arnold.exr"))

    # shadow masks: one PNG per light sample, from Mitsuba ray queries at the rendered positions
    p = a["p"].astype(np.float64)
    wo = m.camera.position - p
    ng = a["g"].astype(np.float64)
    ng = np.where(((ng * wo).sum(-1) < 0)[..., None], -ng, ng)
    origins = shadow_origins(p, ng).reshape(-1, 3)
    (root / "shadows").mkdir()
    for light in m.lights:
        y = (light.transform @ np.c_[light.samples, np.zeros(SAMPLES), np.ones(SAMPLES)].T).T[:, :3]
        vis = ray_test_pairs(mi, info.scene, origins, y, float(shadow_offset(y).max())).reshape(hs, ws, SAMPLES)
        for k in range(SAMPLES):
            write_png(root / "shadows" / f"{light.name}_{k:04d}.png", (vis[..., k] * 255).astype(np.uint8))
    desc = {
        "resolution": list(m.resolution), "ssGeometry": 2,
        "camera": {"matrix": np.asarray(m.camera.transform).tolist(), "focalLength": m.camera.focal_length,
                   "horizontalAperture": m.camera.horizontal_aperture, "verticalAperture": m.camera.vertical_aperture},
        "lights": [{"name": l.name, "shape": l.shape, "matrix": np.asarray(l.transform).tolist(), "radius": l.radius,
                    "width": l.width, "height": l.height, "color": list(l.color), "intensity": l.intensity,
                    "exposure": l.exposure, "normalize": l.normalize, "samples": l.samples.tolist()} for l in m.lights],
        "surfaces": [{"name": s.name, "objectId": s.surface_id, "baseColor": list(s.material.base_color),
                      "reflectivity": s.material.reflectivity, "r0": s.material.r0,
                      "shininess": s.material.shininess} for s in m.surfaces],
    }
    (root / "desc.json").write_text(json.dumps(desc))
    return root, baked


def _compare(imported, baked, tangents_exact: bool):
    gi, gb = imported.geometry(), baked.geometry()
    assert np.array_equal(gi.surface_id, gb.surface_id)
    cov = gb.surface_id != 0
    assert np.array_equal(gi.P, gb.P), "positions: the same float32 values, made camera-relative the same way"
    assert np.array_equal(gi.N, gb.N)
    assert np.array_equal(imported.uv().uv, baked.uv().uv)
    ti, tb = gi.T.astype(np.float64)[cov], gb.T.astype(np.float64)[cov]
    if tangents_exact:
        assert np.array_equal(gi.T, gb.T)
    else:
        ang = np.degrees(np.arccos(np.clip((ti * tb).sum(-1) / np.linalg.norm(ti, axis=-1)
                                           / np.linalg.norm(tb, axis=-1), -1, 1)))
        assert np.percentile(ang, 99) < TANGENT_DEG_P99 and ang.max() < TANGENT_DEG_MAX, (np.percentile(ang, 99), ang.max())
    m = baked.manifest
    for li, light in enumerate(m.lights):
        vi, vb = imported.visibility(li), baked.visibility(li)
        assert np.array_equal(vi.page_class, vb.page_class)
        shape = gb.surface_id.shape
        di = dense_visibility(vi, light.num_samples, shape, m.page_size)
        db = dense_visibility(vb, light.num_samples, shape, m.page_size)
        assert (di != db).mean() <= BIT_MISMATCH_TOL


def test_cycles_passes_with_derived_tangents(dcc_files, tmp_path):
    root, baked = dcc_files
    out = import_aovs(root / "cycles.exr", root / "shadows", root / "desc.json", tmp_path / "imp", page_size=16,
                      progress=False)
    _compare(open_bundle(out), baked, tangents_exact=False)


def test_relight_passes_with_tangent_pass_via_cli(dcc_files, tmp_path):
    root, baked = dcc_files
    rc = run_cli(["import-aovs", str(root / "relight.exr"), "--shadows", str(root / "shadows"), "--description",
                  str(root / "desc.json"), "-o", str(tmp_path / "imp"), "--page-size", "16", "--quiet"])
    assert rc == 0
    _compare(open_bundle(tmp_path / "imp"), baked, tangents_exact=True)


def test_cryptomatte_ids(dcc_files, tmp_path):
    root, baked = dcc_files
    desc = json.loads((root / "desc.json").read_text())
    for s in desc["surfaces"]:
        del s["objectId"]
    (root / "desc_crypto.json").write_text(json.dumps(desc))
    out = import_aovs(root / "arnold.exr", root / "shadows", root / "desc_crypto.json", tmp_path / "imp",
                      page_size=16, naming="arnold", progress=False)
    assert np.array_equal(open_bundle(out).geometry().surface_id, baked.geometry().surface_id)


def test_import_errors_name_the_problem(dcc_files, tmp_path):
    root, _ = dcc_files
    (tmp_path / "shadows").mkdir()
    with pytest.raises(ValueError, match="no mask for sample"):
        import_aovs(root / "cycles.exr", tmp_path / "shadows", root / "desc.json", tmp_path / "o", progress=False)
    with pytest.raises(ValueError, match="no position, normal and UV passes"):
        import_aovs(root / "cycles.exr", root / "shadows", root / "desc.json", tmp_path / "o", naming="redshift",
                    progress=False)
    desc = json.loads((root / "desc.json").read_text())
    desc["resolution"] = [10, 10]
    (tmp_path / "d.json").write_text(json.dumps(desc))
    with pytest.raises(ValueError, match="expected 20x20"):
        import_aovs(root / "cycles.exr", root / "shadows", tmp_path / "d.json", tmp_path / "o", progress=False)
