"""A minimal, exactly known bundle built in a few lines: a plane z = 0 facing a camera at z = 5,
one disc light at z = 2 facing the plane. Used by the format tests, where speed matters."""

from __future__ import annotations

import numpy as np

from relight.model import BundleData, Camera, GeometryBuffer, Light, Material, Surface, UVBuffer
from relight.visibility import build_light_visibility


def stratified_disc(n: int, radius: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = int(np.ceil(np.sqrt(n)))
    cells = [(i, j) for i in range(k) for j in range(k)][:n]
    u = np.array([(i + rng.random()) / k for i, _ in cells])
    v = np.array([(j + rng.random()) / k for _, j in cells])
    r = radius * np.sqrt(u)
    return np.stack([r * np.cos(2 * np.pi * v), r * np.sin(2 * np.pi * v)], axis=-1)


def _grid(w: int, h: int, s: int) -> tuple[np.ndarray, np.ndarray]:
    """World XY of subsample centres on the plane z=0 seen by an orthographic-like mapping:
    pixel (x, y) covers world x in [-1, 1] across the width and y in [1, -1] down the height."""
    xs = (np.arange(w * s) + 0.5) / (w * s) * 2 - 1
    ys = 1 - (np.arange(h * s) + 0.5) / (h * s) * 2
    return np.meshgrid(xs, ys)


def minimal_bundle_data(w: int = 8, h: int = 6, sg: int = 2, su: int = 2, samples: int = 40,
                        page: int = 4, with_beauty: bool = True) -> BundleData:
    cam = Camera(transform=np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 5.0], [0, 0, 0, 1]]))
    light = Light("Disc", "disk", np.array([[1, 0, 0, 0.2], [0, 1, 0, 0], [0, 0, 1, 2.0], [0, 0, 0, 1]]),
                  stratified_disc(samples, 0.3), radius=0.3, intensity=10.0, normalize=True, index=0)
    surfaces = [Surface("Left", 1, Material((0.8, 0.2, 0.2), 0.5, 0.04, 100.0)),
                Surface("Right", 2, Material((0.2, 0.8, 0.2), 0.0, 0.04, 10.0))]

    def gbuf(s: int) -> tuple[np.ndarray, np.ndarray]:
        X, Y = _grid(w, h, s)
        ids = np.where(X < 0, 1, 2).astype(np.uint32)
        ids[(X > 0.7) & (Y > 0.6)] = 0  # a corner with no re-shadable surface
        world = np.stack([X, Y, np.zeros_like(X)], axis=-1)
        return world, ids

    world_g, ids_g = gbuf(sg)
    P = (world_g - cam.position).astype(np.float32)
    N = np.broadcast_to(np.array([0, 0, 1], np.float32), P.shape).copy()
    T = np.broadcast_to(np.array([1, 0, 0], np.float32), P.shape).copy()
    world_u, ids_u = gbuf(su)
    uv = np.stack([(world_u[..., 0] + 1) / 2, (world_u[..., 1] + 1) / 2], axis=-1).astype(np.float32)
    # Visibility: an occluding wall x < -0.5 - 0.4*(sample x) (a soft, sample-dependent edge).
    sx = light.samples[:, 0]
    bits = world_g[..., 0, None] > (-0.5 - 0.4 * sx)[None, None, :]
    vis = build_light_visibility(bits, ids_g != 0, page)
    beauty = None
    if with_beauty:
        beauty = np.full((h, w, 3), 0.25, np.float32)
    return BundleData(
        camera=cam, lights=[light], surfaces=surfaces, resolution=(w, h), ss_geometry=sg, ss_uv=su,
        page_size=page, geometry=GeometryBuffer(P, N, T, ids_g), uv=UVBuffer(uv, ids_u), visibility=[vis],
        beauty=beauty, base_look={"relightLook": "1.0"} if with_beauty else None,
    )
