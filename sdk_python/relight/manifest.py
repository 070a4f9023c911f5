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
    FEATURES, MANIFEST_NAME, SPEC_VERSION, SUPPORTED_MAJOR, SUPPORTED_MINOR,
)
from .model import Camera, Light, Manifest, Material, Surface

__all__ = ["write_manifest", "parse_manifest", "KNOWN_KEYS", "asset_path_problem", "SIMILARITY_TOLERANCE"]

KNOWN_KEYS = frozenset({
    "specVersion", "features", "resolution", "ssGeometry", "ssUV", "pageSize", "precision", "files", "baseLook",
})
_SEMVER = re.compile(r"^(\d+)\.(\d+)\.(\d+)$")
#: Relative tolerance for "rotation times uniform scale": float64 transforms built from float32
#: authoring tools agree to ~1e-7; 1e-5 accepts those and rejects real shear or squash.
SIMILARITY_TOLERANCE = 1e-5
_M = MANIFEST_NAME


def asset_path_problem(path: str) -> bool:
    """True where an asset path could leave the bundle (RB-PKG-003): absolute, '..', a scheme,
    a drive letter or backslashes."""
    if not path or path.startswith(("/", "\\")) or "\\" in path or ":" in path:
        return True
    return any(part == ".." for part in path.split("/"))


def _to_usd(m: np.ndarray) -> Gf.Matrix4d:
    """Our column-vector 4x4 -> USD's row-vector Matrix4d (the transpose)."""
    return Gf.Matrix4d(*[float(v) for v in np.asarray(m, dtype=np.float64).T.reshape(-1)])


def _from_usd(m: Gf.Matrix4d) -> np.ndarray:
    return np.array([[m[i][j] for j in range(4)] for i in range(4)], dtype=np.float64).T


def write_manifest(path: str, man: Manifest, base_look: dict | None) -> None:
    """Write bundle.usda for ``man``; ``base_look`` (a Look dict) is embedded as JSON text."""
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
        if s.normal_map:
            a("relight:normalMap", Sdf.ValueTypeNames.Asset, custom=True).Set(Sdf.AssetPath(s.normal_map))
        if s.height_map:
            a("relight:heightMap", Sdf.ValueTypeNames.Asset, custom=True).Set(Sdf.AssetPath(s.height_map))
            a("relight:heightScale", Sdf.ValueTypeNames.Float, custom=True).Set(float(s.height_scale))
    layer.Export(str(path))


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
            base_look = json.loads(bl) if isinstance(bl, str) else None
        except ValueError as e:
            P.add("RB-PKG-005", Location(file=_M, pointer="/customLayerData/relight/baseLook"), path="baseLook", detail=str(e))
        if base_look is None and not isinstance(bl, str):
            P.add("RB-MAN-003", field="baseLook", detail="not a JSON string")
        elif base_look is not None and not isinstance(base_look, dict):
            P.add("RB-LOOK-001", Location(file=_M, pointer="/customLayerData/relight/baseLook"), pointer="/",
                  detail=f"the base look is a JSON {type(base_look).__name__}, not an object")
            base_look = None

    camera = _parse_camera(stage, P)
    lights, pools, mixed = _parse_lights(stage, P)
    surfaces = _parse_surfaces(stage, P)
    if camera is None:
        camera = Camera(np.eye(4))
    man = Manifest(
        spec_version=ver, features=features, resolution=resolution, ss_geometry=sg, ss_uv=su,
        page_size=ints["pageSize"], precision=precision, files=files, camera=camera, lights=lights,
        surfaces=surfaces, meters_per_unit=float(mpu), up_axis=str(up), light_pool_files=pools,
        mixed_pages=mixed, extra={k: data[k] for k in set(data) - KNOWN_KEYS},
    )
    return man, base_look, P.findings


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
    if not np.all(np.isfinite(xf)) or abs(np.linalg.det(xf[:3, :3])) < 1e-300:
        P.add("RB-CAM-002", loc, field="transform", found="singular or non-finite")
    proj = cam.GetProjectionAttr().Get()
    if proj != UsdGeom.Tokens.perspective:
        P.add("RB-CAM-002", loc, field="projection", found=str(proj))
    fl = cam.GetFocalLengthAttr().Get()
    ha = cam.GetHorizontalApertureAttr().Get()
    va = cam.GetVerticalApertureAttr().Get()
    for name, v in (("focalLength", fl), ("horizontalAperture", ha), ("verticalAperture", va)):
        if not _finite(v) or v <= 0:
            P.add("RB-CAM-002", loc, field=name, found=v)
    cr = cam.GetClippingRangeAttr().Get()
    return Camera(xf, float(fl or 0), float(ha or 0), float(va or 0),
                  (float(cr[0]), float(cr[1])) if cr is not None else (0.01, 1e4))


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
        if shape == "disk":
            light.radius = float(lx.GetRadiusAttr().Get())
            if not _finite(light.radius) or light.radius <= 0:
                P.add("RB-LIT-002", loc, field="inputs:radius", found=light.radius)
        else:
            light.width = float(lx.GetWidthAttr().Get())
            light.height = float(lx.GetHeightAttr().Get())
            for n, v in (("inputs:width", light.width), ("inputs:height", light.height)):
                if not _finite(v) or v <= 0:
                    P.add("RB-LIT-002", loc, field=n, found=v)
        col = lx.GetColorAttr().Get()
        light.color = tuple(float(c) for c in col) if col is not None else (1.0, 1.0, 1.0)
        light.intensity = float(lx.GetIntensityAttr().Get())
        light.exposure = float(lx.GetExposureAttr().Get())
        light.normalize = bool(lx.GetNormalizeAttr().Get())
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
        samples = np.array([[s[0], s[1]] for s in smp], dtype=np.float64).reshape(-1, 2) if smp is not None else np.zeros((0, 2))
        light.samples = samples
        if samples.shape[0] < 1:
            P.add("RB-SMP-001", loc, found=samples.shape[0])
        bad = ~np.all(np.isfinite(samples), axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            P.add("RB-SMP-003", loc, index=k, found=tuple(float(v) for v in samples[k]))
        else:
            _check_samples_inside(light, loc, P)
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
        sid = _attr(prim, "relight:surfaceId")
        if _int(sid) is None:
            P.add("RB-SRF-001", loc, detail=f"relight:surfaceId is {sid!r}, expected an int >= 1")
            continue
        mat = Material()
        bc = _attr(prim, "relight:baseColor")
        if bc is None or len(bc) != 3:
            P.add("RB-MAN-003", loc, field="relight:baseColor", detail="missing or not color3f")
        else:
            mat.base_color = tuple(float(c) for c in bc)
        for key, attr in (("reflectivity", "relight:reflectivity"), ("r0", "relight:r0"), ("shininess", "relight:shininess")):
            v = _attr(prim, attr)
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                P.add("RB-MAN-003", loc, field=attr, detail="missing or not float")
            else:
                setattr(mat, key, float(v))
        if not _finite(*mat.base_color) or min(mat.base_color) < 0:
            P.add("RB-SRF-004", loc, field="baseColor", found=mat.base_color)
        for key in ("reflectivity", "r0"):
            v = getattr(mat, key)
            if not _finite(v) or not 0 <= v <= 1:
                P.add("RB-SRF-004", loc, field=key, found=v)
        if not _finite(mat.shininess) or mat.shininess < 0:
            P.add("RB-SRF-004", loc, field="shininess", found=mat.shininess)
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
            if not isinstance(hs, (int, float)) or isinstance(hs, bool) or not math.isfinite(hs):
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
