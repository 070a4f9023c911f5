"""Looks and their maps as spec/look.md and spec/shading.md §6-§7 define them, on top of the bundle
layer's readers (relight.look, relight.maps, relight.exrio).

Three points where this module is stricter than the bundle layer it builds on (the conformance
suite checks all three; see the report of issue 4 for the bundle-layer fixes they call for):

* a Look file is RFC 8259 JSON: ``NaN`` / ``Infinity`` literals are RB-LOOK-001;
* map bindings merge member by member (look.md §5): ``"normalMap"`` alone keeps the default
  ``heightMap`` (so the surface binds both: RB-LOOK-004), ``"heightMap": null`` alone keeps the
  default normal map, and each remaining binding keeps its own origin (bundle or file system);
* PNG maps are read with unassociated alpha: alpha is ignored (§6), so it must not be multiplied
  into the colour, which OpenImageIO does by default.
"""

from __future__ import annotations

import json
import os
import tempfile

import numpy as np
import OpenImageIO as oiio

from relight.errors import Location, RelightError
from relight.exrio import ExrFormatError, parse_header, read_channels
from relight.look import ResolvedLook, resolve_look
from relight.manifest import asset_path_problem
from relight.maps import MapError, decode_normal_texels, normals_from_height
from relight.model import Manifest

__all__ = ["read_look_file", "resolve_look_strict", "load_look_strict", "map_source", "map_texels"]


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number (RFC 8259 has no NaN or Infinity)")


def read_look_file(path: str | os.PathLike) -> dict:
    """Parse a Look file as RFC 8259 JSON; RB-LOOK-001 when missing or not JSON."""
    p = str(path)
    try:
        with open(p, encoding="utf-8") as f:
            return json.loads(f.read(), parse_constant=_no_constant)
    except FileNotFoundError:
        raise RelightError("RB-LOOK-001", Location(file=p), pointer="/", detail="file not found") from None
    except (ValueError, UnicodeDecodeError, OSError) as e:
        raise RelightError("RB-LOOK-001", Location(file=p), pointer="/", detail=f"not JSON: {e}") from None


def resolve_look_strict(doc: object, man: Manifest, base_dir: str | None, where: str) -> ResolvedLook:
    """relight.look.resolve_look with the map bindings merged member by member (look.md §5) and
    RB-LOOK-004 checked on the merged binding. ``base_dir``: the look's folder, or None for the
    base look (bundle-root-relative paths, RB-PKG-003)."""
    rl = resolve_look(doc, man, base_dir, where)
    entries = (doc.get("surfaces") or {}) if isinstance(doc, dict) else {}
    for s in man.surfaces:
        d = entries.get(s.name, {})
        bind: dict[str, tuple[str, bool] | None] = {
            "normalMap": (s.normal_map, True) if s.normal_map else None,
            "heightMap": (s.height_map, True) if s.height_map else None,
        }
        for key in ("normalMap", "heightMap"):
            if key not in d:
                continue
            p = d[key]
            if p is None:
                bind[key] = None
            elif base_dir is None:
                if asset_path_problem(p):
                    raise RelightError("RB-PKG-003", Location(file=where, pointer=f"/surfaces/{s.name}/{key}"), path=p)
                bind[key] = (p, True)
            else:
                bind[key] = (os.path.normpath(os.path.join(base_dir, p)), False)
        if bind["normalMap"] and bind["heightMap"]:
            raise RelightError("RB-LOOK-004", Location(file=where, pointer=f"/surfaces/{s.name}"), name=s.name)
        sl = rl.surfaces[s.name]
        only = bind["normalMap"] or bind["heightMap"]
        sl.normal_map = bind["normalMap"][0] if bind["normalMap"] else None
        sl.height_map = bind["heightMap"][0] if bind["heightMap"] else None
        sl.in_bundle = only[1] if only else True
    return rl


def load_look_strict(path: str | os.PathLike, man: Manifest) -> ResolvedLook:
    """Read and resolve a Look file (maps relative to its folder, look.md §6)."""
    p = str(path)
    return resolve_look_strict(read_look_file(p), man, os.path.dirname(os.path.abspath(p)), p)


