"""Looks: what a configurator changes at run time (spec/look.md, spec/look.schema.json).

``load_look`` parses and checks a look against the schema and against a bundle's manifest and
returns a fully resolved :class:`ResolvedLook` (every surface has a complete material; map bytes
located). Map paths are relative to the look file's folder; a base look embedded in the manifest
resolves them against the bundle root and may not leave it, through the manifest's ``baseLookMaps``
when the bundle has it (spec 1.1: each map path string is a key naming the file).
"""

from __future__ import annotations

import functools
import json
import os
import re
from dataclasses import dataclass, field
from importlib import resources

import jsonschema

from .errors import Finding, Location, RelightError, finding
from .jsontext import LookTextError, document_problem, parse_look_text
from .limits import MAX_LOOK_BYTES, MAX_MAP_FILE_BYTES, FileTooLarge, NotRegularFile, read_regular_file
from .manifest import asset_path_problem
from .model import Manifest, Material

__all__ = ["SurfaceLook", "LightLook", "ResolvedLook", "load_look", "resolve_look", "look_schema", "check_look",
           "read_map_file"]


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


@functools.lru_cache(maxsize=64)
def _ecma_regex(pattern: str) -> re.Pattern:
    r"""A JSON Schema ``pattern`` (ECMA-262, look.md §1) as a Python regex: outside character
    classes an unescaped ``$`` matches only at the very end (Python's ``$`` also matches before a
    final newline, so "1.0\n" would pass), and ``\d``, ``\w`` are ASCII (re.ASCII)."""
    out, i, in_class = [], 0, False
    while i < len(pattern):
        c = pattern[i]
        if c == "\\" and i + 1 < len(pattern):
            out.append(pattern[i:i + 2])
            i += 2
            continue
        if in_class:
            in_class = c != "]"
        elif c == "[":
            in_class = True
        elif c == "$":
            c = r"\Z"
        out.append(c)
        i += 1
    return re.compile("".join(out), re.ASCII)


def _ecma_pattern(validator, pattern, instance, schema):
    if validator.is_type(instance, "string") and not _ecma_regex(pattern).search(instance):
        yield jsonschema.ValidationError(f"{instance!r} does not match {pattern!r}")


#: Draft 2020-12 with ECMA-262 ``pattern`` semantics (the schema's dialect, look.md §1).
_LookValidator = jsonschema.validators.extend(jsonschema.Draft202012Validator, {"pattern": _ecma_pattern})


def check_look(doc: object, man: Manifest, where: str) -> list[Finding]:
    """All schema and name problems of a look document (RB-LOOK-001, -002, -004; depth and
    numbers of look.md §1, RB-LOOK-005 / RB-LOOK-001). A document too deep or with a number outside
    float64 is reported alone: the schema check would recurse into it or convert the number."""
    out: list[Finding] = []
    bad = document_problem(doc)
    if bad is not None:
        return [finding(bad.code, Location(file=where, pointer=bad.pointer), pointer=bad.pointer, detail=bad.detail)]
    validator = _LookValidator(look_schema())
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
    or None for the embedded base look: its map path strings name bundle files through
    ``man.base_look_file`` (the ``baseLookMaps`` entry, or the string itself in a 1.0 bundle)."""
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
            energy_compensation=bool(d.get("energyCompensation", m.energy_compensation)),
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
                ptr = f"/surfaces/{s.name}/{key}"
                if asset_path_problem(p):
                    raise RelightError("RB-PKG-003", Location(file=where, pointer=ptr), path=p)
                rel = man.base_look_file(p)
                if rel is None:
                    raise RelightError("RB-PKG-007", Location(file=where, pointer=ptr),
                                       detail=f"no entry for the base look's map path {p!r}")
                bindings[key] = (rel, True)
            elif "\0" in p:  # no file system takes it (look.md §3)
                raise RelightError("RB-LOOK-003", Location(file=where, pointer=f"/surfaces/{s.name}/{key}"),
                                   path=p.replace("\0", "\\0"), detail="the path contains a NUL byte")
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
    shown = p.replace("\0", "\\0")  # a NUL byte, shown escaped (the read refuses it)
    try:
        doc = parse_look_text(read_regular_file(p, MAX_LOOK_BYTES))
    except FileNotFoundError:
        raise RelightError("RB-LOOK-001", Location(file=shown), pointer="/", detail="file not found")
    except FileTooLarge as e:  # look.md §1: refused before it is read
        raise RelightError("RB-LOOK-005", Location(file=shown), pointer="/", detail=f"the file is {e.strerror}")
    except NotRegularFile:
        raise RelightError("RB-LOOK-001", Location(file=shown), pointer="/", detail="not a regular file (a device, FIFO, socket or folder)")
    except OSError as e:  # a folder, no permission, an I/O error, a NUL byte in the path
        raise RelightError("RB-LOOK-001", Location(file=shown), pointer="/", detail=f"cannot be read ({e.strerror or e})")
    except LookTextError as e:
        raise RelightError(e.code, Location(file=shown, pointer=e.pointer), pointer=e.pointer, detail=e.detail)
    return resolve_look(doc, man, os.path.dirname(os.path.abspath(p)), p)


def read_map_file(bundle, path: str, in_bundle: bool, where: Location) -> bytes:
    """The bytes of a map a Look binds, read within the limits of bundle.md §12: a map of the
    bundle through ``bundle.read_file`` (missing: RB-PKG-002), any other through
    :func:`relight.limits.read_regular_file` (missing, not a regular file or unreadable:
    RB-LOOK-003); a file over MAX_MAP_FILE_BYTES is RB-MEM-001 before it is read."""
    try:
        if in_bundle:
            src = getattr(bundle, "source", None)  # an in-memory bundle has no files to measure
            if src is not None and src.exists(path) and src.size(path) > MAX_MAP_FILE_BYTES:
                raise FileTooLarge(path, src.size(path), MAX_MAP_FILE_BYTES)
            return bundle.read_file(path)
        return read_regular_file(path, MAX_MAP_FILE_BYTES)
    except (FileNotFoundError, KeyError):
        if in_bundle:  # a referenced file of the bundle (bundle.md §3, look.md §8)
            raise RelightError("RB-PKG-002", Location(file=path), path=path) from None
        raise RelightError("RB-LOOK-003", where, path=path, detail="does not exist") from None
    except FileTooLarge as e:
        raise RelightError("RB-MEM-001", where, what=f"map {path}", need=e.size, limit=e.limit) from None
    except OSError as e:  # not a regular file (a device, FIFO), no permission, an I/O error
        raise RelightError("RB-LOOK-003", where, path=path, detail=f"cannot be read: {e.strerror or e}") from None
