"""Small hand-built scenes for the conformance cases: planar parallelograms seen by a pinhole camera,
ray cast exactly in float64, with disc and rect lights and ray-cast (or prescribed) visibility.

A scene is data only; :func:`build` turns it into a :class:`relight.BundleData` (G-buffers at both
supersampling rates, stratified light samples, paged visibility) deterministically. The scenes are
physically plausible but need not be physical: conformance only needs well-defined inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from relight.model import BundleData, Camera, GeometryBuffer, Light, LightVisibility, Surface, UVBuffer
from relight.visibility import build_light_visibility

__all__ = [
    "Rect",
    "Scene",
    "look_at",
    "disc_light",
    "rect_light",
    "disc_samples",
    "rect_samples",
    "build",
    "translate_scene",
]

#: Shadow rays start this far (in scene units) off the surface along its geometric normal, so a
#: segment never re-hits its own plane through rounding; the scenes' features are >= 1e-2 apart.
SHADOW_OFFSET = 1e-7


@dataclass
class Rect:
    """A parallelogram origin + a e1 + b e2, (a, b) in [0, 1]^2. Its UV is
    (uv0[0] + a uv_span[0], uv0[1] + b uv_span[1]), so T = e1/|e1| points along +u. ``surface_id``
    0 marks an object that is seen (uncovered pixels) and casts shadows but is not re-shadable.
    ``shading`` may replace the stored normal and tangent: f(hit [n,3]) -> (N [n,3], T [n,3])."""

    origin: tuple[float, float, float]
    e1: tuple[float, float, float]
    e2: tuple[float, float, float]
    surface_id: int
    uv0: tuple[float, float] = (0.0, 0.0)
    uv_span: tuple[float, float] = (1.0, 1.0)
    visible: bool = True
    casts_shadow: bool = True
    shading: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(np.asarray(self.e1, float), np.asarray(self.e2, float))
        return n / np.linalg.norm(n)


#: visibility override: f(light index, hit points world [n, 3], sample points world [K, 3]) -> bool
#: [n, K], or None to ray cast that light
VisibilityFn = Callable[[int, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Scene:
    camera: Camera
    resolution: tuple[int, int]
    rects: list[Rect]
    lights: list[Light]
    surfaces: list[Surface]
    ss_geometry: int = 1
    ss_uv: int = 1
    page_size: int = 4
    precision: dict[str, str] = field(default_factory=lambda: {"position": "float", "normal": "half",
                                                                "tangent": "half", "uv": "float"})
    visibility: VisibilityFn | None = None
    maps: dict[str, bytes] = field(default_factory=dict)


def look_at(eye: tuple[float, float, float], target: tuple[float, float, float], resolution: tuple[int, int],
            vfov_deg: float = 60.0, up: tuple[float, float, float] = (0.0, 1.0, 0.0)) -> Camera:
    """A camera at ``eye`` looking at ``target`` (USD: looks along local -Z, +Y up), square pixels."""
    eye_v = np.asarray(eye, float)
    fwd = np.asarray(target, float) - eye_v
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, np.asarray(up, float))
    right /= np.linalg.norm(right)
    upv = np.cross(right, fwd)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = right, upv, -fwd, eye_v
    W, H = resolution
    focal = 20.0
    va = 2 * focal * math.tan(math.radians(vfov_deg) / 2)
    return Camera(transform=M, focal_length=focal, horizontal_aperture=va * W / H, vertical_aperture=va)


def _frame_towards(emit: np.ndarray) -> np.ndarray:
    """Rotation whose local -Z is ``emit`` (unit), as a 3x3 (columns = local X, Y, Z in world)."""
    z = -emit / np.linalg.norm(emit)
    helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def disc_samples(n: int, radius: float, rng: np.random.Generator) -> np.ndarray:
    """n stratified points on a disc: a jittered grid in (r^2, phi), cells of equal area."""
    nr = max(1, int(round(math.sqrt(n / 4))))
    nphi = -(-n // nr)
    pts = []
    for k in range(n):
        a, b = k % nr, k // nr
        u = (a + rng.random()) / nr
        v = (b + rng.random()) / nphi
        r = radius * math.sqrt(u)
        pts.append((r * math.cos(2 * math.pi * v), r * math.sin(2 * math.pi * v)))
    return np.array(pts, dtype=np.float64)


def rect_samples(n: int, w: float, h: float, rng: np.random.Generator) -> np.ndarray:
    """n points on a w x h rectangle: a jittered nx x ny grid (cells used in order)."""
    nx = max(1, int(round(math.sqrt(n * w / h))))
    ny = -(-n // nx)
    pts = []
    for k in range(n):
        a, b = k % nx, k // nx
        pts.append(((a + rng.random()) / nx * w - w / 2, (b + rng.random()) / ny * h - h / 2))
    return np.array(pts, dtype=np.float64)


def _transform(center, emit, scale: float, spin_deg: float) -> np.ndarray:
    R = _frame_towards(np.asarray(emit, float))
    c, s = math.cos(math.radians(spin_deg)), math.sin(math.radians(spin_deg))
    spin = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    M = np.eye(4)
    M[:3, :3] = scale * (R @ spin)
    M[:3, 3] = center
    return M


def disc_light(name: str, index: int, center, emit, radius: float, samples: int, seed: int,
               intensity: float = 1.0, color=(1.0, 1.0, 1.0), exposure: float = 0.0, normalize: bool = False,
               scale: float = 1.0, spin_deg: float = 0.0, sample_points: np.ndarray | None = None) -> Light:
    """A DiskLight centred at ``center`` emitting along ``emit``; ``scale`` is a uniform transform
    scale (the world radius is radius * scale)."""
    pts = sample_points if sample_points is not None else disc_samples(samples, radius, np.random.default_rng(seed))
    return Light(name, "disk", _transform(center, emit, scale, spin_deg), pts, radius=radius, color=tuple(color),
                 intensity=intensity, exposure=exposure, normalize=normalize, index=index)


def rect_light(name: str, index: int, center, emit, width: float, height: float, samples: int, seed: int,
               intensity: float = 1.0, color=(1.0, 1.0, 1.0), exposure: float = 0.0, normalize: bool = False,
               scale: float = 1.0, spin_deg: float = 0.0, transform: np.ndarray | None = None,
               sample_points: np.ndarray | None = None) -> Light:
    """A RectLight centred at ``center`` emitting along ``emit`` (or with an explicit ``transform``)."""
    M = transform if transform is not None else _transform(center, emit, scale, spin_deg)
    pts = sample_points if sample_points is not None else rect_samples(samples, width, height, np.random.default_rng(seed))
    return Light(name, "rect", M, pts, width=width, height=height, color=tuple(color), intensity=intensity,
                 exposure=exposure, normalize=normalize, index=index)


def _rays(cam: Camera, resolution: tuple[int, int], s: int) -> np.ndarray:
    """World directions [H*s, W*s, 3] through subsample centres ((i+0.5)/s, (j+0.5)/s), row 0 = top."""
    W, H = resolution
    x = (np.arange(W * s) + 0.5) / s
    y = (np.arange(H * s) + 0.5) / s
    X, Y = np.meshgrid(x, y)
    half_w = cam.horizontal_aperture / 2 / cam.focal_length
    half_h = cam.vertical_aperture / 2 / cam.focal_length
    d = np.stack([(X / W * 2 - 1) * half_w, (1 - Y / H * 2) * half_h, -np.ones_like(X)], axis=-1)
    d = d @ cam.transform[:3, :3].T
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _intersect(o: np.ndarray, d: np.ndarray, r: Rect) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray parameter t and parallelogram coordinates (a, b) of o + t d (broadcast), t = inf on miss."""
    e1, e2, p0 = (np.asarray(v, float) for v in (r.e1, r.e2, r.origin))
    pv = np.cross(d, e2)
    det = pv @ e1
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tv = o - p0
        a = (tv * pv).sum(-1) * inv
        qv = np.cross(tv, e1)
        b = (qv * d).sum(-1) * inv
        t = (qv @ e2) * inv
    ok = np.isfinite(t) & (np.abs(det) > 1e-300) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
    return np.where(ok, t, np.inf), a, b