def _read_png(data: bytes, name: str) -> np.ndarray:
    """PNG bytes -> stored codes, uint8 or uint16 [H, W, C], alpha unassociated (not multiplied in)."""
    fd, path = tempfile.mkstemp(suffix=".png")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        config = oiio.ImageSpec()
        config.attribute("oiio:UnassociatedAlpha", 1)
        inp = oiio.ImageInput.open(path, config)
        if inp is None:
            raise MapError(f"{name}: cannot decode: {oiio.geterror() or 'unknown error'}")
        try:
            spec = inp.spec()
            if spec.format.basetype not in (oiio.UINT8, oiio.UINT16):
                raise MapError(f"{name}: PNG pixels must be 8 or 16 bit, got {spec.format}")
            px = inp.read_image(0, 0, 0, spec.nchannels, spec.format.basetype)
        finally:
            inp.close()
    finally:
        os.unlink(path)
    if px is None or not hasattr(px, "shape"):
        raise MapError(f"{name}: cannot decode pixels: {oiio.geterror() or 'unknown error'}")
    px = np.asarray(px)
    return px[..., None] if px.ndim == 2 else px


def _exr_channels(data: bytes, name: str) -> dict[str, np.ndarray]:
    try:
        hdr = parse_header(data)
        ch = read_channels(data, hdr)
    except ExrFormatError as e:
        raise MapError(f"{name}: {e}") from e
    for c, t in hdr.channels.items():
        if t not in ("half", "float"):
            raise MapError(f"{name}: channel {c!r} is {t}; map channels must be HALF or FLOAT")
    return {c: np.asarray(a, np.float64) for c, a in ch.items()}


def map_source(data: bytes, name: str, kind: str) -> np.ndarray:
    """The stored values a map contributes, before any decoding: normal maps uint8 / uint16 codes
    or float64 [Ht, Wt, 3] (§6: PNG 8/16-bit RGB or RGBA with alpha dropped, EXR channels R G B or
    X Y Z); height maps uint8 / uint16 codes or float64 [Ht, Wt] (§7: PNG first channel, EXR
    channel Y, else R, else its only channel). ``kind``: 'normal' or 'height'. Raises MapError."""
    ext = os.path.splitext(name)[1].lower()
    if ext == ".exr":
        ch = _exr_channels(data, name)
        if kind == "normal":
            names = next((n for n in (("R", "G", "B"), ("X", "Y", "Z")) if all(c in ch for c in n)), None)
            if names is None:
                raise MapError(f"{name}: a normal map EXR needs channels R G B or X Y Z, has {sorted(ch)}")
            return np.stack([ch[c] for c in names], axis=-1)
        pick = "Y" if "Y" in ch else "R" if "R" in ch else (next(iter(ch)) if len(ch) == 1 else None)
        if pick is None:
            raise MapError(f"{name}: a height map EXR needs channel Y, R or a single channel, has {sorted(ch)}")
        return ch[pick]
    if ext != ".png":
        raise MapError(f"{name}: unsupported map type {ext!r}; use PNG (8/16-bit) or EXR")
    px = _read_png(data, name)
    if kind == "normal":
        if px.shape[2] < 3:
            raise MapError(f"{name}: a normal map PNG needs RGB or RGBA, has {px.shape[2]} channel(s)")
        return px[..., :3]
    return px[..., 0]


def map_texels(data: bytes, name: str, kind: str, height_scale: float = 1.0) -> np.ndarray:
    """The per-texel unit vectors t_ij, float32 [Ht, Wt, 3], of a normal map (§6) or a height map
    (§7) file (see :func:`map_source`). Raises MapError if it does not decode."""
    src = map_source(data, name, kind)
    if kind == "normal":
        return decode_normal_texels(src)
    if src.dtype == np.uint8:
        z = src.astype(np.float64) / 255.0
    elif src.dtype == np.uint16:
        z = src.astype(np.float64) / 65535.0
    else:
        z = src
    return normals_from_height(z, height_scale)
