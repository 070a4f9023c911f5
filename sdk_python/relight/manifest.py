"""The USD manifest (bundle.usda): write it from a Manifest and parse it back.

Parsing is tolerant: it returns what it could read plus a list of coded findings, so the validator
can report every problem while ``open_bundle`` stops at the first error.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, Vt

from .codes import Severity
from .errors import Finding, Location, finding
from .format import (
    FEATURES, MANIFEST_NAME, MAX_INDIRECT_EXPONENT, SPEC_VERSION, SUPPORTED_MAJOR, SUPPORTED_MINOR,
)
from .files import write_text
from .jsontext import LookTextError, parse_look_text
from .limits import LOOK_FACTOR_MAX, MAX_LOOK_BYTES, SHININESS_MAX, light_radiance_problem
from .model import Camera, Light, Manifest, Material, Surface

__all__ = ["write_manifest", "parse_manifest", "KNOWN_KEYS", "asset_path_problem", "base_look_map_paths",
           "SIMILARITY_TOLERANCE", "indirect_terms_text", "parse_indirect_terms"]

KNOWN_KEYS = frozenset({
    "specVersion", "features", "resolution", "ssGeometry", "ssUV", "pageSize", "precision", "files", "baseLook",
    "baseLookMaps", "indirectTerms",
})
_SEMVER = re.compile(r"^(\d+)\.(\d+)\.(\d+)$")
#: Relative tolerance for "rotation times uniform scale": float64 transforms built from float32
#: authoring tools agree to ~1e-7; 1e-5 accepts those and rejects real shear or squash.
SIMILARITY_TOLERANCE = 1e-5
_M = MANIFEST_NAME


def asset_path_problem(path: str) -> bool:
    """True where an asset path could leave the bundle (RB-PKG-003): absolute, '..', a scheme,
    a drive letter or backslashes; also a NUL character (it ends the path for the file system:
    "a.png\\0/../x" is not what it says, bundle.md §3) and an unpaired surrogate (a JSON string
    such as "\\ud800" decodes to one; no file name can hold it)."""
    if not path or path.startswith(("/", "\\")) or "\\" in path or ":" in path:
        return True
    if "\0" in path:
        return True
    try:
        path.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return any(part == ".." for part in path.split("/"))


def base_look_map_paths(look: object) -> list[tuple[str, str, str]]:
    """(surface name, member, path string) of every map the base look binds, member being
    ``normalMap`` or ``heightMap``, in document order. Tolerant: entries that are not objects and
    values that are not strings (``null`` removes a binding) are skipped."""
    surfaces = look.get("surfaces") if isinstance(look, dict) else None
    out = []
    for name, entry in (surfaces.items() if isinstance(surfaces, dict) else ()):
        for key in ("normalMap", "heightMap"):
            p = entry.get(key) if isinstance(entry, dict) else None
            if isinstance(p, str):
                out.append((name, key, p))
    return out


def _pointer_token(key: str) -> str:
    """``key`` as one JSON pointer reference token (RFC 6901: '~' -> '~0', '/' -> '~1')."""
    return key.replace("~", "~0").replace("/", "~1")


def _to_usd(m: np.ndarray) -> Gf.Matrix4d:
    """Our column-vector 4x4 -> USD's row-vector Matrix4d (the transpose)."""
    return Gf.Matrix4d(*[float(v) for v in np.asarray(m, dtype=np.float64).T.reshape(-1)])


def _from_usd(m: Gf.Matrix4d) -> np.ndarray:
    return np.array([[m[i][j] for j in range(4)] for i in range(4)], dtype=np.float64).T