def _cast(scene: Scene, s: int) -> dict[str, np.ndarray]:
    c = scene.camera.transform[:3, 3]
    d = _rays(scene.camera, scene.resolution, s)
    shape = d.shape[:2]
    best = np.full(shape, np.inf)
    which = np.full(shape, -1)
    ab = np.zeros(shape + (2,))
    for k, r in enumerate(scene.rects):
        if not r.visible:
            continue
        t, a, b = _intersect(c, d, r)
        closer = (t > 0) & (t < best)
        best = np.where(closer, t, best)
        which = np.where(closer, k, which)
        ab = np.where(closer[..., None], np.stack([a, b], -1), ab)
    hit = which >= 0
    X = np.where(hit[..., None], c + np.where(hit, best, 0.0)[..., None] * d, 0.0)
    N = np.zeros(shape + (3,))
    T = np.zeros(shape + (3,))
    uv = np.zeros(shape + (2,))
    sid = np.zeros(shape, np.uint32)
    for k, r in enumerate(scene.rects):
        m = which == k
        if not m.any():
            continue
        e1 = np.asarray(r.e1, float)
        N[m] = r.normal
        T[m] = e1 / np.linalg.norm(e1)
        if r.shading is not None:
            N[m], T[m] = r.shading(X[m])
        uv[m] = np.stack([r.uv0[0] + ab[m][:, 0] * r.uv_span[0], r.uv0[1] + ab[m][:, 1] * r.uv_span[1]], -1)
        sid[m] = r.surface_id
    return {"X": X, "N": N, "T": T, "uv": uv, "sid": sid, "which": which}


