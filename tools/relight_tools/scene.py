"""Reading a Mitsuba 3 XML scene into what a bundle needs: camera, lights, re-shadable surfaces.

The scene is loaded with ``optimize=False`` (Mitsuba otherwise merges shapes that share a BSDF and
drops their ids). Problems the user can fix raise :class:`SceneError` (a ValueError) naming the file,
the XML element (with its line) and what to change.

Light mapping (Mitsuba → UsdLux, exact):

* Every ``area`` emitter sits on a ``disk`` (unit disk in local XY) or ``rectangle`` ([-1, 1]² in
  local XY) shape and emits from the side of the shape's normal, i.e. ``to_world``'s image of local
  +Z as a *normal* (inverse transpose), negated by ``flip_normals``. UsdLux emits towards local -Z,
  so the light's USD frame is X' = the shape's local X axis, Z' = -(emitting normal),
  Y' = Z' x X' (right-handed; a 180° turn about X for the usual right-handed ``to_world``). The
  scale is moved into the light's size: DiskLight radius = |to_world X|, RectLight
  width = 2 |to_world X|, height = 2 |to_world Y|; the USD transform is rigid.
* Radiance: Mitsuba's ``radiance`` (RGB, a constant) becomes ``inputs:color`` as is, with
  intensity 1, exposure 0, normalize false, so the bundle's L_e = color (bundle.md §6.3) equals
  Mitsuba's radiance bit for bit. Both are one-sided.

Camera: Mitsuba's ``perspective`` sensor looks along its local +Z with +Y up and local +X to the
left; USD looks along -Z with +X right, so the USD camera-to-world matrix is ``to_world`` times
diag(-1, 1, -1). Its lens is a 36 mm horizontal aperture with the focal length giving Mitsuba's
horizontal field of view; the vertical aperture follows the film's aspect ratio.
"""

from __future__ import annotations

import math
import os
import re
import xml.parsers.expat
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from relight.model import Camera, Light

from .bsdf import RelightMaterial

__all__ = [
    "SceneError",
    "SceneCamera",
    "SceneLight",
    "SceneSurface",
    "SceneInfo",
    "load_scene",
    "prim_name",
    "usd_light_frame",
    "usd_camera_transform",
    "registry_id",
    "INSIDE_TEST_RAYS",
    "INSIDE_FRACTION",
]

#: Rays cast from a light's centre over its emitting hemisphere to find lights inside geometry.
INSIDE_TEST_RAYS = 256
#: A light is "inside geometry" when at least this fraction of those rays hit the back face of a
#: shape (they start inside a closed object) or are blocked within 1e-3 of the light's size (the light
#: is buried in or pressed against a surface). 0.9 leaves room for gaps, e.g. a lamp in an open niche.
INSIDE_FRACTION = 0.9
#: Relative tolerance on the orthogonality of to_world's columns (float32 XML matrices round at ~1e-7).
_ORTHO_TOL = 1e-4
_AREA_EMITTER = "AreaLight"
_SHAPE_KINDS = {"Disk": "disk", "Rectangle": "rect"}


class SceneError(ValueError):
    """A scene file problem the user can fix: names the file, the element and the fix."""

    def __init__(self, path: str, element: str | None, problem: str, fix: str | None = None) -> None:
        self.path = path
        self.element = element
        self.problem = problem
        msg = f"{path}: " + (f"{element}: " if element else "") + problem
        if fix:
            msg += f" ({fix})"
        super().__init__(msg)


@dataclass
class SceneCamera:
    """The scene's perspective sensor. ``to_world``: Mitsuba's float64 4x4 (column vectors)."""

    to_world: np.ndarray
    x_fov_deg: float
    near_clip: float
    far_clip: float
    width: int
    height: int

    @property
    def position(self) -> np.ndarray:
        return self.to_world[:3, 3].copy()

    def to_relight(self) -> Camera:
        h_ap = 36.0
        focal = 0.5 * h_ap / math.tan(math.radians(self.x_fov_deg) / 2.0)
        return Camera(
            transform=usd_camera_transform(self.to_world),
            focal_length=focal,
            horizontal_aperture=h_ap,
            vertical_aperture=h_ap * self.height / self.width,
            clipping_range=(self.near_clip, self.far_clip),
        )