def write_manifest(path: str, man: Manifest, base_look: dict | None) -> None:
    """Write bundle.usda for ``man``; ``base_look`` (a Look dict) is embedded as JSON text and
    ``man.base_look_maps`` (when not None) as the asset dictionary ``baseLookMaps``."""
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageMetersPerUnit(stage, man.meters_per_unit)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if man.up_axis == "Y" else UsdGeom.Tokens.z)
    root = UsdGeom.Xform.Define(stage, "/Bundle")
    stage.SetDefaultPrim(root.GetPrim())
    files = {k: Sdf.AssetPath(v) for k, v in man.files.items()}
    data: dict[str, Any] = {
        "specVersion": man.spec_version,
        "features": Vt.StringArray(sorted(man.features)),
        "resolution": Gf.Vec2i(*man.resolution),
        "ssGeometry": int(man.ss_geometry),
        "ssUV": int(man.ss_uv),
        "pageSize": int(man.page_size),
        "precision": dict(man.precision),
        "files": files,
    }
    if base_look is not None:
        data["baseLook"] = json.dumps(base_look, sort_keys=True)
    if man.base_look_maps is not None:
        data["baseLookMaps"] = {k: Sdf.AssetPath(v) for k, v in sorted(man.base_look_maps.items())}
    if man.indirect_terms is not None:
        data["indirectTerms"] = indirect_terms_text(man.indirect_terms)
    layer.customLayerData = {"relight": data}

    cam = UsdGeom.Camera.Define(stage, "/Bundle/Camera")
    cam.AddTransformOp().Set(_to_usd(man.camera.transform))
    cam.GetProjectionAttr().Set(UsdGeom.Tokens.perspective)
    cam.GetFocalLengthAttr().Set(float(man.camera.focal_length))
    cam.GetHorizontalApertureAttr().Set(float(man.camera.horizontal_aperture))
    cam.GetVerticalApertureAttr().Set(float(man.camera.vertical_aperture))
    cam.GetClippingRangeAttr().Set(Gf.Vec2f(*man.camera.clipping_range))

    stage.DefinePrim("/Bundle/Lights", "Scope")
    for light in man.lights:
        p = f"/Bundle/Lights/{light.name}"
        if light.shape == "disk":
            lp = UsdLux.DiskLight.Define(stage, p)
            lp.GetRadiusAttr().Set(float(light.radius))
        else:
            lp = UsdLux.RectLight.Define(stage, p)
            lp.GetWidthAttr().Set(float(light.width))
            lp.GetHeightAttr().Set(float(light.height))
        lp.AddTransformOp().Set(_to_usd(light.transform))
        lp.GetColorAttr().Set(Gf.Vec3f(*light.color))
        lp.GetIntensityAttr().Set(float(light.intensity))
        lp.GetExposureAttr().Set(float(light.exposure))
        lp.GetNormalizeAttr().Set(bool(light.normalize))
        prim = lp.GetPrim()
        prim.CreateAttribute("relight:lightIndex", Sdf.ValueTypeNames.Int, custom=True).Set(int(light.index))
        prim.CreateAttribute("relight:samples", Sdf.ValueTypeNames.Double2Array, custom=True).Set(
            Vt.Vec2dArray([Gf.Vec2d(float(x), float(y)) for x, y in np.asarray(light.samples)])
        )
        prim.CreateAttribute("relight:mixedPages", Sdf.ValueTypeNames.Int, custom=True).Set(
            int(man.mixed_pages.get(light.index, 0))
        )
        if light.index in man.light_pool_files:
            prim.CreateAttribute("relight:visibility", Sdf.ValueTypeNames.Asset, custom=True).Set(
                Sdf.AssetPath(man.light_pool_files[light.index])
            )

    stage.DefinePrim("/Bundle/Surfaces", "Scope")
    for s in man.surfaces:
        prim = stage.DefinePrim(f"/Bundle/Surfaces/{s.name}", "Scope")
        a = prim.CreateAttribute
        a("relight:surfaceId", Sdf.ValueTypeNames.Int, custom=True).Set(int(s.surface_id))
        a("relight:baseColor", Sdf.ValueTypeNames.Color3f, custom=True).Set(Gf.Vec3f(*s.material.base_color))
        a("relight:reflectivity", Sdf.ValueTypeNames.Float, custom=True).Set(float(s.material.reflectivity))
        a("relight:r0", Sdf.ValueTypeNames.Float, custom=True).Set(float(s.material.r0))
        a("relight:shininess", Sdf.ValueTypeNames.Float, custom=True).Set(float(s.material.shininess))
        if s.material.energy_compensation:  # authored only when true: 1.0/1.1 manifests stay as they were
            a("relight:energyCompensation", Sdf.ValueTypeNames.Bool, custom=True).Set(True)
        if s.normal_map:
            a("relight:normalMap", Sdf.ValueTypeNames.Asset, custom=True).Set(Sdf.AssetPath(s.normal_map))
        if s.height_map:
            a("relight:heightMap", Sdf.ValueTypeNames.Asset, custom=True).Set(Sdf.AssetPath(s.height_map))
            a("relight:heightScale", Sdf.ValueTypeNames.Float, custom=True).Set(float(s.height_scale))
    # usd-core's Export reports a full disk as a flood of TfErrors; the checked writer says it in one line
    write_text(path, layer.ExportToString())


# --------------------------------------------------------------------------------------------
# parsing


class _Parse:
    def __init__(self) -> None:
        self.findings: list[Finding] = []

    def add(self, code: str, loc: Location | None = None, **fields: object) -> None:
        self.findings.append(finding(code, loc or Location(file=_M), **fields))

    @property
    def failed(self) -> bool:
        return any(f.severity == Severity.ERROR for f in self.findings)