def _sample_world(light: Light) -> np.ndarray:
    ab = light.samples
    local = np.concatenate([ab, np.zeros((len(ab), 1)), np.ones((len(ab), 1))], axis=1)
    return (local @ light.transform.T)[:, :3]


def _ray_cast_visibility(scene: Scene, X: np.ndarray, which: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """bool [n, K]: segment from X (offset off its own rect) to each sample unoccluded by the other
    shadow-casting rects."""
    vis = np.ones((len(X), len(ys)), dtype=bool)
    c = scene.camera.transform[:3, 3]
    for i, (x, k) in enumerate(zip(X, which)):
        gn = scene.rects[k].normal
        side = np.sign(np.dot(c - x, gn)) or 1.0
        o = x + SHADOW_OFFSET * side * gn
        seg = ys - o
        for kk, r in enumerate(scene.rects):
            if kk == k or not r.casts_shadow:
                continue
            t, _, _ = _intersect(o, seg, r)
            vis[i] &= ~((t > 0) & (t < 1))
    return vis


def build(scene: Scene) -> BundleData:
    """Ray cast the scene into a complete BundleData (no beauty, no base look)."""
    W, H = scene.resolution
    c = scene.camera.transform[:3, 3]
    geo = _cast(scene, scene.ss_geometry)
    uvb = geo if scene.ss_uv == scene.ss_geometry else _cast(scene, scene.ss_uv)
    covered = geo["sid"] != 0
    P = np.where(covered[..., None], geo["X"] - c, 0.0)
    N = np.where(covered[..., None], geo["N"], 0.0)
    T = np.where(covered[..., None], geo["T"], 0.0)
    pts = geo["X"][covered]
    which = geo["which"][covered]
    vis: list[LightVisibility] = []
    for li, light in enumerate(scene.lights):
        ys = _sample_world(light)
        v = scene.visibility(li, pts, ys) if scene.visibility is not None else None
        if v is None:
            v = _ray_cast_visibility(scene, pts, which, ys)
        bits = np.zeros(covered.shape + (light.num_samples,), dtype=bool)
        bits[covered] = v
        vis.append(build_light_visibility(bits, covered, scene.page_size))
    uv_cov = uvb["sid"] != 0
    return BundleData(
        camera=scene.camera, lights=scene.lights, surfaces=scene.surfaces, resolution=(W, H),
        ss_geometry=scene.ss_geometry, ss_uv=scene.ss_uv, page_size=scene.page_size,
        geometry=GeometryBuffer(P.astype(np.float32), N.astype(np.float32), T.astype(np.float32), geo["sid"]),
        uv=UVBuffer(np.where(uv_cov[..., None], uvb["uv"], 0.0).astype(np.float32), uvb["sid"]),
        visibility=vis, precision=dict(scene.precision), maps=dict(scene.maps),
    )


def translate_scene(scene: Scene, offset: tuple[float, float, float]) -> Scene:
    """The same scene moved by ``offset`` (camera, rects and lights), e.g. far from the origin."""
    off = np.asarray(offset, float)
    cam = Camera(scene.camera.transform.copy(), scene.camera.focal_length, scene.camera.horizontal_aperture,
                 scene.camera.vertical_aperture, scene.camera.clipping_range)
    cam.transform[:3, 3] += off
    rects = []
    for r in scene.rects:
        shading = r.shading
        if shading is not None:
            shading = (lambda f: (lambda X: f(X - off)))(shading)
        rects.append(Rect(tuple(np.asarray(r.origin) + off), r.e1, r.e2, r.surface_id, r.uv0, r.uv_span, r.visible,
                          r.casts_shadow, shading))
    lights = []
    for l in scene.lights:
        M = l.transform.copy()
        M[:3, 3] += off
        lights.append(Light(l.name, l.shape, M, l.samples.copy(), l.radius, l.width, l.height, l.color, l.intensity,
                            l.exposure, l.normalize, l.index))
    vis = scene.visibility
    if vis is not None:
        vis = (lambda f: (lambda li, X, Y: f(li, X - off, Y - off)))(vis)
    return Scene(cam, scene.resolution, rects, lights, scene.surfaces, scene.ss_geometry, scene.ss_uv,
                 scene.page_size, dict(scene.precision), vis, dict(scene.maps))