@dataclass
class SceneLight:
    """One area emitter as a bundle light (samples filled in by the bake)."""

    shape_id: str
    name: str
    kind: str  # "disk" | "rect"
    transform: np.ndarray  # USD local-to-world, rigid, float64 4x4 column vectors
    radius: float
    width: float
    height: float
    radiance: tuple[float, float, float]
    shape: Any = None  # the mi.Shape

    @property
    def emit_normal(self) -> np.ndarray:
        return -self.transform[:3, 2]

    @property
    def size(self) -> float:
        return self.radius if self.kind == "disk" else max(self.width, self.height) / 2

    def to_relight(self, samples: np.ndarray, index: int) -> Light:
        return Light(
            name=self.name, shape=self.kind, transform=self.transform.copy(), samples=np.asarray(samples, np.float64),
            radius=self.radius, width=self.width, height=self.height, color=self.radiance,
            intensity=1.0, exposure=0.0, normalize=False, index=index,
        )


@dataclass
class SceneSurface:
    shape_id: str
    name: str
    surface_id: int
    material: RelightMaterial
    shape: Any = None
    registry_id: int = 0


@dataclass
class SceneInfo:
    path: str
    scene: Any  # mi.Scene
    camera: SceneCamera
    lights: list[SceneLight]
    surfaces: list[SceneSurface]
    elements: dict[str, tuple[str, str, int]] = field(default_factory=dict)  # id -> (tag, type, line)

    def element(self, shape_id: str) -> str:
        tag, typ, line = self.elements.get(shape_id, ("shape", "?", 0))
        return f'<{tag} type="{typ}" id="{shape_id}"> (line {line})' if line else f'<shape id="{shape_id}">'


# ------------------------------------------------------------------------------------------------
# Helpers