def _asset(v: Any) -> str | None:
    if isinstance(v, Sdf.AssetPath):
        return v.path
    if isinstance(v, str):
        return v
    return None


def _int(v: Any) -> int | None:
    return int(v) if isinstance(v, int) and not isinstance(v, bool) else None


def _number(v: Any) -> float | None:
    """A scalar of any USD numeric type (half, float, double, an integer type) widened to float;
    None for anything else (bool, string, token, arrays), bundle.md §4.3."""
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


_VEC3 = (Gf.Vec3f, Gf.Vec3d, Gf.Vec3h, Gf.Vec3i)
_VEC2 = (Gf.Vec2f, Gf.Vec2d, Gf.Vec2h, Gf.Vec2i)


def _color(v: Any) -> tuple[float, float, float] | None:
    """A three-component value of any USD numeric type (color3f, double3, int3, ...) widened to
    floats; None for anything else (bundle.md §4.3)."""
    return tuple(float(c) for c in v) if isinstance(v, _VEC3) else None


def _vec2_array(v: Any) -> np.ndarray | None:
    """An array of two-component values of any USD numeric type (double2[], float2[], ...) as
    float64 [N, 2]; None for anything else (bundle.md §4.3)."""
    if not isinstance(v, (Vt.Vec2dArray, Vt.Vec2fArray, Vt.Vec2hArray, Vt.Vec2iArray)):
        return None
    return np.array([[p[0], p[1]] for p in v], dtype=np.float64).reshape(-1, 2)


def _attr(prim: Usd.Prim, name: str) -> Any:
    a = prim.GetAttribute(name)
    return a.Get() if a and a.HasAuthoredValue() else None


def _finite(*vals: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals)


def _similarity_scale(m: np.ndarray) -> tuple[float | None, str]:
    """Uniform scale of a rotation*scale+translation 4x4 (column-vector), or None and why not."""
    if not np.all(np.isfinite(m)):
        return None, "non-finite entries"
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-12):
        return None, "projective last row"
    a = m[:3, :3]
    s = abs(np.linalg.det(a)) ** (1.0 / 3.0)
    if s <= 0 or not math.isfinite(s):
        return None, "singular"
    q = a / s
    if np.max(np.abs(q.T @ q - np.eye(3))) > SIMILARITY_TOLERANCE:
        return None, "shear or non-uniform scale"
    if np.linalg.det(q) < 0:
        return None, "mirroring"
    return float(s), ""


def _safe_message(e: BaseException) -> str:
    """A one-line message from any exception; pxr's can fail to stringify on non-UTF-8 input."""
    try:
        text = str(e).strip()
    except Exception:
        text = ""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return (lines[-1] if lines else type(e).__name__)[:500]


def parse_manifest(path: str) -> tuple[Manifest | None, dict | None, list[Finding]]:
    """Open bundle.usda (or a .usdz) with USD and read it. Returns (manifest or None, base look dict
    or None, findings). The manifest is None only when nothing usable could be read."""
    P = _Parse()
    try:
        return _parse_manifest(path, P)
    except Exception as e:  # pxr raises Tf.ErrorException (and others) on corrupt input
        P.add("RB-PKG-001", detail=_safe_message(e))
        return None, None, P.findings


