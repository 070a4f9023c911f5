"""Looks: what a configurator changes at run time (spec/look.md, spec/look.schema.json).

``load_look`` parses and checks a look against the schema and against a bundle's manifest and
returns a fully resolved :class:`ResolvedLook` (every surface has a complete material; map bytes
located). Map paths are relative to the look file's folder; a base look embedded in the manifest
resolves them against the bundle root and may not leave it.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from importlib import resources

import jsonschema

from .errors import Finding, Location, RelightError, finding
from .manifest import asset_path_problem
from .model import Manifest, Material

__all__ = ["SurfaceLook", "LightLook", "ResolvedLook", "load_look", "resolve_look", "look_schema", "check_look"]


def look_schema() -> dict:
    return json.loads(resources.files("relight").joinpath("schemas/look.schema.json").read_text())


@dataclass
class SurfaceLook:
    material: Material
    normal_map: str | None = None  # a path (absolute for user looks, bundle-relative for bundle maps)
    height_map: str | None = None
    height_scale: float = 1.0
    in_bundle: bool = False  # whether map paths are inside the bundle
    uv_scale: tuple[float, float] = (1.0, 1.0)
    uv_rotation_deg: float = 0.0
    uv_offset: tuple[float, float] = (0.0, 0.0)


@dataclass
class LightLook:
    color_multiplier: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity_multiplier: float = 1.0


@dataclass
class ResolvedLook:
    surfaces: dict[str, SurfaceLook] = field(default_factory=dict)
    lights: dict[str, LightLook] = field(default_factory=dict)


def _non_finite(doc: object, ptr: str = "") -> str | None:
    """JSON pointer of the first NaN/Infinity number (Python's json accepts them; JSON does not)."""
    if isinstance(doc, float) and not math.isfinite(doc):
        return ptr or "/"
    if isinstance(doc, dict):
        items = doc.items()
    elif isinstance(doc, list):
        items = enumerate(doc)
    else:
        return None
    for k, v in items:
        hit = _non_finite(v, f"{ptr}/{k}")
        if hit:
            return hit
    return None


def check_look(doc: object, man: Manifest, where: str) -> list[Finding]:
    """All schema and name problems of a look document (RB-LOOK-001, -002, -004)."""
    out: list[Finding] = []
    bad = _non_finite(doc)
    if bad:
        out.append(finding("RB-LOOK-001", Location(file=where, pointer=bad), pointer=bad,
                           detail="NaN and Infinity are not JSON numbers"))
    validator = jsonschema.Draft202012Validator(look_schema())
    for e in sorted(validator.iter_errors(doc), key=lambda e: list(e.absolute_path)):
        ptr = "/" + "/".join(str(p) for p in e.absolute_path)
        out.append(finding("RB-LOOK-001", Location(file=where, pointer=ptr), pointer=ptr, detail=e.message))
    if out or not isinstance(doc, dict):
        return out
    for name, s in (doc.get("surfaces") or {}).items():
        if man.surface_by_name(name) is None:
            out.append(finding("RB-LOOK-002", Location(file=where, pointer=f"/surfaces/{name}"), kind="surface",
                               name=name, known=[x.name for x in man.surfaces]))
        if s.get("normalMap") and s.get("heightMap"):
            out.append(finding("RB-LOOK-004", Location(file=where, pointer=f"/surfaces/{name}"), name=name))
    for name in (doc.get("lights") or {}):
        if man.light_by_name(name) is None:
            out.append(finding("RB-LOOK-002", Location(file=where, pointer=f"/lights/{name}"), kind="light",
                               name=name, known=[x.name for x in man.lights]))
    return out


def resolve_look(doc: dict | None, man: Manifest, base_dir: str | None, where: str) -> ResolvedLook:
    """Resolve a checked look against the bundle's defaults. ``base_dir`` is the look file's folder,
    or None for a look whose paths are bundle-relative (the embedded base look)."""
    doc = doc or {}
    errs = check_look(doc, man, where)
    if errs:
        raise RelightError.from_finding(errs[0])
    out = ResolvedLook()
    surf_doc = doc.get("surfaces") or {}
    for s in man.surfaces:
        d = surf_doc.get(s.name, {})
        m = s.material
        mat = Material(
            base_color=tuple(d.get("baseColor", m.base_color)),
            reflectivity=float(d.get("reflectivity", m.reflectivity)),
            r0=float(d.get("r0", m.r0)),
            shininess=float(d.get("shininess", m.shininess)),
        )
        sl = SurfaceLook(mat, s.normal_map, s.height_map, s.height_scale, in_bundle=True)
        # Field by field (spec/look.md §5): a member the look sets replaces the default binding,
        # null removes it, an absent member keeps it.
        bindings = {"normalMap": (s.normal_map, True), "heightMap": (s.height_map, True)}
        for key in ("normalMap", "heightMap"):
            if key not in d:
                continue
            p = d[key]
            if p is None:
                bindings[key] = (None, True)
            elif base_dir is None:
                if asset_path_problem(p):
                    raise RelightError("RB-PKG-003", Location(file=where, pointer=f"/surfaces/{s.name}/{key}"), path=p)
                bindings[key] = (p, True)
            else:
                bindings[key] = (os.path.normpath(os.path.join(base_dir, p)), False)
        (nm, nm_in), (hm, hm_in) = bindings["normalMap"], bindings["heightMap"]
        sl.normal_map, sl.height_map = nm, hm
        sl.in_bundle = nm_in if nm else hm_in
        if sl.normal_map and sl.height_map:  # checked on the merged binding (spec/look.md)
            raise RelightError("RB-LOOK-004", Location(file=where, pointer=f"/surfaces/{s.name}"), name=s.name)
        sl.height_scale = float(d.get("heightScale", sl.height_scale))
        uvt = d.get("uvTransform") or {}
        sl.uv_scale = tuple(uvt.get("scale", (1.0, 1.0)))
        sl.uv_rotation_deg = float(uvt.get("rotationDeg", 0.0))
        sl.uv_offset = tuple(uvt.get("offset", (0.0, 0.0)))
        out.surfaces[s.name] = sl
    light_doc = doc.get("lights") or {}
    for l in man.lights:
        d = light_doc.get(l.name, {})
        out.lights[l.name] = LightLook(tuple(d.get("colorMultiplier", (1.0, 1.0, 1.0))),
                                       float(d.get("intensityMultiplier", 1.0)))
    return out


def load_look(path: str | os.PathLike, man: Manifest) -> ResolvedLook:
    """Read a look JSON file and resolve it against a bundle's manifest; raises RelightError."""
    p = str(path)
    try:
        with open(p, encoding="utf-8") as f:
            doc = json.load(f)
    except FileNotFoundError:
        raise RelightError("RB-LOOK-001", Location(file=p), pointer="/", detail="file not found")
    except (ValueError, UnicodeDecodeError) as e:
        raise RelightError("RB-LOOK-001", Location(file=p), pointer="/", detail=f"not JSON: {e}")
    return resolve_look(doc, man, os.path.dirname(os.path.abspath(p)), p)