def prim_name(shape_id: str, fallback: str) -> str:
    """A USD prim name for a Mitsuba id: [A-Za-z0-9_], not starting with a digit."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", shape_id or "") or fallback
    return "_" + name if name[0].isdigit() else name


def registry_id(mi: ModuleType, shape: Any, scene: Any) -> int:
    """The id the ``aov`` integrator's ``shape_index`` reports for a shape (0 = no hit).

    JIT variants report the shape's registry id, ``reinterpret_array(UInt32, ShapePtr(shape))``,
    not its position in ``scene.shapes()``; the scalar variant reports that position + 1 (checked
    against per-pixel ``ray_intersect`` on the demo scenes)."""
    if mi.variant().startswith("scalar"):
        return 1 + next(i for i, s in enumerate(scene.shapes()) if s.id() == shape.id())
    import drjit as dr

    v = dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shape))
    return int(np.asarray(v).ravel()[0])


def usd_camera_transform(to_world: np.ndarray) -> np.ndarray:
    """Mitsuba camera to_world (looks along +Z, X left) → USD camera-to-world (looks along -Z, X right)."""
    return np.asarray(to_world, np.float64) @ np.diag([-1.0, 1.0, -1.0, 1.0])


def usd_light_frame(to_world: np.ndarray, flipped: bool, kind: str, where: str, path: str) -> tuple[np.ndarray, float, float, float]:
    """Split a Mitsuba disk/rectangle ``to_world`` into the rigid USD light transform and the size.

    Returns (transform 4x4, radius, width, height). Raises SceneError for shear, elliptical disks,
    degenerate or non-finite transforms."""
    m = np.asarray(to_world, np.float64)
    if not np.isfinite(m).all():
        raise SceneError(path, where, "the light's to_world is not finite")
    c0, c1 = m[:3, 0], m[:3, 1]
    sx, sy = float(np.linalg.norm(c0)), float(np.linalg.norm(c1))
    if sx <= 0 or sy <= 0:
        raise SceneError(path, where, "the light's to_world collapses it to a line or point")
    if abs(np.dot(c0, c1)) > _ORTHO_TOL * sx * sy:
        raise SceneError(path, where, "the light's to_world shears it (local X and Y images are not orthogonal)",
                         "UsdLux lights are rigid disks and rectangles; use rotate/scale/translate only")
    m3 = m[:3, :3]
    if abs(np.linalg.det(m3)) > 1e-30 * max(sx, sy) ** 3:
        n = np.linalg.inv(m3).T @ np.array([0.0, 0.0, 1.0])  # Mitsuba transforms normals by M^-T
    else:
        n = np.cross(c0, c1)
    n = n / np.linalg.norm(n)
    if flipped:
        n = -n
    x = c0 / sx
    if abs(np.dot(x, n)) > _ORTHO_TOL:
        raise SceneError(path, where, "the light's normal is not perpendicular to its plane (sheared to_world)")
    z = -n
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, m[:3, 3]
    if kind == "disk":
        if abs(sx - sy) > _ORTHO_TOL * max(sx, sy):
            raise SceneError(path, where, f"the disk light is elliptical (scales {sx:.6g} and {sy:.6g})",
                             "UsdLux DiskLight is circular: scale X and Y equally")
        return t, sx, 1.0, 1.0
    return t, 0.5, 2.0 * sx, 2.0 * sy


def _scan_xml(path: str) -> dict[str, tuple[str, str, int]]:
    """id -> (tag, type, line) of every element with an id in the scene's main file."""
    out: dict[str, tuple[str, str, int]] = {}
    p = xml.parsers.expat.ParserCreate()

    def start(name: str, attrs: dict[str, str]) -> None:
        if "id" in attrs:
            out.setdefault(attrs["id"], (name, attrs.get("type", ""), p.CurrentLineNumber))

    p.StartElementHandler = start
    try:
        with open(path, "rb") as f:
            p.ParseFile(f)
    except FileNotFoundError:
        raise SceneError(path, None, "scene file not found") from None
    except xml.parsers.expat.ExpatError as e:
        raise SceneError(path, f"line {e.lineno}", f"not well-formed XML: {xml.parsers.expat.ErrorString(e.code)}") from None
    return out


def _matrix(mi: ModuleType, t: Any) -> np.ndarray:
    return np.array(t.matrix, dtype=np.float64).reshape(4, 4)


def _radiance(mi: ModuleType, emitter: Any, where: str, path: str) -> tuple[float, float, float]:
    params = mi.traverse(emitter)
    keys = [k for k in params.keys() if k.startswith("radiance")]
    if keys != ["radiance.value"]:
        raise SceneError(path, where, f"the area emitter's radiance is not a constant (parameters {keys})",
                         "use <rgb name=\"radiance\" value=\"r, g, b\"/>: bundle lights have uniform radiance")
    v = np.asarray(params["radiance.value"], dtype=np.float64).ravel()
    rgb = (float(v[0]),) * 3 if v.size == 1 else tuple(float(x) for x in v[:3])
    if not all(math.isfinite(c) and c >= 0 for c in rgb):
        raise SceneError(path, where, f"radiance {rgb} must be finite and >= 0")
    return rgb  # type: ignore[return-value]