def _parse_manifest(path: str, P: _Parse) -> tuple[Manifest | None, dict | None, list[Finding]]:
    stage = Usd.Stage.Open(str(path), load=Usd.Stage.LoadAll)
    if stage is None:
        P.add("RB-PKG-001", detail="USD could not open the file")
        return None, None, P.findings
    layer = stage.GetRootLayer()
    data = layer.customLayerData.get("relight") if layer.customLayerData else None
    if not isinstance(data, dict):
        P.add("RB-VER-001", found=None)
        return None, None, P.findings

    ver = data.get("specVersion")
    m = _SEMVER.match(ver) if isinstance(ver, str) else None
    if not m:
        P.add("RB-VER-001", found=ver)
        return None, None, P.findings
    major, minor = int(m.group(1)), int(m.group(2))
    if major > SUPPORTED_MAJOR:
        P.add("RB-VER-002", found=ver, supported=f"{SUPPORTED_MAJOR}.{SUPPORTED_MINOR}")
        return None, None, P.findings
    if major < SUPPORTED_MAJOR:
        P.add("RB-VER-002", found=ver, supported=f"{SUPPORTED_MAJOR}.{SUPPORTED_MINOR}")
        return None, None, P.findings
    if minor > SUPPORTED_MINOR:
        P.add("RB-VER-003", found=ver, supported=SPEC_VERSION)
    for k in sorted(set(data) - KNOWN_KEYS):
        P.add("RB-VER-004", Location(file=_M, pointer=f"/customLayerData/relight/{k}"), field=k)

    dp = stage.GetDefaultPrim()
    if not dp or dp.GetPath() != Sdf.Path("/Bundle"):
        P.add("RB-MAN-001", found=layer.defaultPrim or None)
    mpu = layer.pseudoRoot.GetInfo("metersPerUnit") if layer.pseudoRoot.HasInfo("metersPerUnit") else None
    if not isinstance(mpu, float) or not (mpu > 0 and math.isfinite(mpu)):
        P.add("RB-MAN-002", field="metersPerUnit", found=mpu)
        mpu = 1.0
    up = layer.pseudoRoot.GetInfo("upAxis") if layer.pseudoRoot.HasInfo("upAxis") else None
    if up not in ("Y", "Z"):
        P.add("RB-MAN-002", field="upAxis", found=up)
        up = "Y"

    feats_v = data.get("features")
    features: list[str] = []
    if feats_v is None or not all(isinstance(f, str) for f in feats_v):
        P.add("RB-MAN-003", field="features", detail="missing or not string[]")
    else:
        features = list(feats_v)
        dupes = sorted({f for f in features if features.count(f) > 1})
        if dupes:
            P.add("RB-MAN-003", Location(file=_M, pointer="/customLayerData/relight/features"), field="features",
                  detail=f"lists {dupes} more than once; each feature appears at most once")
        for f in features:
            if f not in FEATURES:
                P.add("RB-FEA-001", found=f, known=sorted(FEATURES))

    res = data.get("resolution")
    resolution = (0, 0)
    if isinstance(res, Gf.Vec2i) and res[0] >= 1 and res[1] >= 1:
        resolution = (int(res[0]), int(res[1]))
    else:
        P.add("RB-CAM-003", found=tuple(res) if isinstance(res, Gf.Vec2i) else res)

    ints: dict[str, int] = {}
    for key in ("ssGeometry", "ssUV", "pageSize"):
        v = _int(data.get(key))
        if v is None:
            P.add("RB-MAN-003", field=key, detail="missing or not int")
            v = 1
        ints[key] = v
    from .format import MAX_PAGE_SIZE, MAX_SS
    sg, su = ints["ssGeometry"], ints["ssUV"]
    if not (1 <= sg <= MAX_SS and 1 <= su <= MAX_SS and max(sg, su) % min(sg, su) == 0):
        P.add("RB-GB-003", found=(sg, su))
    if not (1 <= ints["pageSize"] <= MAX_PAGE_SIZE):
        P.add("RB-VIS-008", found=ints["pageSize"])

    prec_v = data.get("precision")
    precision = {"position": "float", "normal": "float", "tangent": "float", "uv": "float"}
    if not isinstance(prec_v, dict):
        P.add("RB-MAN-003", field="precision", detail="missing or not a dictionary")
    else:
        for k in precision:
            v = prec_v.get(k)
            if v not in ("float", "half"):
                P.add("RB-MAN-003", field=f"precision.{k}", detail=f"is {v!r}, expected 'float' or 'half'")
            else:
                precision[k] = v

    files: dict[str, str] = {}
    files_v = data.get("files")
    if not isinstance(files_v, dict):
        P.add("RB-MAN-003", field="files", detail="missing or not a dictionary")
    else:
        for k, v in files_v.items():
            s = _asset(v)
            if s is None:
                P.add("RB-MAN-003", field=f"files.{k}", detail="not an asset path")
                continue
            if asset_path_problem(s):
                P.add("RB-PKG-003", Location(file=_M, pointer=f"/customLayerData/relight/files/{k}"), path=s)
                continue
            files[k] = s
        for k in ("geometry", "uv", "pageTable"):
            if k not in files and k not in files_v:
                P.add("RB-MAN-003", field=f"files.{k}", detail="missing")

    base_look = None
    bl = data.get("baseLook")
    if bl is not None:
        try:
            base_look = parse_look_text(bl) if isinstance(bl, str) else None
        except LookTextError as e:  # look.md §1 and §8: not JSON is RB-PKG-005, the rest the look's rules
            if e.syntax:
                P.add("RB-PKG-005", Location(file=_M, pointer="/customLayerData/relight/baseLook"), path="baseLook", detail=e.detail)
            else:
                P.add(e.code, Location(file=f"{_M}#baseLook", pointer=e.pointer), pointer=e.pointer, detail=e.detail)
        if base_look is None and not isinstance(bl, str):
            P.add("RB-MAN-003", field="baseLook", detail="not a JSON string")
        elif base_look is not None and not isinstance(base_look, dict):
            P.add("RB-LOOK-001", Location(file=_M, pointer="/customLayerData/relight/baseLook"), pointer="/",
                  detail=f"the base look is a JSON {type(base_look).__name__}, not an object")
            base_look = None
    base_look_maps = _parse_base_look_maps(data.get("baseLookMaps"), base_look, bl is None or base_look is not None,
                                           minor, P)

    camera = _parse_camera(stage, P)
    lights, pools, mixed = _parse_lights(stage, P)
    surfaces = _parse_surfaces(stage, P)
    indirect_terms = None
    if "indirectTerms" in data:
        indirect_terms, problem = parse_indirect_terms(data["indirectTerms"], {s.surface_id for s in surfaces})
        if problem is not None:
            P.add("RB-IND-002", Location(file=_M, pointer="/customLayerData/relight/indirectTerms"), detail=problem)
    if camera is None:
        camera = Camera(np.eye(4))
    man = Manifest(
        spec_version=ver, features=features, resolution=resolution, ss_geometry=sg, ss_uv=su,
        page_size=ints["pageSize"], precision=precision, files=files, camera=camera, lights=lights,
        surfaces=surfaces, meters_per_unit=float(mpu), up_axis=str(up), light_pool_files=pools,
        mixed_pages=mixed, base_look_maps=base_look_maps, indirect_terms=indirect_terms,
        extra={k: data[k] for k in set(data) - KNOWN_KEYS},
    )
    return man, base_look, P.findings


