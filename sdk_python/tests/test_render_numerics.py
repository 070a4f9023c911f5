"""Numerics of the fast path (spec/shading.md §11, §15): extremes never produce NaN or inf and still
agree with the float64 reference; the estimator converges to a closed-form integral."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from relight.model import BundleData, Camera, GeometryBuffer, Light, Material, Surface, UVBuffer
from relight.render import Renderer, combine_weights, pair_sums
from relight.render.reference import reference_render
from relight.visibility import build_light_visibility

from minimal import stratified_disc

#: Fast (float32) vs reference (float64) on the extreme scenes, relative per pixel. Measured worst
#: over the cases below: 4.3e-3, the shininess-1e5 highlight, where (n.h)^s amplifies the float32
#: error of n.h (~6e-8) by s: 1e5 * 6e-8 = 6e-3 is the analytic bound. 1e-2 holds that bound with
#: margin. The other cases measured <= 5.4e-7 (the light 1e-4 from the surface: light-centred
#: float32 coordinates keep 1/dist^2 accurate; camera-relative ones, rounded at |y| ~ 3, would carry
#: ~2^-24 * 3 / 1e-4 ~ 2e-3 of dist, by estimate).
EXTREME_REL = 1e-2
EXTREME_ABS = 1e-9
#: Grazing view (n.w_o ~ 1e-3) with a glossy mirror reflection, error relative to the image peak:
#: cosines of float32 unit vectors have absolute error ~2e-7, i.e. ~2e-4 relative at 1e-3, and the
#: estimator multiplies two or three such factors: ~5e-4; 1e-3 (the conformance suite's
#: TOL_GRAZING). Measured on test_glossy_reflection_at_grazing_view: 3.9e-6 (s = 100) and 1.5e-4
#: (s = 2000) with the component form of h; computing |w_i + w_o|^2 as 2 (1 + w_i.w_o) instead gave
#: 6.8e-3 and 0.42.
GRAZING_REL = 1e-3


def _plane(cam: np.ndarray, lights: list[Light], mat: Material, w: int = 8, h: int = 8, s: int = 1,
           vis_fn=None, extent: float = 1.0) -> BundleData:
    """The plane z = 0, x, y in [-extent, extent] (pixel rows top = +y), normal +z, tangent +x, one
    surface, seen from camera position ``cam`` (only positions relative to it matter). Visibility
    all 1 unless ``vis_fn(world [Hs, Ws, 3], light) -> bool [Hs, Ws, N]``."""
    xs = ((np.arange(w * s) + 0.5) / (w * s) * 2 - 1) * extent
    ys = (1 - (np.arange(h * s) + 0.5) / (h * s) * 2) * extent
    X, Y = np.meshgrid(xs, ys)
    world = np.stack([X, Y, np.zeros_like(X)], -1)
    P = (world - cam).astype(np.float32)
    N = np.broadcast_to(np.float32([0, 0, 1]), P.shape).copy()
    T = np.broadcast_to(np.float32([1, 0, 0]), P.shape).copy()
    ids = np.ones(X.shape, np.uint32)
    uv = np.stack([(X + 1) / 2, (Y + 1) / 2], -1).astype(np.float32)
    vis = []
    for l in lights:
        bits = np.ones(X.shape + (l.num_samples,), bool) if vis_fn is None else vis_fn(world, l)
        vis.append(build_light_visibility(bits, ids != 0, 4))
    camera = Camera(transform=np.array([[1, 0, 0, cam[0]], [0, 1, 0, cam[1]], [0, 0, 1, cam[2]], [0, 0, 0, 1.0]]))
    return BundleData(camera=camera, lights=lights, surfaces=[Surface("Plane", 1, mat)], resolution=(w, h),
                      ss_geometry=s, ss_uv=s, page_size=4, geometry=GeometryBuffer(P, N, T, ids),
                      uv=UVBuffer(uv, ids.copy()), visibility=vis,
                      precision={"position": "float", "normal": "float", "tangent": "float", "uv": "float"})


def _disc(z: float, radius: float, samples: np.ndarray, center=(0.0, 0.0), normalize=False, intensity=1.0,
          index=0, name="Disc") -> Light:
    """A disc light at height z over the plane, emitting down (-z: local -Z = world -Z)."""
    M = np.eye(4)
    M[:3, 3] = (center[0], center[1], z)
    return Light(name, "disk", M, samples, radius=radius, intensity=intensity, normalize=normalize, index=index)


def _check(data: BundleData, look=None) -> np.ndarray:
    img = Renderer(data).render(look)
    ref = reference_render(data, look)
    assert np.isfinite(img).all() and np.isfinite(ref).all()
    err = np.abs(img - ref)
    assert (err <= EXTREME_ABS + EXTREME_REL * np.abs(ref)).all(), f"worst {(err / np.maximum(ref, 1e-30)).max():.2e}"
    return img


@pytest.mark.parametrize("shininess", [0.0, 1e5, 1e7])
def test_huge_and_zero_shininess(shininess: float) -> None:
    smp = stratified_disc(64, 0.3, seed=1)
    data = _plane(np.array([0.0, -0.3, 3.0]), [_disc(1.0, 0.3, smp)], Material((0.5, 0.5, 0.5), 1.0, 0.04, shininess))
    img = _check(data)
    assert img.max() > 0


def test_light_sample_1e4_from_the_surface() -> None:
    """A disc 1e-4 above the plane, facing it, with a sample exactly above a subsample centre:
    1/dist^2 = 1e8 there. Also a rect light standing on the plane (its lower edge touches it:
    cos_l and cos_i go to 0 together) and a sample exactly at a subsample (dist = 0)."""
    w = h = 8
    cx, cy = (0.5 / w) * 2 - 1 + 2.0 * 3 / w, 1 - (0.5 / h) * 2 - 2.0 * 4 / h  # centre of pixel (3, 4)
    smp = np.vstack([[0.0, 0.0], stratified_disc(31, 0.2, seed=2)])
    near = _disc(1e-4, 0.2, smp, center=(cx, cy), name="Near")
    M = np.eye(4)  # rect: local X -> world y, local Y -> world z, local Z -> world +x (emits towards -x)
    M[:3, :3] = np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]]).T
    M[:3, 3] = (-0.2, 0.0, 0.25)
    ab = np.array([[0.0, -0.25], [0.3, -0.25], [0.0, 0.0], [-0.2, 0.1], [0.1, 0.2]])  # 2 on the bottom edge (z = 0)
    rect = Light("Standing", "rect", M, ab, width=1.0, height=0.5, intensity=2.0, index=1)
    on = _disc(0.0, 0.1, np.array([[0.0, 0.0], [0.05, 0.0]]), center=(cx, cy), name="OnSurface", index=2)
    data = _plane(np.array([0.1, -0.4, 2.0]), [near, rect, on], Material((0.6, 0.5, 0.4), 0.5, 0.04, 200.0))
    img = _check(data)
    assert img[4, 3].max() > 1e4 and img[4, 3].max() == img.max(), "the sample 1e-4 above pixel (3, 4) dominates"


def test_sample_exactly_at_a_shading_point_contributes_nothing() -> None:
    """dist = 0 (§15.3): with exactly representable coordinates the light-centred position of the
    subsample and the sample are both exactly 0, so every term of that pair is 0/0 or inf; the
    pair must drop out without a NaN reaching the sums."""
    cx, cy = -0.125, -0.125  # centre of pixel (3, 4): binary fractions, exact in float32
    at = _disc(0.0, 0.1, np.array([[0.0, 0.0], [0.05, 0.0]]), center=(cx, cy), name="AtPoint")
    tilted = np.eye(4)
    tilted[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]]).T  # emits towards +y, its plane y = cy
    tilted[:3, 3] = (cx, cy, 0.0)
    rect = Light("Through", "rect", tilted, np.array([[0.0, 0.0], [0.1, 0.1]]), width=0.5, height=0.5, index=1)
    key = _disc(1.0, 0.2, stratified_disc(16, 0.2, seed=5), index=2, name="Key")
    data = _plane(np.array([0.0, 0.0, 2.0]), [at, rect, key], Material((0.5, 0.5, 0.5), 0.5, 0.04, 50.0))
    assert tuple(data.geometry.P[4, 3]) == (cx, cy, -2.0)  # the sample coincides with the subsample bit for bit
    img = _check(data)
    assert img[4, 3].max() > 0  # the key light still shades it


def test_glossy_reflection_at_grazing_view() -> None:
    """Camera 0.02 above a 30-unit plane, light in the mirror direction: w_i ~ -w_o, where
    |w_i + w_o|^2 computed as 2 (1 + w_i.w_o) would cancel to a few float32 ulps and move the
    highlight by percent; the component form keeps it within GRAZING_REL."""
    smp = stratified_disc(64, 0.5, seed=6)
    M = np.eye(4)
    a = math.radians(-80.0)  # emits towards -x and 10 degrees down, at the camera side of the plane
    M[:3, :3] = np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])
    M[:3, 3] = (16.0, 0.0, 0.1)
    light = Light("Low", "disk", M, smp, radius=0.5, intensity=50.0, index=0)
    for shin in (100.0, 2000.0):
        # 13 rows put a row of subsamples on y = 0, the mirror plane; the mirror point is x ~ -10.7
        data = _plane(np.array([-16.0, 0.0, 0.02]), [light], Material((0.3, 0.3, 0.3), 1.0, 0.04, shin),
                      w=16, h=13, extent=15.0)
        img = Renderer(data).render()
        ref = reference_render(data)
        peak = np.abs(ref).max()
        assert peak > 0 and np.isfinite(img).all()
        assert np.abs(img - ref).max() <= GRAZING_REL * peak


def test_grazing_view_and_grazing_light() -> None:
    """Camera 0.02 above the plane, 30 units away (n.w_o ~ 7e-4), and a light almost in the plane."""
    smp = stratified_disc(48, 0.3, seed=3)
    M = np.eye(4)  # a disc far along +x, tilted to face the plane at a grazing angle
    a = math.radians(88.0)
    R = np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])
    M[:3, :3] = R
    M[:3, 3] = (6.0, 0.0, 0.35)
    grazing = Light("Grazing", "disk", M, smp, radius=0.3, intensity=30.0, index=0)
    top = _disc(1.5, 0.3, stratified_disc(48, 0.3, seed=4), center=(0.3, -0.2), index=1, name="Top")
    for shin in (50.0, 5000.0):
        data = _plane(np.array([-30.0, 0.0, 0.02]), [grazing, top], Material((0.5, 0.5, 0.5), 1.0, 0.04, shin))
        img = _check(data)
        assert img.max() > 0


def test_single_pair_is_the_formula() -> None:
    """pair_sums + combine_weights for one (subsample, sample) pair against spec §10-§11 typed out
    by hand in float64."""
    x = np.array([0.3, -0.2, -2.0])  # camera-relative
    n = np.array([0.1, 0.2, 1.0])
    n /= np.linalg.norm(n)
    Nh = np.array([0.0, 0.0, 1.0])
    y = np.array([0.8, 0.4, -1.1])
    n_l = np.array([0.2, -0.1, -1.0])
    n_l /= np.linalg.norm(n_l)
    c_l = y + np.array([0.05, 0.02, 0.0])  # a light centre near the sample
    rho, r, R0, s = np.array([0.7, 0.5, 0.2]), 0.6, 0.04, 80.0
    wo = -x / np.linalg.norm(x)
    d = y - x
    dist = np.linalg.norm(d)
    wi = d / dist
    h = (wi + wo) / np.linalg.norm(wi + wo)
    F = R0 + (1 - R0) * (1 - h @ wi) ** 5
    D = (s + 2) / (2 * math.pi) * (n @ h) ** s
    G = min(1, 2 * (n @ h) * (n @ wo) / (wo @ h), 2 * (n @ h) * (n @ wi) / (wo @ h))
    f = r * (F * D * G / (4 * (n @ wo) * (n @ wi)) + (1 - F) * rho / math.pi) + (1 - r) * rho / math.pi
    expect = f * (n @ wi) * (n_l @ -wi) / dist**2
    xp = x - c_l
    xl = np.concatenate([xp, [n_l @ xp]])
    sub = np.concatenate([n, Nh, wo, [n @ wo, 1 / (n @ wo), x @ x]])
    yp = y - c_l
    smp = np.array([[yp[0]], [yp[1]], [yp[2]], [y @ y], [n_l @ yp]])
    sums = pair_sums(torch.tensor(xl[None], dtype=torch.float32), torch.tensor(sub[None], dtype=torch.float32),
                     torch.tensor(smp, dtype=torch.float32),
                     torch.tensor(s, dtype=torch.float32))[0].double().numpy()
    cA1, cA2, cB1, cB3 = combine_weights(r, R0, s)
    got = (cA1 * sums[0] + cA2 * sums[1]) + rho * (cB1 * sums[2] + cB3 * sums[3])
    np.testing.assert_allclose(got, expect, rtol=1e-5)  # float32 evaluation of an O(1) expression


def _disc_irradiance(L: float, R: float, z: float, d: float) -> float:
    """Irradiance at height z below a Lambertian disc of radiance L and radius R, parallel to the
    receiver, at lateral distance d from the axis (closed form)."""
    return 0.5 * math.pi * L * (1 - (z * z + d * d - R * R) / math.sqrt((z * z + d * d + R * R) ** 2 - 4 * R * R * d * d))


#: Stratified MC over 4096 disc samples (minimal.stratified_disc) of a smooth integrand (a
#: Lambertian receiver, full visibility). Measured worst relative error over the 8x8 plane for
#: seeds 0..4: 3.1e-4 .. 6.1e-4 (the float64 reference shows the same, so it is the estimator's
#: Monte Carlo error, not arithmetic); 2e-3 allows ~3x. A missing or doubled cosine is off by > 10%.
CONVERGENCE_REL = 2e-3


def test_estimator_converges_to_the_closed_form_disc_integral() -> None:
    L, R, z = 3.0, 0.4, 0.7
    smp = stratified_disc(4096, R, seed=0)
    rho = np.array([0.8, 0.5, 0.3])
    data = _plane(np.array([0.0, 0.0, 4.0]), [_disc(z, R, smp, intensity=L)], Material(tuple(rho), 0.0, 0.04, 10.0))
    img = Renderer(data).render()
    xs = (np.arange(8) + 0.5) / 8 * 2 - 1
    ys = 1 - (np.arange(8) + 0.5) / 8 * 2
    X, Y = np.meshgrid(xs, ys)
    E = np.vectorize(lambda d: _disc_irradiance(L, R, z, d))(np.hypot(X, Y))
    expect = rho[None, None, :] / math.pi * E[..., None]
    np.testing.assert_allclose(img, expect, rtol=CONVERGENCE_REL)