def _material_of(mi: ModuleType, shape: Any, where: str, path: str) -> RelightMaterial | None:
    """The relight material a shape's BSDF stands for, or None when it cannot be expressed."""
    b = shape.bsdf()
    if b is None:
        return RelightMaterial(base_color=(0.5, 0.5, 0.5))
    if type(b).__name__ == "RelightBSDF" and hasattr(b, "rho"):
        return RelightMaterial(
            base_color=b.rho, reflectivity=b.r, r0=b.r0, shininess=b.s,
            normal_map=b.map_path if b.texture is not None and not b.map_is_height else None,
            height_map=b.map_path if b.texture is not None and b.map_is_height else None,
            height_scale=b.height_scale, uv_scale=b.uv_scale, uv_rotation_deg=math.degrees(b.uv_rot),
            uv_offset=b.uv_offset, energy_compensation=bool(getattr(b, "energy_compensation", False)),
        )
    if b.class_name() == "SmoothDiffuse":
        params = mi.traverse(b)
        if list(params.keys()) == ["reflectance.value"]:
            v = np.asarray(params["reflectance.value"], dtype=np.float64).ravel()
            rgb = (float(v[0]),) * 3 if v.size == 1 else tuple(float(x) for x in v[:3])
            return RelightMaterial(base_color=rgb, reflectivity=0.0, r0=0.04, shininess=0.0)
    return None


# ------------------------------------------------------------------------------------------------


def load_scene(
    path: str | os.PathLike,
    surfaces: list[str],
    materials: dict[str, dict] | None = None,
    look_dir: str | None = None,
    check_inside: bool = True,
) -> SceneInfo:
    """Load a Mitsuba XML scene and describe it for a bake or a reference render.

    Args:
        path: the scene XML.
        surfaces: shape ids of the re-shadable surfaces (bundle surface ids 1.. in this order).
        materials: optional look-style overrides per *prim name* (``baseColor``, ``reflectivity``,
            ``r0``, ``shininess``, ``normalMap``, ``heightMap``, ``heightScale``, ``uvTransform``);
            map paths relative to ``look_dir``.
        check_inside: run the light-inside-geometry test.

    Every re-shadable shape's BSDF is replaced (``shape.set_bsdf``) by a ``relight`` BSDF of its
    effective material, so renders of the returned scene use the spec's shading model there.
    """
    from .mitsuba_env import mitsuba

    mi = mitsuba()
    path = os.path.abspath(os.fspath(path))
    elements = _scan_xml(path)
    try:
        scene = mi.load_file(path, optimize=False)
    except Exception as e:  # Mitsuba reports parse/plugin errors as RuntimeError with the location
        raise SceneError(path, None, f"Mitsuba cannot load the scene: {e}") from None
    info = SceneInfo(path=path, scene=scene, camera=_camera(mi, scene, path), lights=[], surfaces=[],
                     elements=elements)

    shapes = {s.id(): s for s in scene.shapes()}
    # lights
    for e in scene.emitters():
        if e.class_name() != _AREA_EMITTER:
            raise SceneError(path, f'<emitter id="{e.id()}"> ({e.class_name()})',
                             "unsupported emitter type: bundles hold only area lights on disk and rectangle shapes",
                             "remove it or replace it by an area emitter on a disk or rectangle")
    used: set[str] = set()
    for s in scene.shapes():
        if not s.is_emitter():
            continue
        where = info.element(s.id())
        kind = _SHAPE_KINDS.get(s.class_name())
        if kind is None:
            raise SceneError(path, where, f"unsupported emitter shape {s.class_name()!r}: area lights must sit on a "
                             "'disk' or 'rectangle' shape (UsdLux DiskLight / RectLight)")
        params = mi.traverse(s)
        if "to_world" not in params.keys():
            raise SceneError(path, where, "the light shape exposes no to_world transform")
        tw = _matrix(mi, params["to_world"])
        t, r, w, h = usd_light_frame(tw, s.has_flipped_normals(), kind, where, path)
        name = prim_name(s.id(), f"Light{len(info.lights)}")
        while name in used:
            name += "_"
        used.add(name)
        info.lights.append(SceneLight(s.id(), name, kind, t, r, w, h, _radiance(mi, s.emitter(), where, path), s))
    if not info.lights:
        raise SceneError(path, "<scene>", "the scene has no area emitter: a bundle needs at least one light",
                         "add <emitter type=\"area\"> to a disk or rectangle shape")

    # surfaces
    if not surfaces:
        raise SceneError(path, None, "no re-shadable surface given", "pass --surfaces ID[,ID...] (shape ids)")
    materials = dict(materials or {})
    names_used: set[str] = set()
    for k, sid in enumerate(surfaces, start=1):
        s = shapes.get(sid)
        if s is None:
            known = sorted(i for i in shapes if i)
            raise SceneError(path, f'surface id "{sid}"', "no shape with this id in the scene",
                             f"known shape ids: {', '.join(known)}")
        where = info.element(sid)
        if s.is_emitter():
            raise SceneError(path, where, "a light cannot be a re-shadable surface")
        name = prim_name(sid, f"Surface{k}")
        if name in names_used:
            raise SceneError(path, where, f"surface name {name!r} (from id {sid!r}) is used twice")
        names_used.add(name)
        base = _material_of(mi, s, where, path)
        over = materials.pop(name, None)
        mat = _effective_material(base, over, where, path, look_dir)
        info.surfaces.append(SceneSurface(sid, name, k, mat, s, registry_id(mi, s, scene)))
    if materials:
        raise SceneError(path, None, f"the look names surfaces that are not re-shadable here: {sorted(materials)}",
                         "add their ids to --surfaces or remove them from the look")
    for srf in info.surfaces:
        srf.shape.set_bsdf(mi.load_dict(srf.material.to_dict(mi)))
    if check_inside:
        for light in info.lights:
            _check_light_free(mi, info, light)
    return info