def indirect_terms_text(terms: list[dict[int, int]]) -> str:
    """The manifest's ``indirectTerms`` string (spec/indirect.md §2): the JSON text of the term list,
    surface ids as decimal keys in ascending numeric order, on one line."""
    return json.dumps([{str(k): int(e) for k, e in sorted(t.items())} for t in terms])


def parse_indirect_terms(v: Any, surface_ids: set[int]) -> tuple[list[dict[int, int]] | None, str | None]:
    """Read ``indirectTerms`` (spec/indirect.md §2): (terms, None), or (None, what is wrong) for
    RB-IND-002. ``surface_ids``: the declared surface ids every key must name."""
    if not isinstance(v, str):
        return None, f"is {type(v).__name__}, expected a string holding a JSON array"
    if len(v.encode("utf-8", "surrogatepass")) > MAX_LOOK_BYTES:
        return None, f"the text is over {MAX_LOOK_BYTES} bytes"

    def pairs(items: list[tuple[str, Any]]) -> dict:
        keys = [k for k, _ in items]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise ValueError(f"a term repeats the surface id(s) {dup}")
        return dict(items)

    try:
        doc = json.loads(v, object_pairs_hook=pairs)
    except RecursionError:
        return None, "nests too deep"
    except ValueError as e:
        return None, f"not JSON: {e}"
    if not isinstance(doc, list):
        return None, f"is a JSON {type(doc).__name__}, expected an array of objects"
    out: list[dict[int, int]] = []
    for t, term in enumerate(doc):
        if not isinstance(term, dict):
            return None, f"term {t} is a JSON {type(term).__name__}, expected an object"
        parsed: dict[int, int] = {}
        for key, e in term.items():
            if not re.fullmatch(r"[1-9][0-9]*", key) or int(key) not in surface_ids:
                return None, f"term {t}: key {key!r} is not a declared surface id (declared: {sorted(surface_ids)})"
            if isinstance(e, bool) or not isinstance(e, int) or not 1 <= e <= MAX_INDIRECT_EXPONENT:
                return None, f"term {t}: the exponent of surface {key} is {e!r}, expected an integer in 1..{MAX_INDIRECT_EXPONENT}"
            parsed[int(key)] = e
        if parsed in out:
            return None, f"term {t} repeats term {out.index(parsed)} ({json.dumps(term)})"
        out.append(parsed)
    return out, None


