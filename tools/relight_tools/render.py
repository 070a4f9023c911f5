"""Mitsuba rendering building blocks shared by the bake and the reference: G-buffer passes through the
``aov`` integrator, multi-pass path tracing with bounded memory, and batched shadow-ray tests."""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np
from tqdm import tqdm

from .scene import SceneCamera

__all__ = [
    "AovRenderer",
    "render_image",
    "camera_sensor",
    "ray_test_pairs",
    "LANES_PER_PASS",
    "RAYS_PER_LAUNCH",
]

#: Samples rendered in one Mitsuba wavefront (one ``mi.render`` call). JIT variants keep the state of
#: every lane of a wavefront alive at once (~100s of bytes each); 2^22 lanes stay below ~1 GB.
LANES_PER_PASS = 1 << 22
#: Shadow rays per ``scene.ray_test`` launch: 2^22 rays of float32 origin/target/mask need ~150 MB.
RAYS_PER_LAUNCH = 1 << 22


def camera_sensor(mi: ModuleType, cam: SceneCamera, width: int, height: int, sampler: dict) -> Any:
    """A perspective sensor equal to the scene's (same to_world, horizontal fov, clip planes) with its
    own film (box reconstruction filter: each sample counts for its own pixel only) and sampler."""
    return mi.load_dict({
        "type": "perspective",
        "fov": float(cam.x_fov_deg),
        "fov_axis": "x",
        "near_clip": float(cam.near_clip),
        "far_clip": float(cam.far_clip),
        "to_world": mi.ScalarTransform4f(cam.to_world.tolist()),
        "film": {"type": "hdrfilm", "width": int(width), "height": int(height), "rfilter": {"type": "box"},
                 "pixel_format": "rgb", "sample_border": False},
        "sampler": sampler,
    })


class AovRenderer:
    """Renders G-buffer passes at ``ss`` x ``ss`` subsamples per pixel, band by band.

    One sample per subsample, at its centre: a ``stratified`` sampler with one non-jittered stratum
    puts the film sample at (i + 0.5, j + 0.5) of the supersampled film, which is the spec's subsample
    point ((i + 0.5) / s, (j + 0.5) / s) in pixel units (bundle.md §8.5), and the box filter of radius
    0.5 keeps each value in its own subsample (no averaging of positions across edges).

    ``aovs`` is the ``aov`` integrator's list, e.g. ``"p:position,n:sh_normal,s:shape_index"``.
    """

    def __init__(self, mi: ModuleType, scene: Any, cam: SceneCamera, ss: int, aovs: str) -> None:
        self.mi = mi
        self.scene = scene
        self.width = cam.width * ss
        self.height = cam.height * ss
        self.sensor = camera_sensor(mi, cam, self.width, self.height,
                                    {"type": "stratified", "sample_count": 1, "jitter": False})
        self.integrator = mi.load_dict({"type": "aov", "aovs": aovs})
        self.params = mi.traverse(self.sensor)
        self.names = [a.split(":")[0] for a in aovs.split(",")]

    def rows(self, r0: int, r1: int) -> dict[str, np.ndarray]:
        """Render subsample rows [r0, r1): name -> float32 [r1 - r0, width, C]."""
        mi = self.mi
        self.params["film.crop_offset"] = mi.ScalarPoint2u(0, r0)
        self.params["film.crop_size"] = mi.ScalarVector2u(self.width, r1 - r0)
        self.params.update()
        mi.render(self.scene, sensor=self.sensor, integrator=self.integrator, spp=1, seed=0)
        bm = self.sensor.film().bitmap()
        fields = [f.name for f in bm.struct_()]
        arr = np.array(bm, copy=True)
        out: dict[str, np.ndarray] = {}
        for name in self.names:
            idx = [i for i, f in enumerate(fields) if f.split(".")[0] == name]
            if not idx:
                raise RuntimeError(f"the aov integrator produced no channel {name!r} (got {fields})")
            out[name] = arr[..., idx].astype(np.float32)
        return out


def render_image(mi: ModuleType, scene: Any, cam: SceneCamera, integrator: Any, spp: int, seed: int,
                 progress: bool, desc: str, width: int | None = None, height: int | None = None) -> np.ndarray:
    """Render ``spp`` samples per pixel in passes of at most LANES_PER_PASS lanes; returns the mean,
    float64 [H, W, 3]. Each pass uses its own sampler seed, so the passes are independent estimates."""
    w = width or cam.width
    h = height or cam.height
    per_pass = max(1, min(spp, LANES_PER_PASS // (w * h)))
    sensor = camera_sensor(mi, cam, w, h, {"type": "independent", "sample_count": per_pass})
    acc = np.zeros((h, w, 3))
    done = 0
    k = 0
    with tqdm(total=spp, desc=desc, unit="spp", disable=not progress, leave=False) as bar:
        while done < spp:
            n = min(per_pass, spp - done)
            # Mitsuba's seed is a uint32: fold the (seed, pass) pair into 32 bits
            pass_seed = (seed * 1_000_003 + k) % (1 << 32)
            img = mi.render(scene, sensor=sensor, integrator=integrator, spp=n, seed=pass_seed)
            acc += np.asarray(img, dtype=np.float64)[..., :3] * n
            done += n
            k += 1
            bar.update(n)
    return acc / spp


def ray_test_pairs(mi: ModuleType, scene: Any, origins: np.ndarray, targets: np.ndarray,
                   target_offset: float) -> np.ndarray:
    """Visibility of every (origin, target) pair: bool [n, k], True = nothing in between.

    origins: float64 [n, 3] world points already offset from their surface; targets: float64 [k, 3]
    world light-sample points. Each segment is tested with ``scene.ray_test`` from the origin up to
    ``target_offset`` before the target (so the light's own shape is not hit).
    """
    n, k = origins.shape[0], targets.shape[0]
    if n == 0:
        return np.zeros((0, k), dtype=bool)
    if mi.variant().startswith("scalar"):
        return _ray_test_scalar(mi, scene, origins, targets, target_offset)
    import drjit as dr

    o_all = mi.Point3f(*[origins[:, j].astype(np.float32) for j in range(3)])
    y_all = mi.Point3f(*[targets[:, j].astype(np.float32) for j in range(3)])
    idx = dr.arange(mi.UInt32, n * k)
    oi = idx // k
    yi = idx - oi * k
    o = dr.gather(mi.Point3f, o_all, oi)
    y = dr.gather(mi.Point3f, y_all, yi)
    d = y - o
    dist = dr.norm(d)
    ray = mi.Ray3f(o, d / dist)
    ray.maxt = dist - target_offset
    blocked = scene.ray_test(ray)
    vis = np.asarray(~blocked, dtype=bool).reshape(n, k)
    return vis


def _ray_test_scalar(mi: ModuleType, scene: Any, origins: np.ndarray, targets: np.ndarray,
                     target_offset: float) -> np.ndarray:
    out = np.zeros((origins.shape[0], targets.shape[0]), dtype=bool)
    for a, o in enumerate(origins):
        for b, y in enumerate(targets):
            d = y - o
            dist = float(np.linalg.norm(d))
            ray = mi.Ray3f(mi.Point3f(*o), mi.Vector3f(*(d / dist)))
            ray.maxt = dist - target_offset
            out[a, b] = not bool(scene.ray_test(ray))
    return out

