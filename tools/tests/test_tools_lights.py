"""Mitsuba area lights → UsdLux: emitting side, extent, radiance; stratified light samples."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scene_util import floor_xml, write_scene

from relight_tools.mitsuba_env import mitsuba
from relight_tools.sampling import concentric_disk, grid_dims, light_samples, stratified_unit_square
from relight_tools.scene import load_scene

#: Mitsuba stores to_world in float32: mapped points land within ~1e-6 of the exact ones.
FRAME_TOL = 1e-5

TRANSFORMS = {
    "down": '<rotate x="1" angle="90"/><translate y="2"/>',
    "tilted": '<rotate x="1" angle="70"/><rotate y="1" angle="35"/><translate x="0.3" y="2" z="-0.2"/>',
    "mirrored": '<scale x="-1"/><rotate x="1" angle="90"/><translate y="2"/>',
}


def _light_scene(tmp_path, kind, tf, flip=False, scale='<scale x="0.2" y="0.1"/>', radiance=(2.0, 3.0, 5.0)):
    if kind == "disk":
        scale = '<scale value="0.15"/>'
    flip_xml = '<boolean name="flip_normals" value="true"/>' if flip else ""
    body = floor_xml(half=3.0) + (
        f'<shape type="{"disk" if kind == "disk" else "rectangle"}" id="L">{flip_xml}'
        f'<transform name="to_world">{scale}{tf}</transform>'
        f'<emitter type="area"><rgb name="radiance" value="{", ".join(map(str, radiance))}"/></emitter></shape>')
    return write_scene(tmp_path, f"light_{kind}", body)


def _look_at(mi, scene, origin, target):
    """Radiance seen by a 1x1-pixel, 0.5-degree camera at origin looking at target (emitters only)."""
    up = np.cross(target - origin, [1.0, 0.0, 0.0])
    if np.linalg.norm(up) < 1e-6:
        up = np.cross(target - origin, [0.0, 0.0, 1.0])
    sensor = mi.load_dict({
        "type": "perspective", "fov": 0.5,
        "to_world": mi.ScalarTransform4f().look_at(origin=origin.tolist(), target=target.tolist(), up=up.tolist()),
        "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": 4},
    })
    integ = mi.load_dict({"type": "path", "max_depth": 1})
    return np.asarray(mi.render(scene, sensor=sensor, integrator=integ, spp=4), np.float64).reshape(-1)[:3]


@pytest.mark.parametrize("kind", ["disk", "rect"])
@pytest.mark.parametrize("tf", list(TRANSFORMS))
@pytest.mark.parametrize("flip", [False, True])
def test_usd_light_emits_where_mitsuba_does(tmp_path, kind, tf, flip):
    mi = mitsuba()
    p = _light_scene(tmp_path, kind, TRANSFORMS[tf], flip)
    info = load_scene(p, ["Floor"], check_inside=False)
    (light,) = info.lights
    M = light.transform
    assert np.allclose(M[:3, :3].T @ M[:3, :3], np.eye(3), atol=1e-6) and np.linalg.det(M[:3, :3]) > 0
    c = M[:3, 3]
    n_usd = M[:3, :3] @ np.array([0.0, 0.0, -1.0])  # UsdLux emits towards local -Z
    front = _look_at(mi, info.scene, c + 1.0 * n_usd, c)
    back = _look_at(mi, info.scene, c - 1.0 * n_usd, c)
    assert np.allclose(front, [2.0, 3.0, 5.0], rtol=1e-5), front
    assert np.allclose(back, 0.0), back
    assert light.radiance == (2.0, 3.0, 5.0)
    rl = light.to_relight(np.zeros((1, 2)), 0)
    assert (rl.color, rl.intensity, rl.exposure, rl.normalize) == ((2.0, 3.0, 5.0), 1.0, 0.0, False)
    # extent: the USD outline maps onto Mitsuba's unit disk rim / the corners of [-1, 1]^2
    tw = np.array(mi.traverse(light.shape)["to_world"].matrix, np.float64).reshape(4, 4)
    inv = np.linalg.inv(tw)
    if kind == "disk":
        a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        pts = np.c_[light.radius * np.cos(a), light.radius * np.sin(a)]
    else:
        pts = np.array([[sx * light.width / 2, sy * light.height / 2] for sx in (-1, 1) for sy in (-1, 1)])
    world = (M @ np.c_[pts, np.zeros(len(pts)), np.ones(len(pts))].T).T
    local = (inv @ world.T).T[:, :3]
    assert np.abs(local[:, 2]).max() < FRAME_TOL
    if kind == "disk":
        assert np.abs(np.linalg.norm(local[:, :2], axis=1) - 1).max() < FRAME_TOL
    else:
        assert np.abs(np.abs(local[:, :2]) - 1).max() < FRAME_TOL


def test_bundle_lights_round_trip(tmp_path):
    from relight import open_bundle
    from relight_tools.bake import BakeOptions, bake

    p = _light_scene(tmp_path, "rect", TRANSFORMS["tilted"], radiance=(0.5, 7.0, 1.25))
    r = bake(p, ["Floor"], tmp_path / "b", BakeOptions(ss_geometry=1, ss_uv=1, samples={"*": 12}, beauty_spp=0,
                                                     progress=False))
    (light,) = open_bundle(r.path).manifest.lights
    assert light.shape == "rect" and light.color == pytest.approx((0.5, 7.0, 1.25))
    assert light.width == pytest.approx(0.4) and light.height == pytest.approx(0.2)
    assert light.intensity == 1.0 and light.exposure == 0.0 and not light.normalize
    assert (np.abs(light.samples[:, 0]) <= 0.2).all() and (np.abs(light.samples[:, 1]) <= 0.1).all()


def test_grid_dims():
    assert grid_dims(64) == (8, 8)
    assert grid_dims(12, aspect=3.0) == (6, 2)
    assert grid_dims(7) in ((7, 1), (1, 7))
    assert grid_dims(1) == (1, 1)
    with pytest.raises(ValueError):
        grid_dims(0)


def test_stratified_samples_one_per_cell():
    rng = np.random.default_rng(0)
    p = stratified_unit_square(48, rng, aspect=4 / 3)
    nx, ny = grid_dims(48, 4 / 3)
    cells = np.floor(p[:, 0] * nx).astype(int) + nx * np.floor(p[:, 1] * ny).astype(int)
    assert sorted(cells) == list(range(48))
    rect = light_samples("rect", 48, rng, width=0.4, height=0.3)
    assert (np.abs(rect[:, 0]) <= 0.2).all() and (np.abs(rect[:, 1]) <= 0.15).all()


def test_concentric_map_is_area_preserving():
    rng = np.random.default_rng(1)
    d = concentric_disk(rng.random((200_000, 2)))
    r2 = (d * d).sum(1)
    assert r2.max() <= 1 + 1e-12
    # uniform on the disk: r^2 ~ U(0, 1) and the angle ~ U(-pi, pi); Kolmogorov-Smirnov at 200k
    # points has a 99.9% critical value of 1.95 / sqrt(n) = 0.0044
    ks = np.abs(np.sort(r2) - (np.arange(r2.size) + 0.5) / r2.size).max()
    assert ks < 1.95 / math.sqrt(r2.size)
    ang = np.sort((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi))
    assert np.abs(ang - (np.arange(ang.size) + 0.5) / ang.size).max() < 1.95 / math.sqrt(ang.size)
    # stratified disk samples: every sample inside, counts per quadrant exact for a 16 x 16 grid
    s = light_samples("disk", 256, rng, radius=0.3)
    assert (np.linalg.norm(s, axis=1) <= 0.3).all()
    q = (s[:, 0] > 0).astype(int) + 2 * (s[:, 1] > 0)
    assert np.bincount(q, minlength=4).tolist() == [64, 64, 64, 64]
