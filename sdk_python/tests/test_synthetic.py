"""Tests of relight.synthetic.make_room: buffers, light samples and visibility against independent checks."""

from __future__ import annotations

import math
import os
import tempfile

import numpy as np
import pytest

from relight import synthetic as syn
from relight.model import PAGE_LIT, PAGE_MIXED, PAGE_OCCLUDED, BundleData
from relight.synthetic import make_room
from relight.visibility import dense_visibility


@pytest.fixture(scope="module")
def flat() -> BundleData:
    return make_room(width=96, height=128, rect_light=True, samples=48, page_size=4)


@pytest.fixture(scope="module")
def curved() -> BundleData:
    return make_room(width=40, height=52, ss_geometry=2, rect_light=True, curved=True, samples=40, page_size=16)


@pytest.fixture(scope="module")
def default() -> BundleData:
    return make_room()


def _world_samples(light) -> np.ndarray:
    n = light.num_samples
    h = np.c_[light.samples, np.zeros(n), np.ones(n)]
    return (light.transform @ h.T).T[:, :3]


# ---------------------------------------------------------------------------------------------- shapes


@pytest.mark.parametrize("sg,su", [(1, 1), (2, 1), (1, 2), (2, 4)])
def test_shapes_and_dtypes(sg: int, su: int) -> None:
    w, h, p = 20, 28, 16
    b = make_room(width=w, height=h, ss_geometry=sg, ss_uv=su, samples=33, page_size=p, rect_light=True)
    assert b.resolution == (w, h) and (b.ss_geometry, b.ss_uv, b.page_size) == (sg, su, p)
    g = b.geometry
    for a in (g.P, g.N, g.T):
        assert a.shape == (h * sg, w * sg, 3) and a.dtype == np.float32
    assert g.surface_id.shape == (h * sg, w * sg) and g.surface_id.dtype == np.uint32
    assert b.uv.uv.shape == (h * su, w * su, 2) and b.uv.uv.dtype == np.float32
    assert b.uv.surface_id.shape == (h * su, w * su) and b.uv.surface_id.dtype == np.uint32
    assert set(np.unique(g.surface_id)) <= {0, 1, 2, 3, 4}
    assert set(np.unique(b.uv.surface_id)) <= {0, 1, 2, 3, 4}
    assert b.beauty is not None and b.beauty.shape == (h, w, 3) and b.beauty.dtype == np.float32
    assert np.isfinite(b.beauty).all() and (b.beauty >= 0).all()
    pages = (-(-h * sg // p), -(-w * sg // p))
    assert len(b.visibility) == len(b.lights) == 2
    for i, (light, vis) in enumerate(zip(b.lights, b.visibility)):
        assert light.index == i
        assert light.samples.shape == (33, 2) and light.samples.dtype == np.float64
        assert light.normalize and light.exposure == 0.0
        assert vis.page_class.shape == pages and vis.page_class.dtype == np.uint8
        assert vis.page_index.shape == pages and vis.page_index.dtype == np.uint32
        nmix = int((vis.page_class == PAGE_MIXED).sum())
        assert vis.pool.shape == (nmix, p, p, 2) and vis.pool.dtype == np.uint32
    assert b.camera.transform.shape == (4, 4) and b.camera.transform.dtype == np.float64
    # square pixels
    assert math.isclose(b.camera.horizontal_aperture / b.camera.vertical_aperture, w / h)


def test_uncovered_channels_are_zero(flat: BundleData) -> None:
    g = flat.geometry
    off = g.surface_id == 0
    assert off.any() and (~off).any()
    assert not g.P[off].any() and not g.N[off].any() and not g.T[off].any()
    assert not flat.uv.uv[flat.uv.surface_id == 0].any()


def test_precision_and_metadata() -> None:
    b = make_room(width=8, height=8, samples=4, position_precision="half", with_beauty=False)
    assert b.precision == {"position": "half", "normal": "half", "tangent": "half", "uv": "float"}
    assert b.beauty is None and b.base_look is None
    assert [l.name for l in b.lights] == ["CeilingLight"]


@pytest.mark.parametrize(
    "kwargs",
    [dict(width=0), dict(height=-1), dict(ss_geometry=0), dict(ss_uv=0), dict(samples=0), dict(page_size=0),
     dict(position_precision="double"), dict(ss_geometry=2, ss_uv=3), dict(width=2.5)],
)
def test_bad_arguments(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        make_room(**kwargs)


# ---------------------------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("name", ["flat", "curved"])
def test_normals_tangents_unit_orthogonal(name: str, request) -> None:
    b = request.getfixturevalue(name)
    g = b.geometry
    cov = g.surface_id != 0
    N = g.N[cov].astype(np.float64)
    T = g.T[cov].astype(np.float64)
    assert np.allclose(np.linalg.norm(N, axis=-1), 1.0, atol=1e-6)
    assert np.allclose(np.linalg.norm(T, axis=-1), 1.0, atol=1e-6)
    assert np.abs((N * T).sum(-1)).max() < 1e-6
    # normals face the camera: the view vector -P and N on the same side
    assert ((-g.P[cov].astype(np.float64) * N).sum(-1) > 0).all()


def test_camera_relative_positions(flat: BundleData, curved: BundleData) -> None:
    for b in (flat, curved):
        c = b.camera.position
        w = b.geometry.P.astype(np.float64) + c
        sid = b.geometry.surface_id
        assert np.abs(w[sid == 1][:, 1]).max() < 1e-5  # floor plane y = 0
        assert np.abs(w[sid == 3][:, 0] + syn.ROOM_HALF_WIDTH).max() < 1e-5
        assert np.abs(w[sid == 4][:, 0] - syn.ROOM_HALF_WIDTH).max() < 1e-5
    w = flat.geometry.P.astype(np.float64) + flat.camera.position
    assert np.abs(w[flat.geometry.surface_id == 2][:, 2] + syn.ROOM_DEPTH).max() < 1e-5
    w = curved.geometry.P.astype(np.float64) + curved.camera.position
    back = w[curved.geometry.surface_id == 2]
    r = np.hypot(back[:, 0], back[:, 2] - syn.CYLINDER_CENTER_Z)
    assert np.abs(r - syn.CYLINDER_RADIUS).max() < 1e-5
    # the camera is not at the origin, so "camera-relative" is a real shift
    assert np.linalg.norm(flat.camera.position) > 1.0


@pytest.mark.parametrize("curved_wall", [False, True])
def test_tangent_and_bitangent_follow_uv(curved_wall: bool) -> None:
    """T ~ dP/du and B = N x T ~ dP/dv, from finite differences of the buffers (same SS rate)."""
    b = make_room(width=60, height=80, samples=4, curved=curved_wall, with_beauty=False)
    g = b.geometry
    P = g.P.astype(np.float64)
    uv = b.uv.uv.astype(np.float64)
    sid = g.surface_id
    assert (sid == b.uv.surface_id).all()
    checked = set()
    for r in range(2, P.shape[0] - 3, 3):
        for c in range(2, P.shape[1] - 3, 3):
            s = sid[r, c]
            if s == 0 or sid[r + 1, c] != s or sid[r, c + 1] != s:
                continue
            dp = np.stack([P[r, c + 1] - P[r, c], P[r + 1, c] - P[r, c]], axis=1)  # [3, 2]
            duv = np.stack([uv[r, c + 1] - uv[r, c], uv[r + 1, c] - uv[r, c]], axis=1)  # [2, 2]
            if abs(np.linalg.det(duv)) < 1e-12:
                continue
            jac = dp @ np.linalg.inv(duv)  # columns dP/du, dP/dv
            dpdu = jac[:, 0] / np.linalg.norm(jac[:, 0])
            dpdv = jac[:, 1] / np.linalg.norm(jac[:, 1])
            N = g.N[r, c].astype(np.float64)
            T = g.T[r, c].astype(np.float64)
            B = np.cross(N, T)
            assert dpdu @ T > 0.99, (s, r, c)
            assert dpdv @ B > 0.99, (s, r, c)
            checked.add(int(s))
    assert checked == {1, 2, 3, 4}


def test_uv_ranges(flat: BundleData) -> None:
    uv = flat.uv.uv[flat.uv.surface_id != 0]
    assert uv.min() >= -1e-6 and uv.max() <= 3.0
    for s in (1, 2, 3, 4):
        span = np.ptp(flat.uv.uv[flat.uv.surface_id == s], axis=0)
        assert (span > 0.5).all()


# ---------------------------------------------------------------------------------------------- lights


def test_lights_orientation_and_samples(flat: BundleData) -> None:
    disk, rect = flat.lights
    assert disk.shape == "disk" and rect.shape == "rect" and rect.name == "Window"
    assert np.allclose(-disk.transform[:3, 2], (0, -1, 0))  # emits down
    assert np.allclose(-rect.transform[:3, 2], (-1, 0, 0))  # emits into the room from the right wall
    for l in (disk, rect):
        R = l.transform[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert (np.hypot(disk.samples[:, 0], disk.samples[:, 1]) <= disk.radius).all()
    assert (np.abs(rect.samples[:, 0]) <= rect.width / 2).all()
    assert (np.abs(rect.samples[:, 1]) <= rect.height / 2).all()
    yd = _world_samples(disk)
    assert (yd[:, 1] < syn.ROOM_HEIGHT).all() and (yd[:, 1] > syn.CABINET_MAX[1]).all()
    yr = _world_samples(rect)
    assert (yr[:, 0] < syn.ROOM_HALF_WIDTH).all()


def test_disk_samples_stratified() -> None:
    b = make_room(width=4, height=4, samples=64, with_beauty=False)
    d = b.lights[0]
    u = np.hypot(d.samples[:, 0], d.samples[:, 1]) ** 2 / d.radius**2
    phi = np.mod(np.arctan2(d.samples[:, 1], d.samples[:, 0]), 2 * np.pi)
    cells = set(zip((u * 8).astype(int).tolist(), (phi / (2 * np.pi) * 8).astype(int).tolist()))
    assert len(cells) == 64  # one sample per (r^2, phi) stratum of the 8 x 8 grid


def test_deterministic_seed() -> None:
    a = make_room(width=8, height=8, samples=16, rect_light=True, seed=3, with_beauty=False)
    b = make_room(width=8, height=8, samples=16, rect_light=True, seed=3, with_beauty=False)
    c = make_room(width=8, height=8, samples=16, rect_light=True, seed=4, with_beauty=False)
    for la, lb, lc in zip(a.lights, b.lights, c.lights):
        assert np.array_equal(la.samples, lb.samples)
        assert not np.array_equal(la.samples, lc.samples)


# ---------------------------------------------------------------------------------------------- visibility


def _slab(o, d, lo, hi):
    t0, t1 = -math.inf, math.inf
    for a in range(3):
        if d[a] == 0.0:
            if o[a] < lo[a] or o[a] > hi[a]:
                return None
            continue
        ta, tb = (lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
    return (t0, t1) if t0 <= t1 else None


def _box_blocks(o, d, lo, hi) -> bool:
    iv = _slab(o, d, lo, hi)
    return iv is not None and iv[1] > 0.0 and iv[0] < 1.0


def _room_blocks(o, d, curved: bool) -> bool:
    """Brute force: does the segment o + t d, 0 < t < 1, cross a room wall, the floor or the ceiling?"""
    hw, hr, dep = syn.ROOM_HALF_WIDTH, syn.ROOM_HEIGHT, syn.ROOM_DEPTH

    def zback(x):
        if not curved:
            return -dep
        return syn.CYLINDER_CENTER_Z - math.sqrt(max(syn.CYLINDER_RADIUS**2 - x * x, 0.0))

    def on(t):
        return 0.0 < t < 1.0

    for axis, val in ((1, 0.0), (1, hr), (0, -hw), (0, hw)) + (() if curved else ((2, -dep),)):
        if d[axis] == 0.0:
            continue
        t = (val - o[axis]) / d[axis]
        if not on(t):
            continue
        p = [o[k] + t * d[k] for k in range(3)]
        if axis == 1 and -hw <= p[0] <= hw and zback(p[0]) <= p[2] <= 0.0:
            return True
        if axis == 0 and 0.0 <= p[1] <= hr and -dep <= p[2] <= 0.0:
            return True
        if axis == 2 and -hw <= p[0] <= hw and 0.0 <= p[1] <= hr:
            return True
    if curved:
        ox, oz = o[0], o[2] - syn.CYLINDER_CENTER_Z
        a = d[0] ** 2 + d[2] ** 2
        bq = 2 * (ox * d[0] + oz * d[2])
        cq = ox * ox + oz * oz - syn.CYLINDER_RADIUS**2
        disc = bq * bq - 4 * a * cq
        if a > 0 and disc >= 0:
            for t in ((-bq - math.sqrt(disc)) / (2 * a), (-bq + math.sqrt(disc)) / (2 * a)):
                p = [o[k] + t * d[k] for k in range(3)]
                if on(t) and p[2] <= syn.CYLINDER_CENTER_Z and -hw <= p[0] <= hw and 0.0 <= p[1] <= hr:
                    return True
    return False


@pytest.mark.parametrize("name", ["flat", "curved"])
def test_visibility_matches_brute_force(name: str, request) -> None:
    b = request.getfixturevalue(name)
    g = b.geometry
    c = b.camera.position
    sid = g.surface_id
    rng = np.random.default_rng(123)
    p = b.page_size
    delta = 1e-5  # rays this close to a cabinet edge are ambiguous at float32 positions: skipped
    outcomes = {True: 0, False: 0}
    for light, vis in zip(b.lights, b.visibility):
        dense = dense_visibility(vis, light.num_samples, sid.shape, p)
        ys = _world_samples(light)
        cov_rc = np.argwhere(sid != 0)
        in_mixed = np.kron(vis.page_class == PAGE_MIXED, np.ones((p, p), bool))[: sid.shape[0], : sid.shape[1]]
        mixed = np.argwhere(in_mixed & (sid != 0))
        picks = [cov_rc[i] for i in rng.choice(len(cov_rc), 12, replace=False)]
        if len(mixed):
            picks += [mixed[i] for i in rng.choice(len(mixed), min(12, len(mixed)), replace=False)]
        for r, col in picks:
            o = g.P[r, col].astype(np.float64) + c + syn.SHADOW_RAY_OFFSET * g.N[r, col].astype(np.float64)
            for k in range(light.num_samples):
                d = ys[k] - o
                if _room_blocks(o, d, name == "curved"):
                    expect = False
                else:
                    hit_in = _box_blocks(o, d, syn.CABINET_MIN + delta, syn.CABINET_MAX - delta)
                    hit_out = _box_blocks(o, d, syn.CABINET_MIN - delta, syn.CABINET_MAX + delta)
                    if hit_in != hit_out:
                        continue
                    expect = not hit_in
                assert bool(dense[r, col, k]) == expect, (light.name, r, col, k)
                outcomes[expect] += 1
    assert outcomes[True] > 100 and outcomes[False] > 20


def test_page_classes_disk(flat: BundleData) -> None:
    cls = flat.visibility[0].page_class
    for k in (PAGE_OCCLUDED, PAGE_LIT, PAGE_MIXED):
        assert (cls == k).any(), k
    # an occluded page holding covered subsamples exists (the cabinet umbra, not only ceiling pages)
    sid = flat.geometry.surface_id
    p = flat.page_size
    occ_cov = [
        (py, px)
        for py, px in np.argwhere(cls == PAGE_OCCLUDED)
        if (sid[py * p:(py + 1) * p, px * p:(px + 1) * p] != 0).any()
    ]
    assert occ_cov


def test_default_scene_has_mixed_and_lit_pages(default: BundleData) -> None:
    cls = default.visibility[0].page_class
    assert (cls == PAGE_LIT).any() and (cls == PAGE_MIXED).any()
    assert cls.shape == (4, 3)


# ---------------------------------------------------------------------------------------------- maps, look, beauty


def test_tile_normal_map_png(flat: BundleData) -> None:
    import OpenImageIO as oiio

    data = flat.maps[syn.TILE_MAP_PATH]
    fd, path = tempfile.mkstemp(suffix=".png")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        inp = oiio.ImageInput.open(path)
        assert inp is not None
        spec = inp.spec()
        assert spec.format == oiio.TypeDesc(oiio.UINT16) and spec.nchannels == 3
        img = inp.read_image(oiio.UINT16)
        inp.close()
    finally:
        os.unlink(path)
    assert np.array_equal(img, syn.make_tile_normal_map())
    flat_px = (img == np.array([32768, 32768, 65535], np.uint16)).all(-1)
    assert 0.3 < flat_px.mean() < 0.95  # tile tops and grout are flat, bevels are not
    v = (img.astype(np.float64) - 32768) / 32767
    assert np.allclose(np.linalg.norm(v, axis=-1), 1.0, atol=1e-3)
    assert (v[..., 2] > 0.3).all()


def test_surfaces_and_base_look(flat: BundleData) -> None:
    names = {s.surface_id: s.name for s in flat.surfaces}
    assert names == {1: "Floor", 2: "BackWall", 3: "LeftWall", 4: "RightWall"}
    look = flat.base_look
    assert look["relightLook"] == "1.0"
    for s in flat.surfaces:
        e = look["surfaces"][s.name]
        assert e["baseColor"] == list(s.material.base_color)
        assert (e["reflectivity"], e["r0"], e["shininess"]) == (s.material.reflectivity, s.material.r0,
                                                                 s.material.shininess)
        if s.name == "Floor":
            assert s.normal_map is None and e["normalMap"] is None
        else:
            assert s.normal_map == "maps/tiles.png" and e["normalMap"] == "maps/tiles.png"
            assert s.material.reflectivity == 0.6 and s.material.shininess == 300
    assert set(look["lights"]) == {"CeilingLight", "Window"}


def test_beauty_exposure(default: BundleData) -> None:
    b = default
    w = b.geometry.P.astype(np.float64) + b.camera.position
    centre = b.lights[0].transform[:3, 3]
    under = (b.geometry.surface_id == 1) & (np.hypot(w[..., 0] - centre[0], w[..., 2] - centre[2]) < 0.2)
    assert under.any()
    lum = b.beauty[under].mean()
    assert 0.5 <= lum <= 1.0
    # every hit gets at least its ambient term 0.03 * baseColor (the darkest base colour is the cabinet's)
    assert (b.beauty >= 0.03 * 0.28 - 1e-6).all()
    amb = 0.03 * np.array(b.surfaces[0].material.base_color)
    assert (b.beauty[b.geometry.surface_id == 1] >= amb - 1e-6).all()


def _decode_png16(data: bytes) -> np.ndarray:
    import OpenImageIO as oiio

    fd, path = tempfile.mkstemp(suffix=".png")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        inp = oiio.ImageInput.open(path)
        img = inp.read_image(oiio.UINT16)
        inp.close()
    finally:
        os.unlink(path)
    v = np.clip((img.astype(np.float64) - 32768) / 32767, -1, 1)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _bilinear(tex: np.ndarray, u: float, v: float) -> np.ndarray:
    th, tw = tex.shape[:2]
    fx, fy = u * tw - 0.5, (1 - v) * th - 0.5
    x0, y0 = math.floor(fx), math.floor(fy)
    ax, ay = fx - x0, fy - y0
    t = lambda x, y: tex[y % th, x % tw]  # noqa: E731
    return (1 - ay) * ((1 - ax) * t(x0, y0) + ax * t(x0 + 1, y0)) + ay * ((1 - ax) * t(x0, y0 + 1) + ax * t(x0 + 1, y0 + 1))


def test_beauty_is_direct_plus_ambient(flat: BundleData) -> None:
    """Covered pixels (sg = su = 1): beauty == 0.03 rho + the contract's direct light, recomputed here
    per sample from the stored buffers, paged visibility and PNG normal map."""
    b = flat
    g = b.geometry
    sid = g.surface_id
    tex = _decode_png16(b.maps[syn.TILE_MAP_PATH])
    surf = {s.surface_id: s for s in b.surfaces}
    dense = [dense_visibility(v, l.num_samples, sid.shape, b.page_size) for l, v in zip(b.lights, b.visibility)]
    rng = np.random.default_rng(7)
    cov = np.argwhere((sid != 0) & (sid == b.uv.surface_id))
    for r, c in cov[rng.choice(len(cov), 25, replace=False)]:
        s = surf[int(sid[r, c])]
        mat = s.material
        rho = np.array(mat.base_color)
        x = g.P[r, c].astype(np.float64)
        N = g.N[r, c].astype(np.float64)
        T = g.T[r, c].astype(np.float64)
        T = T - (N @ T) * N
        T /= np.linalg.norm(T)
        B = np.cross(N, T)
        n = N
        if s.normal_map:
            m = _bilinear(tex, *b.uv.uv[r, c].astype(np.float64))
            n = m[0] * T + m[1] * B + m[2] * N
            n /= np.linalg.norm(n)
        wo = -x / np.linalg.norm(x)
        total = 0.03 * rho
        for li, l in enumerate(b.lights):
            R = l.transform[:3, :3]
            area = (math.pi * l.radius**2) if l.shape == "disk" else l.width * l.height
            le = np.array(l.color) * l.intensity * 2**l.exposure / area
            nl = -R[:, 2]
            acc = np.zeros(3)
            for k, y in enumerate(_world_samples(l) - b.camera.position):
                if not dense[li][r, c, k]:
                    continue
                d = y - x
                dist = np.linalg.norm(d)
                wi = d / dist
                ci, cl = n @ wi, -(nl @ wi)
                if ci <= 0 or N @ wi <= 0 or cl <= 0:
                    continue
                h = (wi + wo) / np.linalg.norm(wi + wo)
                F = mat.r0 + (1 - mat.r0) * (1 - max(0.0, h @ wi)) ** 5
                D = (mat.shininess + 2) / (2 * math.pi) * max(0.0, n @ h) ** mat.shininess
                nwo = n @ wo
                spec = 0.0
                if nwo > 0:
                    G = min(1.0, 2 * (n @ h) * nwo / (wo @ h), 2 * (n @ h) * ci / (wo @ h))
                    spec = F * D * G / (4 * nwo * ci)
                f = mat.reflectivity * (spec + (1 - F) * rho / math.pi) + (1 - mat.reflectivity) * rho / math.pi
                acc += f * le * ci * cl / dist**2
            total = total + acc * area / l.num_samples
        assert np.allclose(b.beauty[r, c], total, rtol=2e-3, atol=1e-5), (r, c, b.beauty[r, c], total)