def _camera(mi: ModuleType, scene: Any, path: str) -> SceneCamera:
    sensors = scene.sensors()
    if not sensors:
        raise SceneError(path, "<scene>", "the scene has no sensor", "add a <sensor type=\"perspective\">")
    sen = sensors[0]
    if sen.class_name() != "PerspectiveCamera":
        raise SceneError(path, f"<sensor> ({sen.class_name()})", "only the 'perspective' sensor is supported")
    p = mi.traverse(sen)
    for k in ("principal_point_offset_x", "principal_point_offset_y"):
        if abs(float(np.asarray(p[k]).ravel()[0])) > 0:
            raise SceneError(path, "<sensor>", f"{k} is not 0: off-centre projections are not supported")
    tw = _matrix(mi, p["to_world"])
    r = tw[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) <= 0:
        raise SceneError(path, "<sensor>", "the sensor's to_world must be a rotation plus translation (no scale or mirror)")
    film = sen.film()
    size = [int(v) for v in np.asarray(film.size()).ravel()]
    crop = [int(v) for v in np.asarray(film.crop_size()).ravel()]
    off = [int(v) for v in np.asarray(film.crop_offset()).ravel()]
    if crop != size or any(off):
        raise SceneError(path, "<film>", "the film has a crop window; remove it (bundles cover the whole film)")
    return SceneCamera(tw, float(np.asarray(p["x_fov"]).ravel()[0]), float(np.asarray(p["near_clip"]).ravel()[0]),
                       float(np.asarray(p["far_clip"]).ravel()[0]), size[0], size[1])


