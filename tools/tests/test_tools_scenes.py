"""The demo scenes: the checked-in files are what the generator writes, they load, and their
re-shadable meshes have metric UVs with the spec's right-handed tangent frame."""

from __future__ import annotations

import filecmp
import struct

import numpy as np
import pytest

from relight_tools.mitsuba_env import mitsuba
from relight_tools.scene import load_scene
from relight_tools.scenes import SCENE_DIR, SCENES, UV_METRES, write_scenes

#: float32 PLY coordinates and UVs: ~1e-7 relative.
MESH_TOL = 1e-5


def _read_ply(path):
    data = path.read_bytes()
    head, _, body = data.partition(b"end_header\n")
    lines = head.decode().splitlines()
    nv = int(next(l for l in lines if l.startswith("element vertex")).split()[-1])
    nf = int(next(l for l in lines if l.startswith("element face")).split()[-1])
    v = np.frombuffer(body[:nv * 32], "<f4").reshape(nv, 8).astype(np.float64)
    f = [struct.unpack_from("<B3i", body, nv * 32 + 13 * k)[1:] for k in range(nf)]
    return v[:, :3], v[:, 3:6], v[:, 6:8], np.array(f)


def test_checked_in_scenes_are_what_the_generator_writes(tmp_path):
    write_scenes(tmp_path)
    for p in sorted(tmp_path.rglob("*")):
        if p.is_file():
            rel = p.relative_to(tmp_path)
            assert (SCENE_DIR / rel).exists(), f"{rel} is generated but not checked in"
            assert filecmp.cmp(p, SCENE_DIR / rel, shallow=False), f"{rel} differs from the generator's output"


@pytest.mark.parametrize("name", list(SCENES))
def test_scene_loads_with_its_surfaces_and_lights(name):
    sc = SCENES[name]
    info = load_scene(sc.xml, list(sc.surfaces))
    assert (info.camera.width, info.camera.height) == (sc.width, sc.height)
    assert [l.name for l in info.lights] == list(sc.lights)
    assert [s.name for s in info.surfaces] == list(sc.surfaces)
    mi = mitsuba()
    statics = [s for s in info.scene.shapes() if s.id() not in sc.surfaces and not s.is_emitter()]
    assert len(statics) >= 2, "static geometry that casts shadows"
    del mi


def test_sizes_are_the_seeds():
    assert (SCENES["bathroom-small"].width, SCENES["bathroom-small"].height) == (808, 1080)
    assert (SCENES["bathroom-big"].width, SCENES["bathroom-big"].height) == (1874, 1080)
    assert len(SCENES["bathroom-big"].lights) == 7
    total = sum(p.stat().st_size for p in SCENE_DIR.rglob("*") if p.is_file())
    assert total < 200_000, f"demo scenes should stay small, have {total} bytes"


@pytest.mark.parametrize("ply", sorted(p.name for p in (SCENE_DIR / "meshes").glob("*.ply")))
def test_meshes_have_metric_uvs_and_a_right_handed_frame(ply):
    pos, nrm, uv, faces = _read_ply(SCENE_DIR / "meshes" / ply)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1, atol=MESH_TOL)
    for tri in faces:
        p0, p1, p2 = pos[tri]
        t0, t1, t2 = uv[tri]
        e1, e2 = p1 - p0, p2 - p0
        d1, d2 = t1 - t0, t2 - t0
        det = d1[0] * d2[1] - d1[1] * d2[0]
        dpdu = (d2[1] * e1 - d1[1] * e2) / det
        dpdv = (-d2[0] * e1 + d1[0] * e2) / det
        face_n = np.cross(e1, e2)
        face_n /= np.linalg.norm(face_n)
        # the winding agrees with the vertex normals (Mitsuba's geometric normal faces the room)
        assert face_n @ nrm[tri].mean(0) > 0.9
        if "Ceiling" in ply:
            continue
        # one UV unit is UV_METRES metres; bitangent N x T follows +v (spec/shading.md §3)
        assert abs(np.linalg.norm(dpdu) - UV_METRES) < 0.02 * UV_METRES  # curved: chord vs arc
        assert abs(np.linalg.norm(dpdv) - UV_METRES) < 0.02 * UV_METRES
        assert np.cross(dpdu, dpdv) @ face_n > 0
