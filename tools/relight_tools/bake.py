"""``relight bake``: a Mitsuba 3 scene → a Relight Bundle.

Stages (each with a progress bar):

1. **Scene** (:func:`relight_tools.scene.load_scene`): camera, area lights → UsdLux lights,
   re-shadable shapes → surfaces 1..n with their default material (their BSDF is replaced by the
   spec's ``relight`` BSDF of that material, so the beauty uses the spec's shading model there).
2. **Light samples**: stratified per light (:mod:`relight_tools.sampling`).
3. **UV G-buffer** at ``ssUV`` (only when it differs from ``ssGeometry``).
4. **Geometry G-buffer and visibility**, band by band of page rows at ``ssGeometry``: positions,
   shading and geometric normals, UVs, dP/du and shape ids from the ``aov`` integrator; then for every
   covered subsample and every sample of every light a Mitsuba ``ray_test``; the bits are packed and
   handed to :class:`relight.visibility.PageBuilder` page by page, so only the mixed pages are kept.
5. **Beauty**: path tracing (``path`` integrator, box filter) at the final resolution, with the
   scene's own integrator ``max_depth`` and ``rr_depth`` unless ``max_depth`` is given.
6. **Indirect terms** (``composite:indirect``, spec/indirect.md; with a beauty, on by default): the
   indirect irradiance at every covered geometry subsample split by the re-shadable surfaces the
   light bounced off (:mod:`relight_tools.indirect`), band by band, averaged per pixel.
7. **Write** with :func:`relight.write_bundle` and **validate** with :func:`relight.validate`.

*Why indirect is on by default with a beauty:* delta mode keeps the beauty's indirect light with the
base look's colours; for a diffuse colour change of the walls that is far off the path-traced truth
in a closed room (curved-tiny, walls grey -> blue: +151 % on the walls), and the default terms take
most of it away (+10 %; measured by :mod:`relight_tools.indirect_study`, spec/indirect.md §5). They
cost about as much bake time as a beauty of the same samples per pixel and about as many bytes as
the UV G-buffer; ``--no-indirect`` leaves them out (the bundle is then exactly a 1.1 delta bundle).

Self-shadowing offset: a shadow ray starts at the subsample's world position moved along the
camera-facing *geometric* normal by :func:`shadow_offset` = ``SHADOW_OFFSET_REL * (1 + max|p|)``
world units and stops the same relative distance before the light sample. The G-buffer position is
Mitsuba's float32 hit point, so the ray origin carries ~1 float32 ulp of error (~6e-8 relative);
Mitsuba's own ``spawn_ray`` offsets by ~5e-6 relative (``RayEpsilon``). 1e-5 relative (0.04 mm at
3 m) is ~170 ulps, clear of rounding acne, and still far below any gap a scene models (contact
shadows under objects standing *on* a surface are lost only within that distance).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from relight.model import BundleData, GeometryBuffer, Material, Surface, UVBuffer
from relight.visibility import PageBuilder, pack_bits

from .bsdf import PARALLEL_LIMIT, fallback_tangent
from .indirect import (
    DEFAULT_FOLD, DEFAULT_ORDER, DEFAULT_SPP, FOLDS, IndirectTracer, bake_indirect, bounce_cap, bundle_scheme,
    scene_depths,
)
from .render import AovRenderer, RAYS_PER_LAUNCH, ray_test_pairs, render_image
from .sampling import light_samples
from .scene import SceneError, SceneInfo, load_scene

__all__ = [
    "BakeOptions",
    "BakeResult",
    "bake",
    "shadow_offset",
    "shadow_origins",
    "parse_samples",
    "parse_precision",
    "SHADOW_OFFSET_REL",
    "GEOMETRY_AOVS",
    "covered_geometry",
    "band_frame",
]

#: Relative shadow-ray offset (see the module docstring for the derivation).
SHADOW_OFFSET_REL = 1e-5
GEOMETRY_AOVS = "p:position,n:sh_normal,g:geo_normal,uv:uv,t:dp_du,s:shape_index"
UV_AOVS = "uv:uv,s:shape_index"
#: Subsamples per G-buffer band render (the band is a whole number of page rows).
_SUBSAMPLES_PER_BAND = 1 << 20


def shadow_offset(p: np.ndarray) -> np.ndarray:
    """Offset distance float64 [...] for world points float64 [..., 3]."""
    return SHADOW_OFFSET_REL * (1.0 + np.abs(p).max(axis=-1))


def shadow_origins(p: np.ndarray, n_geo: np.ndarray) -> np.ndarray:
    """Shadow-ray origins float64 [..., 3]: world hit points p moved along their camera-facing unit
    geometric normals n_geo by :func:`shadow_offset`."""
    return p + shadow_offset(p)[..., None] * n_geo


@dataclass
class BakeOptions:
    """Bake settings. ``samples``: per light name, with key ``"*"`` as the default for the others."""

    samples: dict[str, int] = field(default_factory=lambda: {"*": 64})
    ss_geometry: int = 2
    ss_uv: int = 4
    page_size: int = 32
    precision: dict[str, str] = field(default_factory=lambda: {"position": "float", "normal": "half",
                                                               "tangent": "half", "uv": "float"})
    beauty_spp: int = 256
    #: Path length of the beauty and the indirect terms, Mitsuba's meaning (-1 unbounded); None: the
    #: scene's own integrator's max_depth (and its rr_depth).
    max_depth: int | None = None
    #: Indirect terms (composite:indirect); None: on when a beauty is baked.
    indirect: bool | None = None
    #: Hemisphere paths per pixel of the indirect terms, and their order (largest total degree).
    indirect_spp: int = DEFAULT_SPP
    indirect_order: int = DEFAULT_ORDER
    #: How paths with more re-shadable bounces than the order are folded (relight_tools.indirect.FOLDS).
    indirect_fold: str = DEFAULT_FOLD
    #: Largest total degree of a term with the fold "last"; None: the most bounces a path of the
    #: depth makes (max_depth - 2). 3 stores 13 instead of 25 terms for 4 surfaces at order 1 for
    #: about half a point of bias more (spec/indirect.md §5).
    indirect_cap: int | None = None
    seed: int = 0
    progress: bool = True
    validate: bool = True


@dataclass
class BakeResult:
    path: Path
    timings: dict[str, float]
    mixed_pages: dict[str, int]
    rays: int
    warnings: list[str]
    #: The path length used (the scene's unless BakeOptions.max_depth was given; -1 unbounded).
    max_depth: int = 0
    #: Number of indirect terms stored (0: no composite:indirect).
    indirect_terms: int = 0


def parse_samples(text: str) -> dict[str, int]:
    """``"64"`` or ``"64,Window=256"`` or ``"CeilingLight=128"`` → {"*": default, name: n}."""
    out: dict[str, int] = {"*": 64}
    for part in [p.strip() for p in text.split(",") if p.strip()]:
        key, _, val = part.rpartition("=")
        try:
            n = int(val)
        except ValueError:
            raise ValueError(f"--samples: {part!r} is not COUNT or LIGHT=COUNT") from None
        if n < 1:
            raise ValueError(f"--samples: {part!r}: a light needs at least 1 sample")
        out[key or "*"] = n
    return out


def parse_precision(text: str) -> dict[str, str]:
    """``"float"`` (all float), ``"half"`` (normal and tangent half), or ``"normal=half,position=float"``."""
    out = {"position": "float", "normal": "half", "tangent": "half", "uv": "float"}
    t = text.strip()
    if t == "float":
        return {k: "float" for k in out}
    if t == "half":
        return out
    for part in [p.strip() for p in t.split(",") if p.strip()]:
        key, _, val = part.partition("=")
        if key not in ("position", "normal", "tangent", "uv") or val not in ("float", "half"):
            raise ValueError(f"--precision: {part!r}: use position|normal|tangent=float|half")
        if key == "uv" and val != "float":
            raise ValueError("--precision: UVs are always float (spec RB-GB-010)")
        out[key] = val
    return out


def _check_options(o: BakeOptions) -> None:
    for name, v, lo, hi in (("ss_geometry", o.ss_geometry, 1, 16), ("ss_uv", o.ss_uv, 1, 16),
                            ("page_size", o.page_size, 1, 1024)):
        if not isinstance(v, int) or not lo <= v <= hi:
            raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {v!r}")
    if max(o.ss_geometry, o.ss_uv) % min(o.ss_geometry, o.ss_uv):
        raise ValueError(f"the smaller of ss_geometry={o.ss_geometry} and ss_uv={o.ss_uv} must divide the larger")
    if o.beauty_spp < 0 or (o.max_depth is not None and o.max_depth != -1 and o.max_depth < 1):
        raise ValueError("beauty_spp must be >= 0 and max_depth -1 (unbounded) or >= 1")
    if o.indirect and o.beauty_spp == 0:
        raise ValueError("indirect terms need a beauty (composite:indirect requires composite:delta): "
                         "give beauty_spp > 0 or turn indirect off")
    if o.indirect_spp < 1 or o.indirect_order < 0:
        raise ValueError("indirect_spp must be >= 1 and indirect_order >= 0")
    if o.indirect_cap is not None and o.indirect_cap < o.indirect_order:
        raise ValueError(f"indirect_cap {o.indirect_cap} must be >= indirect_order {o.indirect_order}")
    if o.indirect_fold not in FOLDS:
        raise ValueError(f"indirect_fold {o.indirect_fold!r}: use one of {', '.join(FOLDS)}")


def covered_geometry(sid_g: np.ndarray, sid_u: np.ndarray, rows: tuple[int, int], sg: int, su: int) -> np.ndarray:
    """Spec coverage (bundle.md §8.5) of geometry subsample rows [r0, r1): bool [r1 - r0, Ws]. A
    geometry subsample is covered iff some shading subsample that uses it has equal nonzero ids."""
    r0, r1 = rows
    S = max(sg, su)
    f = S // sg  # shading subsamples per geometry subsample and axis
    g = sid_g[r0:r1]
    hs, ws = g.shape
    cov = np.zeros((hs, ws), dtype=bool)
    gi = np.arange(r0, r1)
    gj = np.arange(ws)
    for a in range(f):
        for b in range(f):
            ui = ((gi * f + a) * su) // S
            uj = ((gj * f + b) * su) // S
            cov |= (g != 0) & (sid_u[np.ix_(ui, uj)] == g)
    return cov


def bake(scene_path: str | os.PathLike, surfaces: list[str], out: str | os.PathLike,
         options: BakeOptions | None = None, base_look: str | os.PathLike | None = None,
         overwrite: bool = False) -> BakeResult:
    """Bake ``scene_path`` into a bundle directory ``out``; see the module docstring."""
    o = options or BakeOptions()
    _check_options(o)
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    over, look_dir = _read_base_look(base_look)
    info = load_scene(scene_path, surfaces, over, look_dir)
    from .mitsuba_env import mitsuba

    mi = mitsuba()
    unknown = sorted(set(o.samples) - {"*"} - {l.name for l in info.lights} - {l.shape_id for l in info.lights})
    if unknown:
        raise SceneError(info.path, None, f"--samples names unknown lights {unknown}",
                         f"lights: {', '.join(l.name for l in info.lights)}")
    times["scene"] = time.perf_counter() - t0

    rng = np.random.default_rng(o.seed)
    lights = []
    for i, sl in enumerate(info.lights):
        n = o.samples.get(sl.name, o.samples.get(sl.shape_id, o.samples["*"]))
        smp = light_samples(sl.kind, n, rng, radius=sl.radius, width=sl.width, height=sl.height)
        # relight:samples is float2[]: trace towards the float32 values the bundle will hold
        smp = smp.astype(np.float32).astype(np.float64)
        lights.append(sl.to_relight(smp, i))

    W, H = info.camera.width, info.camera.height
    sg, su, P = o.ss_geometry, o.ss_uv, o.page_size
    cam = info.camera.to_relight()
    c = info.camera.position
    by_reg = {s.registry_id: s.surface_id for s in info.surfaces}

    # --- UV buffer (own pass only at a different rate)
    t = time.perf_counter()
    hu, wu = H * su, W * su
    uv_buf = np.zeros((hu, wu, 2), np.float32)
    sid_u = np.zeros((hu, wu), np.uint32)
    if su != sg:
        rend = AovRenderer(mi, info.scene, info.camera, su, UV_AOVS)
        band = max(1, _SUBSAMPLES_PER_BAND // wu)
        for r0 in tqdm(range(0, hu, band), desc="uv g-buffer", unit="band", disable=not o.progress, leave=False):
            r1 = min(hu, r0 + band)
            a = rend.rows(r0, r1)
            sid = _surface_ids(a["s"][..., 0], by_reg)
            sid_u[r0:r1] = sid
            uv_buf[r0:r1] = np.where((sid != 0)[..., None], a["uv"], 0.0)
    times["uv"] = time.perf_counter() - t

    # --- geometry + visibility
    t = time.perf_counter()
    hg, wg = H * sg, W * sg
    Pbuf = np.zeros((hg, wg, 3), np.float32)
    Nbuf = np.zeros((hg, wg, 3), np.float32)
    Tbuf = np.zeros((hg, wg, 3), np.float32)
    sid_g = np.zeros((hg, wg), np.uint32)
    pages = (-(-wg // P), -(-hg // P))
    builders = [PageBuilder(l.num_samples, pages, P) for l in lights]
    ys = [(l.transform @ np.c_[l.samples, np.zeros(l.num_samples), np.ones(l.num_samples)].T).T[:, :3]
          for l in lights]
    y_off = [float(shadow_offset(y).max()) for y in ys]
    rend = AovRenderer(mi, info.scene, info.camera, sg, GEOMETRY_AOVS)
    band_pages = max(1, _SUBSAMPLES_PER_BAND // (wg * P))
    rays = 0
    n_total_pages = pages[0] * pages[1]
    bar = tqdm(total=n_total_pages * len(lights), desc="g-buffer + visibility", unit="page",
               disable=not o.progress, leave=False)
    for py0 in range(0, pages[1], band_pages):
        r0, r1 = py0 * P, min(hg, (py0 + band_pages) * P)
        a = rend.rows(r0, r1)
        p_w, N, ng, sid = band_frame(a, c, by_reg)
        T = _tangents(a["t"].astype(np.float64), N)
        if su == sg:
            sid_u[r0:r1] = sid
            uv_buf[r0:r1] = np.where((sid != 0)[..., None], a["uv"], 0.0)
        m = (sid != 0)[..., None]
        sid_g[r0:r1] = sid
        Pbuf[r0:r1] = np.where(m, p_w - c, 0.0)
        Nbuf[r0:r1] = np.where(m, N, 0.0)
        Tbuf[r0:r1] = np.where(m, T, 0.0)
        cov = covered_geometry(sid_g, sid_u, (r0, r1), sg, su)
        origins = shadow_origins(p_w, ng)
        for li in range(len(lights)):
            rays += _trace_band(mi, info, builders[li], origins, cov, ys[li], y_off[li], (r0, r1), P, pages[0], bar)
    bar.close()
    times["gbuffer_visibility"] = time.perf_counter() - t

    # --- beauty
    t = time.perf_counter()
    max_depth, rr_depth = scene_depths(info)
    if o.max_depth is not None:
        max_depth = o.max_depth
    beauty = None
    if o.beauty_spp > 0:
        integ = mi.load_dict({"type": "path", "max_depth": int(max_depth), "rr_depth": int(rr_depth)})
        beauty = render_image(mi, info.scene, info.camera, integ, o.beauty_spp, o.seed, o.progress,
                              "beauty").astype(np.float32)
    times["beauty"] = time.perf_counter() - t

    # --- indirect terms (spec/indirect.md), band by band of whole pixel rows
    indirect = None
    if o.beauty_spp > 0 and o.indirect is not False:
        t = time.perf_counter()
        ids = sorted(s.surface_id for s in info.surfaces)
        cap = max(o.indirect_order, bounce_cap(max_depth) if o.indirect_cap is None else o.indirect_cap)
        tracer = IndirectTracer(mi, info, bundle_scheme(ids, o.indirect_order, o.indirect_fold, cap), max_depth,
                                rr_depth)
        rend = AovRenderer(mi, info.scene, info.camera, sg, "p:position,n:sh_normal,g:geo_normal,s:shape_index")

        def band(r0: int, r1: int):
            p_w, n_sh, n_g, sid = band_frame(rend.rows(r0, r1), c, by_reg)
            return p_w, n_sh, n_g, sid, shadow_offset(p_w)

        indirect = bake_indirect(band, (W, H), sg, tracer, o.indirect_spp, o.seed, o.progress)
        times["indirect"] = time.perf_counter() - t

    # --- surfaces, maps, base look
    t = time.perf_counter()
    maps: dict[str, bytes] = {}
    map_names: dict[str, str] = {}
    srfs: list[Surface] = []
    look_surfaces: dict[str, dict] = {}
    for s in info.surfaces:
        m = s.material
        nm = _bundle_map(m.normal_map, maps, map_names)
        hm = _bundle_map(m.height_map, maps, map_names)
        srfs.append(Surface(s.name, s.surface_id, Material(tuple(m.base_color), m.reflectivity, m.r0, m.shininess,
                                                           m.energy_compensation),
                            normal_map=nm, height_map=hm, height_scale=m.height_scale))
        entry: dict = {"baseColor": [float(v) for v in m.base_color], "reflectivity": float(m.reflectivity),
                       "r0": float(m.r0), "shininess": float(m.shininess), "normalMap": nm, "heightMap": hm}
        if hm:
            entry["heightScale"] = float(m.height_scale)
        if m.energy_compensation:
            entry["energyCompensation"] = True
        if m.uv_scale != (1.0, 1.0) or m.uv_rotation_deg != 0.0 or m.uv_offset != (0.0, 0.0):
            entry["uvTransform"] = {"scale": list(m.uv_scale), "rotationDeg": m.uv_rotation_deg,
                                    "offset": list(m.uv_offset)}
        look_surfaces[s.name] = entry
    base = None
    if beauty is not None:
        base = {"relightLook": "1.0", "surfaces": look_surfaces,
                "lights": {l.name: {"colorMultiplier": [1.0, 1.0, 1.0], "intensityMultiplier": 1.0} for l in lights}}
    data = BundleData(
        camera=cam, lights=lights, surfaces=srfs, resolution=(W, H), ss_geometry=sg, ss_uv=su, page_size=P,
        geometry=GeometryBuffer(Pbuf, Nbuf, Tbuf, sid_g), uv=UVBuffer(uv_buf, sid_u),
        visibility=[b.finish() for b in builders], precision=dict(o.precision), beauty=beauty, base_look=base,
        maps=maps, meters_per_unit=1.0, up_axis="Y", indirect=indirect,
    )
    from relight.writer import write_bundle

    path = write_bundle(out, data, overwrite=overwrite)
    times["write"] = time.perf_counter() - t
    warnings: list[str] = []
    if o.validate:
        t = time.perf_counter()
        from relight.validate import validate

        rep = validate(path)
        if not rep.ok:
            raise RuntimeError("the baked bundle does not validate (a converter bug):\n" + rep.to_text())
        warnings = [str(f) for f in rep.warnings]
        times["validate"] = time.perf_counter() - t
    times["total"] = time.perf_counter() - t0
    mixed = {l.name: int(v.pool.shape[0]) for l, v in zip(lights, data.visibility)}
    return BakeResult(Path(path), times, mixed, rays, warnings, max_depth,
                      len(indirect.terms) if indirect is not None else 0)


def _read_base_look(path: str | os.PathLike | None) -> tuple[dict | None, str | None]:
    if path is None:
        return None, None
    from .reference import read_look

    doc = read_look(path)
    p = os.path.abspath(os.fspath(path))
    if doc.get("lights"):
        raise ValueError(f"{p}: a base look for a bake may not set light multipliers (the beauty is rendered with "
                         "the scene's radiance); scale the emitters in the scene instead")
    return dict(doc.get("surfaces") or {}), os.path.dirname(p)


def band_frame(a: dict[str, np.ndarray], c: np.ndarray, by_reg: dict[int, int]):
    """From one band of the ``aov`` pass: world points float64 [h, w, 3], the camera-facing unit shading
    normal N and geometric normal (float64 [h, w, 3]) and the surface ids uint32 [h, w]."""
    p_w = a["p"].astype(np.float64)
    sid = _surface_ids(a["s"][..., 0], by_reg)
    wo = c - p_w
    wo /= np.maximum(np.linalg.norm(wo, axis=-1, keepdims=True), 1e-300)
    n_sh = a["n"].astype(np.float64)
    ln = np.linalg.norm(n_sh, axis=-1, keepdims=True)
    n_sh = n_sh / np.where(ln > 0, ln, 1.0)  # renormalised in float64 before rounding to storage
    flip = (n_sh * wo).sum(-1) < 0
    N = np.where(flip[..., None], -n_sh, n_sh)
    ng = a["g"].astype(np.float64)
    ng = np.where(((ng * wo).sum(-1) < 0)[..., None], -ng, ng)
    return p_w, N, ng, sid


def _surface_ids(shape_index: np.ndarray, by_reg: dict[int, int]) -> np.ndarray:
    reg = np.rint(shape_index).astype(np.int64)
    lut_keys = np.array(sorted(by_reg), dtype=np.int64)
    out = np.zeros(reg.shape, np.uint32)
    if lut_keys.size:
        pos = np.searchsorted(lut_keys, reg)
        pos = np.clip(pos, 0, lut_keys.size - 1)
        hit = lut_keys[pos] == reg
        vals = np.array([by_reg[k] for k in lut_keys], dtype=np.uint32)
        out[hit] = vals[pos[hit]]
    return out


def _tangents(dpdu: np.ndarray, N: np.ndarray) -> np.ndarray:
    """Unit dP/du direction; where unusable (zero, non-finite, |N.T| > PARALLEL_LIMIT) the fallback
    tangent of :func:`relight_tools.bsdf.fallback_tangent`, exactly as the relight BSDF does."""
    ln = np.linalg.norm(dpdu, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = dpdu / ln
    ok = (ln[..., 0] > 0) & np.isfinite(ln[..., 0])
    ok &= np.abs((np.where(ok[..., None], t, 0.0) * N).sum(-1)) <= PARALLEL_LIMIT
    nn = np.linalg.norm(N, axis=-1, keepdims=True)
    safe_n = np.where(nn > 0, N / np.maximum(nn, 1e-300), np.array([0.0, 0.0, 1.0]))
    return np.where(ok[..., None], np.nan_to_num(t), fallback_tangent(safe_n))


def _bundle_map(path: str | None, maps: dict[str, bytes], names: dict[str, str]) -> str | None:
    if not path:
        return None
    if path in names:
        return names[path]
    base = os.path.basename(path)
    stem, ext = os.path.splitext(base)
    rel = f"maps/{base}"
    k = 1
    while rel in maps:
        rel = f"maps/{stem}_{k}{ext}"
        k += 1
    with open(path, "rb") as f:
        maps[rel] = f.read()
    names[path] = rel
    return rel


def _trace_band(mi, info: SceneInfo, builder: PageBuilder, origins: np.ndarray, cov: np.ndarray,
                ys: np.ndarray, y_off: float, rows: tuple[int, int], P: int, pages_x: int, bar) -> int:
    """Trace one light's visibility for the covered subsamples of a band and add its pages."""
    r0, r1 = rows
    n_samples = ys.shape[0]
    words = builder.words
    py0 = r0 // P
    band_pages_y = -(-(r1 - r0) // P)
    ws = cov.shape[1]
    per_launch = max(1, RAYS_PER_LAUNCH // n_samples)
    # pages in raster order; launch once enough covered subsamples are queued
    queue: list[tuple[int, int, np.ndarray]] = []  # (px, py, flat indices into the band)
    queued = 0
    rays = 0

    def flush() -> None:
        nonlocal queue, queued, rays
        if not queue:
            return
        idx = np.concatenate([q[2] for q in queue])
        o = origins.reshape(-1, 3)[idx]
        packed = np.zeros((idx.size, words), np.uint32)
        for a in range(0, idx.size, per_launch):
            vis = ray_test_pairs(mi, info.scene, o[a:a + per_launch], ys, y_off)
            packed[a:a + per_launch] = pack_bits(vis)
        rays += idx.size * n_samples
        start = 0
        for px, py, flat in queue:
            lr0, lr1 = (py - py0) * P, min(r1 - r0, (py - py0 + 1) * P)
            c0, c1 = px * P, min(ws, (px + 1) * P)
            page = np.zeros((lr1 - lr0, c1 - c0, words), np.uint32)
            rr, cc = np.divmod(flat, ws)
            page[rr - lr0, cc - c0] = packed[start:start + flat.size]
            start += flat.size
            builder.add_page(px, py, page, cov[lr0:lr1, c0:c1])
            bar.update(1)
        queue = []
        queued = 0

    for by in range(band_pages_y):
        py = py0 + by
        lr0, lr1 = by * P, min(r1 - r0, (by + 1) * P)
        for px in range(pages_x):
            c0, c1 = px * P, min(ws, (px + 1) * P)
            sub = cov[lr0:lr1, c0:c1]
            rr, cc = np.nonzero(sub)
            flat = (rr + lr0) * ws + (cc + c0)
            queue.append((px, py, flat))
            queued += flat.size
            if queued >= per_launch:
                flush()
    flush()
    return rays