def _parse_base_look_maps(v: Any, base_look: dict | None, look_readable: bool, minor: int,
                          P: _Parse) -> dict[str, str] | None:
    """customLayerData relight.baseLookMaps (bundle.md §4.2): a dictionary from each map path string
    of the base look to an ``asset`` value, the file it names. Checks the types (RB-MAN-003), the
    values' paths (RB-PKG-003) and that the keys are exactly the base look's map paths (RB-PKG-007);
    without the field, a 1.1 bundle whose base look binds maps gets RB-PKG-008. The key check is
    skipped when a base look is present but unreadable (already reported): its paths are unknown."""
    used = base_look_map_paths(base_look)
    if v is None:
        if used and minor >= 1:
            P.add("RB-PKG-008", Location(file=_M, pointer="/customLayerData/relight"),
                  count=len({p for _, _, p in used}))
        return None
    if not isinstance(v, dict):
        P.add("RB-MAN-003", field="baseLookMaps", detail="not a dictionary")
        return None
    out: dict[str, str] = {}
    unusable: set[str] = set()
    for key, value in v.items():
        loc = Location(file=_M, pointer=f"/customLayerData/relight/baseLookMaps/{_pointer_token(key)}")
        if not isinstance(value, Sdf.AssetPath):
            P.add("RB-MAN-003", loc, field=f"baseLookMaps[{key!r}]",
                  detail="not an asset value (USD's packaging tools see and relocate only asset values)")
            unusable.add(key)
        elif asset_path_problem(value.path):
            P.add("RB-PKG-003", loc, path=value.path)
            unusable.add(key)
        else:
            out[key] = value.path
    if not look_readable:
        return out
    keys = {p for _, _, p in used}
    for name, member, p in used:
        # a path string that leaves the bundle is RB-PKG-003 (bundle.md §3), reported with the base look
        if p not in out and p not in unusable and not asset_path_problem(p):
            P.add("RB-PKG-007", Location(file=f"{_M}#baseLook", pointer=f"/surfaces/{_pointer_token(name)}/{member}"),
                  detail=f"no entry for the base look's map path {p!r} (surface {name!r} {member})")
            unusable.add(p)
    for key in sorted(set(v) - keys):
        P.add("RB-PKG-007", Location(file=_M, pointer=f"/customLayerData/relight/baseLookMaps/{_pointer_token(key)}"),
              detail=f"entry {key!r} is not a map path of the base look")
    return out


