"""``relight import-aovs``: a bundle from a renderer's EXR passes, per-sample shadow masks and a JSON.

Inputs
------

**Passes** — one (multi-layer) EXR at the *geometry* resolution (W·s x H·s for ``ssGeometry`` s),
rendered with one sample per pixel at its centre and no pixel filter wider than a pixel (data passes
must not blend positions across edges): world position, world shading normal, UV, optionally the
tangent (else derived from UV gradients, below), and an object id or a Cryptomatte layer. Channels
are found by pass name, ignoring a leading layer name (``ViewLayer.Position.X`` → pass ``Position``,
component ``X``); components may be ``X Y Z``, ``R G B`` or lower case, UVs ``U V``, ``X Y`` or
``R G``. Pass names per ``--naming``:

=============  ==============  ==============  ============  ===================  ==============================
naming         position        normal          UV            tangent (optional)   object id
=============  ==============  ==============  ============  ===================  ==============================
``relight``    ``P``           ``N``           ``UV``        ``T``                ``id``
``cycles``     ``Position``    ``Normal``      ``UV``        ``Tangent``          ``IndexOB`` (Object Index)
``arnold``     ``P``           ``N``           ``uv``        ``dPdu``             ``ID`` or Cryptomatte
``redshift``   ``P``           ``N``           ``UV``        ``Tangent``          ``ObjectID`` or Cryptomatte
=============  ==============  ==============  ============  ===================  ==============================

(Blender Cycles writes ``<ViewLayer>.<Pass>.<X|Y|Z|U|V>`` into multilayer EXRs; its Position and Normal
passes are world space. Arnold's ``P``/``N`` AOVs and Redshift's World Position / Normals AOVs are world
space too; their UV output is a user AOV, named here as is common. These tables follow the renderers'
documentation; they were not checked against files from the renderers themselves.) ``auto`` tries
the conventions in this order. A Cryptomatte layer (``cryptomatte/<key>/name`` and ``/manifest``
header attributes, ``<Layer>00.R..A`` rank channels) is used when no id pass exists: each pixel takes
its highest-coverage id, and surfaces are matched by the manifest's object names.

**Shadow masks** — a folder with one image per light sample, ``<light>_<k>.png`` or ``.exr`` (k = the
sample index, any zero padding), at the geometry resolution: 1 (white) where sample k of that light
is visible from the pixel's surface point, 0 where it is occluded (PNG: > half of full scale; EXR:
first channel > 0.5).

**Description** — JSON::

    {"resolution": [W, H], "ssGeometry": 2,
     "camera": {"matrix": 4x4 camera-to-world (column vectors: translation in the last column; the
                camera looks along its -Z, +Y up, USD), "focalLength": 24, "horizontalAperture": 36,
                "verticalAperture": 27},
     "lights": [{"name": "CeilingLight", "shape": "disk", "matrix": 4x4 local-to-world (the light emits
                 towards its local -Z), "radius": 0.2, "color": [r, g, b], "intensity": 1,
                 "exposure": 0, "normalize": false, "samples": [[a, b], ...]}, ...],
     "surfaces": [{"name": "Floor", "objectId": 1 (or "cryptomatte": "Floor"), "baseColor": [...],
                   "reflectivity": 0.3, "r0": 0.04, "shininess": 40, "normalMap": "maps/x.png"}, ...],
     "beauty": "beauty.exr" (optional, W x H RGB)}

Paths are relative to the description file. Positions become camera-relative (bundle.md §8.2),
normals are turned towards the camera, and the visibility is paged with
:class:`relight.visibility.PageBuilder` from a disk-backed bit array (memory stays bounded).

Tangents from UV gradients: where there is no tangent pass, dP/du is solved from the screen-space
differences of P and UV (central where both neighbours belong to the same object, one-sided at its
edges): [dP/dx; dP/dy] = J [dP/du; dP/dv] with J = [[du/dx, dv/dx], [du/dy, dv/dy]].
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from relight.model import BundleData, Camera, GeometryBuffer, Light, Material, Surface, UVBuffer
from relight.visibility import PageBuilder

from .bsdf import PARALLEL_LIMIT, fallback_tangent

__all__ = ["import_aovs", "NAMINGS", "read_passes", "tangents_from_uv"]

NAMINGS: dict[str, dict[str, tuple[str, ...]]] = {
    "relight": {"position": ("P",), "normal": ("N",), "uv": ("UV",), "tangent": ("T",), "id": ("id",)},
    "cycles": {"position": ("Position",), "normal": ("Normal",), "uv": ("UV",), "tangent": ("Tangent",),
               "id": ("IndexOB",)},
    "arnold": {"position": ("P",), "normal": ("N",), "uv": ("uv", "UV"), "tangent": ("dPdu", "Tangent"),
               "id": ("ID", "id")},
    "redshift": {"position": ("P",), "normal": ("N",), "uv": ("UV",), "tangent": ("Tangent", "T"),
                 "id": ("ObjectID",)},
}
_VEC3 = (("X", "Y", "Z"), ("R", "G", "B"), ("x", "y", "z"), ("r", "g", "b"))
_VEC2 = (("U", "V"), ("X", "Y"), ("R", "G"), ("u", "v"), ("x", "y"), ("r", "g"))
_SCALAR = ("", "X", "R", "V", "x", "r", "id")
#: Rings of neighbours searched for a tangent where the UV-gradient solve is singular.
_TANGENT_FILL_RINGS = 3
_MASK_NAME = re.compile(r"^(?P<light>.+)_(?P<k>\d+)\.(?P<ext>png|exr)$", re.IGNORECASE)


def _fail(path: str | os.PathLike, what: str, fix: str | None = None) -> ValueError:
    return ValueError(f"{path}: {what}" + (f" ({fix})" if fix else ""))


def _read_exr(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    import OpenEXR

    try:
        f = OpenEXR.File(str(path), separate_channels=True)
        ch = {name: np.asarray(c.pixels) for name, c in f.channels().items()}
        return ch, dict(f.header())
    except FileNotFoundError:
        raise _fail(path, "file not found") from None
    except Exception as e:  # the binding raises RuntimeError on unreadable files
        raise _fail(path, f"not a readable OpenEXR file: {e}") from None


def _split(name: str) -> tuple[str, str]:
    parts = name.split(".")
    if len(parts) == 1:
        return parts[0], ""
    return parts[-2], parts[-1]


def _find(channels: dict[str, np.ndarray], names: tuple[str, ...], comps) -> np.ndarray | None:
    by_pass: dict[str, dict[str, np.ndarray]] = {}
    for full, arr in channels.items():
        p, c = _split(full)
        by_pass.setdefault(p, {})[c] = arr
    for n in names:
        got = by_pass.get(n)
        if not got:
            continue
        for combo in comps:
            if isinstance(combo, str):
                if combo in got:
                    return got[combo][..., None].astype(np.float64)
            elif all(c in got for c in combo):
                return np.stack([got[c].astype(np.float64) for c in combo], -1)
    return None


def read_passes(path: str | os.PathLike, naming: str = "auto") -> dict[str, np.ndarray]:
    """Read a passes EXR: position, normal [Hs, Ws, 3], uv [Hs, Ws, 2], optional tangent, and either
    ``id`` (int64 [Hs, Ws]) or ``crypto`` (uint32 hash ids [Hs, Ws]) with ``crypto_manifest``."""
    p = Path(path)
    channels, header = _read_exr(p)
    order = list(NAMINGS) if naming == "auto" else [naming]
    if naming != "auto" and naming not in NAMINGS:
        raise ValueError(f"unknown pass naming {naming!r}; use auto or one of {', '.join(NAMINGS)}")
    for conv in order:
        n = NAMINGS[conv]
        pos = _find(channels, n["position"], _VEC3)
        nrm = _find(channels, n["normal"], _VEC3)
        uv = _find(channels, n["uv"], _VEC2)
        if pos is None or nrm is None or uv is None:
            continue
        out = {"position": pos, "normal": nrm, "uv": uv, "naming": conv}
        t = _find(channels, n["tangent"], _VEC3)
        if t is not None:
            out["tangent"] = t
        ident = _find(channels, n["id"], _SCALAR)
        if ident is not None:
            out["id"] = np.rint(ident[..., 0]).astype(np.int64)
        else:
            crypto = _cryptomatte(channels, header, p)
            if crypto is None:
                raise _fail(p, f"no object id pass ({' or '.join(n['id'])}) and no Cryptomatte layer",
                            "render an object index pass or Cryptomatte")
            out["crypto"], out["crypto_manifest"] = crypto
        return out
    raise _fail(p, f"no position, normal and UV passes found with naming {naming!r}; channels: "
                f"{', '.join(sorted(channels)[:40])}", "see relight_tools/aovs.py for the pass names")


def _cryptomatte(channels: dict[str, np.ndarray], header: dict, path: Path):
    names = {k.split("/")[1]: v for k, v in header.items() if k.startswith("cryptomatte/") and k.endswith("/name")}
    if not names:
        return None
    key, layer = sorted(names.items())[0]
    raw = header.get(f"cryptomatte/{key}/manifest", "{}")
    try:
        manifest = json.loads(raw if isinstance(raw, str) else raw.decode())
    except ValueError:
        raise _fail(path, f"Cryptomatte layer {layer!r} has an unreadable manifest") from None
    ranks = []
    for level in range(0, 100):
        suffix = f"{level:02d}"
        cs = [f"{layer}{suffix}.{c}" for c in "RGBA"]
        if not all(c in channels for c in cs):
            break
        ranks.append((channels[cs[0]], channels[cs[1]]))
        ranks.append((channels[cs[2]], channels[cs[3]]))
    if not ranks:
        raise _fail(path, f"Cryptomatte layer {layer!r} has no {layer}00.R/G/B/A channels")
    best_cov = np.full(ranks[0][0].shape, -1.0)
    best_id = np.zeros(ranks[0][0].shape, np.uint32)
    for ids, cov in ranks:
        better = cov > best_cov
        best_cov = np.where(better, cov, best_cov)
        best_id = np.where(better, np.ascontiguousarray(ids, np.float32).view(np.uint32), best_id)
    best_id[best_cov <= 0] = 0
    return best_id, {name: int(h, 16) for name, h in manifest.items()}


def tangents_from_uv(P: np.ndarray, uv: np.ndarray, ident: np.ndarray) -> np.ndarray:
    """dP/du directions float64 [Hs, Ws, 3] from screen-space differences (module docstring); rows
    and columns where the solve is singular get NaN (the caller falls back)."""
    def diff(a: np.ndarray, axis: int) -> np.ndarray:
        fwd = np.roll(a, -1, axis)
        bwd = np.roll(a, 1, axis)
        idf, idb = np.roll(ident, -1, axis), np.roll(ident, 1, axis)
        n = a.shape[axis]
        idx = np.arange(n)
        edge_f = (idx == n - 1).reshape([-1 if k == axis else 1 for k in range(a.ndim - 1)])
        edge_b = (idx == 0).reshape([-1 if k == axis else 1 for k in range(a.ndim - 1)])
        ok_f = (idf == ident) & ~edge_f
        ok_b = (idb == ident) & ~edge_b
        both = ok_f & ok_b
        d = np.where(both[..., None], (fwd - bwd) / 2, 0.0)
        d = np.where((ok_f & ~ok_b)[..., None], fwd - a, d)
        d = np.where((ok_b & ~ok_f)[..., None], a - bwd, d)
        return np.where((ok_f | ok_b)[..., None], d, np.nan)

    dPx, dPy = diff(P, 1), diff(P, 0)
    dUx, dUy = diff(uv, 1), diff(uv, 0)
    det = dUx[..., 0] * dUy[..., 1] - dUx[..., 1] * dUy[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        dpdu = (dUy[..., 1, None] * dPx - dUx[..., 1, None] * dPy) / det[..., None]
        dpdu = dpdu / np.linalg.norm(dpdu, axis=-1, keepdims=True)
    # isolated subsamples (no same-object neighbour along an axis) take the mean direction of their
    # solved same-object neighbours, a few rings out
    for _ in range(_TANGENT_FILL_RINGS):
        bad = ~np.isfinite(dpdu).all(-1) & (ident != 0)
        if not bad.any():
            break
        acc = np.zeros_like(dpdu)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                nb = np.roll(np.roll(dpdu, dy, 0), dx, 1)
                same = (np.roll(np.roll(ident, dy, 0), dx, 1) == ident) & np.isfinite(nb).all(-1)
                acc += np.where(same[..., None], nb, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            fill = acc / np.linalg.norm(acc, axis=-1, keepdims=True)
        dpdu = np.where(bad[..., None] & np.isfinite(fill).all(-1, keepdims=True), fill, dpdu)
    return dpdu


def _load_mask(path: Path, shape: tuple[int, int]) -> np.ndarray:
    if path.suffix.lower() == ".exr":
        ch, _ = _read_exr(path)
        first = next((ch[c] for c in ("R", "Y", "V") if c in ch), None)
        if first is None:
            first = ch[sorted(ch)[0]]
        m = first.astype(np.float64) > 0.5
    else:
        from relight.maps import load_image

        px = load_image(path.read_bytes(), path.name)[..., 0]
        full = 255 if px.dtype == np.uint8 else 65535
        m = px.astype(np.int64) * 2 > full
    if m.shape != shape:
        raise _fail(path, f"shadow mask is {m.shape[1]}x{m.shape[0]}, expected {shape[1]}x{shape[0]} "
                    "(the geometry resolution)")
    return m


def _matrix(d: dict, key: str, where: str) -> np.ndarray:
    m = np.asarray(d.get(key), dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise ValueError(f"{where}: '{key}' must be a finite 4x4 matrix (rows of 4 numbers)")
    return m


def import_aovs(passes: str | os.PathLike, shadows: str | os.PathLike, description: str | os.PathLike,
                out: str | os.PathLike, page_size: int = 32, naming: str = "auto", overwrite: bool = False,
                progress: bool = True, validate: bool = True) -> Path:
    """Build and write a bundle from DCC passes (module docstring); returns its path."""
    desc_path = Path(description).resolve()
    try:
        desc = json.loads(desc_path.read_text())
    except FileNotFoundError:
        raise _fail(desc_path, "description not found") from None
    except ValueError as e:
        raise _fail(desc_path, f"not JSON: {e}") from None
    base = desc_path.parent
    where = str(desc_path)
    try:
        W, H = (int(v) for v in desc["resolution"])
        sg = int(desc.get("ssGeometry", 1))
    except (KeyError, TypeError, ValueError):
        raise _fail(desc_path, "needs 'resolution': [W, H] and optionally 'ssGeometry'") from None
    if not 1 <= page_size <= 1024:
        raise ValueError(f"page size must be in 1..1024, got {page_size}")
    ps = read_passes(passes, naming)
    hs, ws = H * sg, W * sg
    if ps["position"].shape[:2] != (hs, ws):
        raise _fail(passes, f"passes are {ps['position'].shape[1]}x{ps['position'].shape[0]}, expected "
                    f"{ws}x{hs} (resolution x ssGeometry)")

    cam_d = desc.get("camera") or {}
    cam = Camera(transform=_matrix(cam_d, "matrix", f"{where} camera"),
                 focal_length=float(cam_d.get("focalLength", 50.0)),
                 horizontal_aperture=float(cam_d.get("horizontalAperture", 36.0)),
                 vertical_aperture=float(cam_d.get("verticalAperture", 36.0 * H / W)))
    c = cam.position

    # surfaces and ids
    srf_d = desc.get("surfaces") or []
    if not srf_d:
        raise _fail(desc_path, "no 'surfaces'", "list the re-shadable surfaces with their objectId")
    sid = np.zeros((hs, ws), np.uint32)
    surfaces: list[Surface] = []
    maps: dict[str, bytes] = {}
    look_s: dict[str, dict] = {}
    for k, s in enumerate(srf_d, start=1):
        name = s.get("name")
        if not name:
            raise _fail(desc_path, f"surface #{k} has no name")
        if "id" in ps:
            if "objectId" not in s:
                raise _fail(desc_path, f"surface {name!r} needs 'objectId' (the passes have an id pass)")
            sel = ps["id"] == int(s["objectId"])
        else:
            cname = s.get("cryptomatte", name)
            if cname not in ps["crypto_manifest"]:
                raise _fail(passes, f"Cryptomatte manifest has no object {cname!r} for surface {name!r}",
                            f"objects: {', '.join(sorted(ps['crypto_manifest']))}")
            sel = ps["crypto"] == np.uint32(ps["crypto_manifest"][cname])
        sid[sel] = k
        mat = Material(tuple(float(v) for v in s.get("baseColor", (0.8, 0.8, 0.8))), float(s.get("reflectivity", 0.0)),
                       float(s.get("r0", 0.04)), float(s.get("shininess", 0.0)))
        nm = hm = None
        for key in ("normalMap", "heightMap"):
            if s.get(key):
                src = (base / s[key]).resolve()
                if not src.exists():
                    raise _fail(desc_path, f"surface {name!r}: {key} {s[key]!r} not found")
                rel = f"maps/{src.name}"
                maps[rel] = src.read_bytes()
                nm, hm = (rel, hm) if key == "normalMap" else (nm, rel)
        surfaces.append(Surface(name, k, mat, nm, hm, float(s.get("heightScale", 1.0))))
        look_s[name] = {"baseColor": list(mat.base_color), "reflectivity": mat.reflectivity, "r0": mat.r0,
                        "shininess": mat.shininess, "normalMap": nm, "heightMap": hm}
    cov = sid != 0

    # geometry
    Pw = ps["position"]
    wo = c - Pw
    wo /= np.maximum(np.linalg.norm(wo, axis=-1, keepdims=True), 1e-300)
    nl = np.linalg.norm(ps["normal"], axis=-1, keepdims=True)
    N = ps["normal"] / np.where(nl > 0, nl, 1.0)
    N = np.where(((N * wo).sum(-1) < 0)[..., None], -N, N)
    if "tangent" in ps:
        T = ps["tangent"]
    else:
        T = tangents_from_uv(Pw, ps["uv"], sid.astype(np.int64))
    tl = np.linalg.norm(T, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        T = T / tl
    ok = np.isfinite(T).all(-1) & (np.abs((np.nan_to_num(T) * N).sum(-1)) <= PARALLEL_LIMIT)
    safeN = np.where(np.linalg.norm(N, axis=-1, keepdims=True) > 0, N, np.array([0.0, 0.0, 1.0]))
    T = np.where(ok[..., None], np.nan_to_num(T), fallback_tangent(safeN))
    m3 = cov[..., None]
    geometry = GeometryBuffer(np.where(m3, Pw - c, 0).astype(np.float32), np.where(m3, N, 0).astype(np.float32),
                              np.where(m3, T, 0).astype(np.float32), sid)
    uvbuf = UVBuffer(np.where(m3, ps["uv"], 0).astype(np.float32), sid.copy())

    # lights and visibility
    lights: list[Light] = []
    for i, ld in enumerate(desc.get("lights") or []):
        lw = f"{where} light #{i}"
        smp = np.asarray(ld.get("samples"), np.float64)
        if smp.ndim != 2 or smp.shape[1] != 2 or len(smp) < 1:
            raise ValueError(f"{lw}: 'samples' must be a list of [a, b] pairs (at least one)")
        lights.append(Light(name=str(ld.get("name", f"Light{i}")), shape=ld.get("shape", "disk"),
                            transform=_matrix(ld, "matrix", lw), samples=smp, radius=float(ld.get("radius", 0.5)),
                            width=float(ld.get("width", 1.0)), height=float(ld.get("height", 1.0)),
                            color=tuple(float(v) for v in ld.get("color", (1, 1, 1))),
                            intensity=float(ld.get("intensity", 1.0)), exposure=float(ld.get("exposure", 0.0)),
                            normalize=bool(ld.get("normalize", False)), index=i))
    if not lights:
        raise _fail(desc_path, "no 'lights'")
    masks = _index_masks(Path(shadows), lights)
    P = page_size
    pages = (-(-ws // P), -(-hs // P))
    vis = []
    total = sum(l.num_samples for l in lights)
    with tempfile.TemporaryDirectory(prefix="relight-import-") as tmp, \
            tqdm(total=total, desc="shadow masks", unit="mask", disable=not progress, leave=False) as bar:
        for light in lights:
            words = np.memmap(os.path.join(tmp, f"{light.index}.bits"), dtype=np.uint32, mode="w+",
                              shape=(hs, ws, light.num_words))
            for k in range(light.num_samples):
                m = _load_mask(masks[light.name][k], (hs, ws)) & cov
                words[..., k // 32] |= (m.astype(np.uint32) << np.uint32(k % 32))
                bar.update(1)
            b = PageBuilder(light.num_samples, pages, P)
            for py in range(pages[1]):
                for px in range(pages[0]):
                    sl = (slice(py * P, (py + 1) * P), slice(px * P, (px + 1) * P))
                    b.add_page(px, py, np.asarray(words[sl]), cov[sl])
            vis.append(b.finish())
            del words

    beauty = base_look = None
    if desc.get("beauty"):
        from .compare import read_rgb_exr

        beauty = read_rgb_exr(base / desc["beauty"])
        if beauty.shape != (H, W, 3):
            raise _fail(base / desc["beauty"], f"beauty is {beauty.shape[1]}x{beauty.shape[0]}, expected {W}x{H}")
        base_look = {"relightLook": "1.0", "surfaces": look_s}
    data = BundleData(camera=cam, lights=lights, surfaces=surfaces, resolution=(W, H), ss_geometry=sg, ss_uv=sg,
                      page_size=P, geometry=geometry, uv=uvbuf, visibility=vis, beauty=beauty, base_look=base_look,
                      maps=maps)
    from relight.writer import write_bundle

    path = write_bundle(out, data, overwrite=overwrite)
    if validate:
        from relight.validate import validate as run_validate

        rep = run_validate(path)
        if not rep.ok:
            raise ValueError(f"{path}: the imported bundle does not validate:\n{rep.to_text()}")
    return Path(path)


def _index_masks(folder: Path, lights: list[Light]) -> dict[str, dict[int, Path]]:
    if not folder.is_dir():
        raise _fail(folder, "shadow mask folder not found")
    found: dict[str, dict[int, Path]] = {}
    for p in folder.iterdir():
        m = _MASK_NAME.match(p.name)
        if m:
            found.setdefault(m.group("light"), {})[int(m.group("k"))] = p
    for light in lights:
        have = found.get(light.name, {})
        missing = [k for k in range(light.num_samples) if k not in have]
        if missing:
            raise _fail(folder, f"light {light.name!r} has {light.num_samples} samples but no mask for sample(s) "
                        f"{missing[:5]}{'...' if len(missing) > 5 else ''}",
                        f"expected files {light.name}_<k>.png or .exr")
    return found