def _effective_material(base: RelightMaterial | None, over: dict | None, where: str, path: str,
                        look_dir: str | None) -> RelightMaterial:
    fields = ("baseColor", "reflectivity", "r0", "shininess")
    if base is None:
        if over is None or any(f not in over for f in fields):
            raise SceneError(path, where, "its BSDF cannot be expressed in the relight model (only 'relight' and "
                             "constant 'diffuse' are converted)",
                             "give the surface a <bsdf type=\"relight\"> or name all of baseColor, reflectivity, "
                             "r0 and shininess for it in --base-look")
        base = RelightMaterial()
    if not over:
        return base

    def mpath(p: str | None) -> str | None:
        if p is None:
            return None
        return os.path.normpath(os.path.join(look_dir or os.path.dirname(path), p))

    nm, hm = base.normal_map, base.height_map
    if "normalMap" in over or "heightMap" in over:
        nm = mpath(over.get("normalMap")) if "normalMap" in over else nm
        hm = mpath(over.get("heightMap")) if "heightMap" in over else hm
    if nm and hm:
        raise SceneError(path, where, "the effective material binds both a normal map and a height map (RB-LOOK-004)")
    uvt = over.get("uvTransform")
    return RelightMaterial(
        base_color=tuple(float(c) for c in over.get("baseColor", base.base_color)),  # type: ignore[arg-type]
        reflectivity=float(over.get("reflectivity", base.reflectivity)),
        r0=float(over.get("r0", base.r0)),
        shininess=float(over.get("shininess", base.shininess)),
        normal_map=nm, height_map=hm,
        height_scale=float(over.get("heightScale", base.height_scale)),
        uv_scale=tuple(uvt.get("scale", (1.0, 1.0))) if uvt is not None else base.uv_scale,  # type: ignore[arg-type]
        uv_rotation_deg=float(uvt.get("rotationDeg", 0.0)) if uvt is not None else base.uv_rotation_deg,
        uv_offset=tuple(uvt.get("offset", (0.0, 0.0))) if uvt is not None else base.uv_offset,  # type: ignore[arg-type]
        energy_compensation=bool(over.get("energyCompensation", base.energy_compensation)),
    )


def _check_light_free(mi: ModuleType, info: SceneInfo, light: SceneLight) -> None:
    """Refuse a light whose emitting side is enclosed by or pressed against geometry."""
    n = light.emit_normal
    x, y = light.transform[:3, 0], light.transform[:3, 1]
    k = INSIDE_TEST_RAYS
    # a fixed cosine-weighted spiral over the emitting hemisphere (deterministic)
    i = np.arange(k) + 0.5
    r = np.sqrt(i / k)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    d = (r * np.cos(phi))[:, None] * x + (r * np.sin(phi))[:, None] * y + np.sqrt(1 - r * r)[:, None] * n
    start = light.transform[:3, 3] + n * 1e-4 * light.size
    if mi.variant().startswith("scalar"):
        hits = [info.scene.ray_intersect(mi.Ray3f(mi.Point3f(*start), mi.Vector3f(*dd))) for dd in d]
        valid = np.array([bool(h.is_valid()) for h in hits])
        t = np.array([float(h.t) for h in hits])
        ng = np.array([[float(h.n[j]) for j in range(3)] for h in hits])
        shapes = [h.shape for h in hits]
    else:
        o = np.broadcast_to(start, d.shape)
        ray = mi.Ray3f(mi.Point3f(*[o[:, j].astype(np.float32) for j in range(3)]),
                       mi.Vector3f(*[d[:, j].astype(np.float32) for j in range(3)]))
        si = info.scene.ray_intersect(ray)
        valid = np.asarray(si.is_valid(), dtype=bool).ravel()
        t = np.asarray(si.t, dtype=np.float64).ravel()
        ng = np.stack([np.asarray(si.n[j], dtype=np.float64).ravel() for j in range(3)], 1)
        shapes = list(si.shape) if hasattr(si.shape, "__iter__") else [si.shape]
    back = valid & ((ng * d).sum(1) > 0)
    close = valid & (t < 1e-3 * light.size)
    frac = max(back.mean(), close.mean())
    if frac >= INSIDE_FRACTION:
        ids = [sh.id() for ok, sh in zip(valid, shapes) if ok and sh is not None]
        worst = max(set(ids), key=ids.count) if ids else "?"
        how = "inside" if back.mean() >= close.mean() else "pressed against"
        raise SceneError(info.path, info.element(light.shape_id),
                         f"the light is {how} geometry ({frac:.0%} of rays from its emitting side are blocked "
                         f"at once, mostly by shape {worst!r}); it would light nothing",
                         "move the light out of the object or turn it to face the room")