def _parse_camera(stage: Usd.Stage, P: _Parse) -> Camera | None:
    prim = stage.GetPrimAtPath("/Bundle/Camera")
    if not prim or not prim.IsA(UsdGeom.Camera):
        P.add("RB-CAM-001", Location(file=_M, prim="/Bundle/Camera"))
        return None
    cam = UsdGeom.Camera(prim)
    loc = Location(file=_M, prim="/Bundle/Camera")
    try:
        xf = _from_usd(cam.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    except Exception as e:
        P.add("RB-CAM-002", loc, field="transform", found=str(e))
        return None
    if not np.all(np.isfinite(xf)) or np.linalg.det(xf[:3, :3]) == 0:
        P.add("RB-CAM-002", loc, field="transform", found="singular or non-finite")
    proj = cam.GetProjectionAttr().Get()
    if proj != UsdGeom.Tokens.perspective:
        P.add("RB-CAM-002", loc, field="projection", found=str(proj))
    fl = cam.GetFocalLengthAttr().Get()
    ha = cam.GetHorizontalApertureAttr().Get()
    va = cam.GetVerticalApertureAttr().Get()
    for name, v in (("focalLength", fl), ("horizontalAperture", ha), ("verticalAperture", va)):
        if _number(v) is None or not math.isfinite(v) or v <= 0:
            P.add("RB-CAM-002", loc, field=name, found=v)
    cr = cam.GetClippingRangeAttr().Get()
    return Camera(xf, _number(fl) or 0.0, _number(ha) or 0.0, _number(va) or 0.0,
                  (float(cr[0]), float(cr[1])) if isinstance(cr, _VEC2) else (0.01, 1e4))


def _parse_lights(stage: Usd.Stage, P: _Parse) -> tuple[list[Light], dict[int, str], dict[int, int]]:
    lights: list[Light] = []
    pools: dict[int, str] = {}
    mixed: dict[int, int] = {}
    scope = stage.GetPrimAtPath("/Bundle/Lights")
    children = list(scope.GetChildren()) if scope else []
    for prim in children:
        path = str(prim.GetPath())
        loc = Location(file=_M, prim=path)
        if prim.IsA(UsdLux.DiskLight):
            shape = "disk"
            lx = UsdLux.DiskLight(prim)
        elif prim.IsA(UsdLux.RectLight):
            shape = "rect"
            lx = UsdLux.RectLight(prim)
            tex = lx.GetTextureFileAttr().Get()
            if tex is not None and tex.path:
                P.add("RB-LIT-004", loc, detail="RectLight inputs:texture:file is not supported in 1.0")
        else:
            P.add("RB-LIT-004", loc, detail=f"prim type {prim.GetTypeName()!r}; use DiskLight or RectLight")
            continue
        if lx.GetEnableColorTemperatureAttr().Get():
            P.add("RB-LIT-004", loc, detail="inputs:enableColorTemperature is true; bake the tint into inputs:color")
        for api in ("ShapingAPI", "ShadowAPI"):
            if api in prim.GetAppliedSchemas():
                P.add("RB-LIT-004", loc, detail=f"{api} is not supported in 1.0")
        xf = _from_usd(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
        scale, why = _similarity_scale(xf)
        if scale is None:
            P.add("RB-LIT-005", loc, detail=why)
        light = Light(name=prim.GetName(), shape=shape, transform=xf, samples=np.zeros((0, 2)))

        def number(attr: Usd.Attribute, fallback: float) -> float:
            """bundle.md §4.3: any numeric scalar type; another type is RB-MAN-003 (then the fallback)."""
            v = attr.Get()
            x = _number(v)
            if x is None:
                P.add("RB-MAN-003", loc, field=attr.GetName(), detail=f"is {v!r}, expected a number (float)")
                return fallback
            return x

        if shape == "disk":
            light.radius = number(lx.GetRadiusAttr(), 0.5)
            if not _finite(light.radius) or light.radius <= 0:
                P.add("RB-LIT-002", loc, field="inputs:radius", found=light.radius)
        else:
            light.width = number(lx.GetWidthAttr(), 1.0)
            light.height = number(lx.GetHeightAttr(), 1.0)
            for n, v in (("inputs:width", light.width), ("inputs:height", light.height)):
                if not _finite(v) or v <= 0:
                    P.add("RB-LIT-002", loc, field=n, found=v)
        col = lx.GetColorAttr().Get()
        color = _color(col)
        if color is None:
            P.add("RB-MAN-003", loc, field="inputs:color", detail=f"is {col!r}, expected a color3f")
        light.color = color if color is not None else (1.0, 1.0, 1.0)
        light.intensity = number(lx.GetIntensityAttr(), 1.0)
        light.exposure = number(lx.GetExposureAttr(), 0.0)
        nz = lx.GetNormalizeAttr().Get()
        if not isinstance(nz, (bool, int)):
            P.add("RB-MAN-003", loc, field="inputs:normalize", detail=f"is {nz!r}, expected a bool")
        light.normalize = bool(nz) if isinstance(nz, (bool, int)) else False
        if not _finite(*light.color) or min(light.color) < 0:
            P.add("RB-LIT-003", loc, field="inputs:color", found=light.color)
        if not _finite(light.intensity) or light.intensity < 0:
            P.add("RB-LIT-003", loc, field="inputs:intensity", found=light.intensity)
        if not _finite(light.exposure):
            P.add("RB-LIT-003", loc, field="inputs:exposure", found=light.exposure)
        idx = _attr(prim, "relight:lightIndex")
        if _int(idx) is None:
            P.add("RB-MAN-003", loc, field="relight:lightIndex", detail="missing or not int")
            idx = -1
        light.index = int(idx)
        smp = _attr(prim, "relight:samples")
        samples = _vec2_array(smp) if smp is not None else np.zeros((0, 2))
        if samples is None:
            P.add("RB-MAN-003", loc, field="relight:samples", detail=f"is {smp!r}, expected double2[]")
            samples = np.zeros((0, 2))
        light.samples = samples
        if samples.shape[0] < 1:
            P.add("RB-SMP-001", loc, found=samples.shape[0])
        bad = ~np.all(np.isfinite(samples), axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            P.add("RB-SMP-003", loc, index=k, found=tuple(float(v) for v in samples[k]))
        else:
            _check_samples_inside(light, loc, P)
        if _finite(*light.color, light.intensity, light.exposure) and min(light.color) >= 0 <= light.intensity:
            bad_radiance = light_radiance_problem(shape, light.radius, light.width, light.height, light.color,
                                                  light.intensity, light.exposure, light.normalize, xf,
                                                  samples.shape[0])
            if bad_radiance is not None:
                P.add("RB-LIT-007", loc, field=bad_radiance[0], found=bad_radiance[1], detail=bad_radiance[2])
        vis = _attr(prim, "relight:visibility")
        mp = _attr(prim, "relight:mixedPages")
        mixed[light.index] = _int(mp) if _int(mp) is not None and mp >= 0 else 0
        if mp is None or _int(mp) is None or mp < 0:
            P.add("RB-MAN-003", loc, field="relight:mixedPages", detail="missing or not an int >= 0")
        if vis is not None:
            s = _asset(vis)
            if s is None or asset_path_problem(s):
                P.add("RB-PKG-003", loc, path=s)
            else:
                pools[light.index] = s
        lights.append(light)
    if not lights:
        P.add("RB-LIT-001", Location(file=_M, prim="/Bundle/Lights"))
    idxs = sorted(l.index for l in lights)
    if lights and idxs != list(range(len(lights))):
        P.add("RB-LIT-006", Location(file=_M, prim="/Bundle/Lights"), found=idxs, last=len(lights) - 1)
    lights.sort(key=lambda l: l.index)
    return lights, pools, mixed


def _check_samples_inside(light: Light, loc: Location, P: _Parse) -> None:
    s = light.samples
    if s.size == 0:
        return
    if light.shape == "disk":
        r = light.radius
        out = np.hypot(s[:, 0], s[:, 1]) > r * (1 + 1e-5)
    else:
        tol = 1e-5
        out = (np.abs(s[:, 0]) > 0.5 * light.width * (1 + tol)) | (np.abs(s[:, 1]) > 0.5 * light.height * (1 + tol))
    if out.any():
        k = int(np.argmax(out))
        P.add("RB-SMP-002", loc, index=k, found=tuple(float(v) for v in s[k]))


def _parse_surfaces(stage: Usd.Stage, P: _Parse) -> list[Surface]:
    out: list[Surface] = []
    scope = stage.GetPrimAtPath("/Bundle/Surfaces")
    for prim in (scope.GetChildren() if scope else []):
        loc = Location(file=_M, prim=str(prim.GetPath()))
        if not prim.IsA(UsdGeom.Scope):  # bundle.md §7: the analogue of RB-LIT-004 for surfaces
            P.add("RB-SRF-001", loc, detail=f"of a prim of type {prim.GetTypeName() or 'none'!r} are not read: "
                  "every child of /Bundle/Surfaces must be a Scope")
            continue
        sid = _attr(prim, "relight:surfaceId")
        if _int(sid) is None:
            P.add("RB-SRF-001", loc, detail=f"relight:surfaceId is {sid!r}, expected an int >= 1")
            continue
        mat = Material()
        bc = _color(_attr(prim, "relight:baseColor"))
        if bc is None:
            P.add("RB-MAN-003", loc, field="relight:baseColor", detail="missing or not color3f")
        else:
            mat.base_color = bc
        for key, attr in (("reflectivity", "relight:reflectivity"), ("r0", "relight:r0"), ("shininess", "relight:shininess")):
            v = _number(_attr(prim, attr))
            if v is None:
                P.add("RB-MAN-003", loc, field=attr, detail="missing or not float")
            else:
                setattr(mat, key, v)
        if not _finite(*mat.base_color) or min(mat.base_color) < 0 or max(mat.base_color) > LOOK_FACTOR_MAX:
            P.add("RB-SRF-004", loc, field="baseColor", found=mat.base_color)
        for key in ("reflectivity", "r0"):
            v = getattr(mat, key)
            if not _finite(v) or not 0 <= v <= 1:
                P.add("RB-SRF-004", loc, field=key, found=v)
        if not _finite(mat.shininess) or not 0 <= mat.shininess <= SHININESS_MAX:
            P.add("RB-SRF-004", loc, field="shininess", found=mat.shininess)
        ec = _attr(prim, "relight:energyCompensation")  # bundle.md §7: a bool, or an integer (nonzero = true)
        if ec is not None:
            if isinstance(ec, (bool, int)):
                mat.energy_compensation = bool(ec)
            else:
                P.add("RB-MAN-003", loc, field="relight:energyCompensation", detail=f"is {ec!r}, expected a bool")
        s = Surface(prim.GetName(), int(sid), mat)
        for key, attr in (("normal_map", "relight:normalMap"), ("height_map", "relight:heightMap")):
            v = _attr(prim, attr)
            if v is not None:
                p = _asset(v)
                if p is None or asset_path_problem(p):
                    P.add("RB-PKG-003", loc, path=p)
                else:
                    setattr(s, key, p)
        if s.normal_map and s.height_map:
            P.add("RB-LOOK-004", loc, name=s.name)
        hs = _attr(prim, "relight:heightScale")
        if hs is not None:
            if _number(hs) is None or not math.isfinite(hs):
                P.add("RB-MAN-003", loc, field="relight:heightScale", detail=f"is {hs!r}, expected a finite float")
            else:
                s.height_scale = float(hs)
        out.append(s)
    ids = [s.surface_id for s in out]
    if not out:
        P.add("RB-SRF-001", Location(file=_M, prim="/Bundle/Surfaces"), detail="none declared")
    elif len(set(ids)) != len(ids) or min(ids) < 1:
        P.add("RB-SRF-001", Location(file=_M, prim="/Bundle/Surfaces"), detail=f"{sorted(ids)} are not unique integers >= 1")
    return out
