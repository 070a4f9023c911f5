"""``validate(path)``: check every MUST (and SHOULD) rule of the spec and report all findings.

The validator never raises for a bad bundle: every problem becomes a :class:`Finding` with its rule
id, severity, location and message. It reuses the reader's loaders (collecting, not raising) and adds
the checks that need whole arrays (finiteness, unit vectors, ids, page consistency).
"""

from __future__ import annotations

import os
import zipfile

import numpy as np

from .errors import Location, Report
from .format import (
    DEFAULT_MEMORY_LIMIT, GEOMETRY_CHANNELS, HALF_EPSILON, HALF_POSITION_RATIO, MANIFEST_NAME,
    PARALLEL_LIMIT, UNIT_TOLERANCE, class_channel,
)
from .look import check_look
from .manifest import asset_path_problem, base_look_map_paths
from .limits import MAX_MAP_FILE_BYTES
from .maps import MapError, MapTooLarge, load_height_map, load_normal_map
from .model import PAGE_MIXED, Manifest
from .reader import (
    Bundle, _Ctx, _parse, check_memory, load_beauty, load_geometry, load_indirect, load_light_visibility,
    load_page_table, load_uv,
)
from .source import UsdzSource, open_source
from .visibility import unpack_bits

__all__ = ["validate", "USDZ_ALIGNMENT"]

#: Manifest errors that leave the part sizes undefined; the part checks are skipped after them.
_STRUCTURAL = frozenset({"RB-CAM-003", "RB-GB-003", "RB-VIS-008", "RB-MAN-003"})

#: USDZ requires every member's data to start at a multiple of 64 bytes (so it can be mapped).
USDZ_ALIGNMENT = 64


def validate(path: str | os.PathLike, memory_limit: int = DEFAULT_MEMORY_LIMIT) -> Report:
    """Validate a bundle directory or .usdz; returns a Report (``report.ok`` is False on errors)."""
    rep = Report(str(path))
    try:
        source = open_source(path)
    except FileNotFoundError:
        rep.add("RB-PKG-001", Location(file=str(path)), detail="not a bundle directory, bundle.usda or .usdz")
        return rep
    except Exception as e:  # corrupt zip container
        rep.add("RB-PKG-001", Location(file=str(path)), detail=f"cannot open package: {e}")
        return rep
    if isinstance(source, UsdzSource):
        _check_usdz(source, rep)
    try:
        man, base_look, found = _parse(source)
    except Exception as e:  # USD itself failing in an unexpected way is still a finding, not a crash
        rep.add("RB-PKG-001", Location(file=MANIFEST_NAME), detail=f"{type(e).__name__}: {e}")
        return rep
    rep.findings += found
    if man is None or any(f.code in _STRUCTURAL for f in found):
        return _dedupe(rep)  # sizes or factors unusable: nothing below could be checked meaningfully
    ctx = _Ctx(False, rep.findings)
    check_memory(man, memory_limit, ctx)
    if any(f.code == "RB-MEM-001" for f in rep.findings):
        return rep  # refuse before allocating anything
    look_findings = check_look(base_look, man, f"{MANIFEST_NAME}#baseLook") if base_look is not None else []
    rep.findings += look_findings
    # A base look that breaks its schema is reported once and not used by the checks below.
    b = Bundle(source, man, None if look_findings else base_look, memory_limit)
    _check_files(b, rep)
    geo = load_geometry(b, ctx)
    uv = load_uv(b, ctx)
    if geo is not None:
        _check_geometry(b, geo, rep)
    if uv is not None:
        _check_uv(b, uv, rep)
    if geo is not None:
        ids = {s.surface_id for s in man.surfaces}
        present = set(np.unique(geo.surface_id).tolist()) | (set(np.unique(uv.surface_id).tolist()) if uv is not None else set())
        for sid in sorted(ids - present):
            rep.add("RB-SRF-003", Location(file=man.files.get("geometry"), channel="surface_id"), found=sid)
    table = load_page_table(b, ctx)
    if table is not None:
        covered = (geo.surface_id != 0) if geo is not None else None
        for light in man.lights:
            vis = load_light_visibility(b, light.index, table, ctx)
            if vis is not None:
                _check_visibility(b, light, vis, covered, rep)
    beauty = load_beauty(b, ctx)
    if beauty is not None and not np.all(np.isfinite(beauty)):
        bad = ~np.isfinite(beauty).all(axis=-1)
        y, x = np.argwhere(bad)[0]
        rep.add("RB-BTY-001", Location(file=man.files["beauty"], pixel=(int(x), int(y))),
                detail=f"{int(bad.sum())} pixels are not finite, first at {(int(x), int(y))}")
    ind = load_indirect(b, ctx)
    if ind is not None and geo is not None:
        _check_indirect_coverage(b, ind, geo.surface_id, rep)
    _check_features(b, rep)
    _check_looks(b, rep)
    return _dedupe(rep)


def _dedupe(rep: Report) -> Report:
    """The same finding reached by two checks (e.g. the package and the manifest parser) once."""
    seen: set[tuple] = set()
    out = []
    for f in rep.findings:
        key = (f.code, f.message, f.location)
        if key not in seen:
            seen.add(key)
            out.append(f)
    rep.findings = out
    return rep


def _check_usdz(src: UsdzSource, rep: Report) -> None:
    infos = src.infos()
    if infos and infos[0].filename != MANIFEST_NAME:
        rep.add("RB-PKG-006", Location(file=src.root), path=infos[0].filename, detail=f"the first file must be {MANIFEST_NAME}")
    size = os.path.getsize(src.root)
    with open(src.root, "rb") as f:
        for info in infos:
            if info.compress_type != zipfile.ZIP_STORED:
                rep.add("RB-PKG-006", Location(file=info.filename), path=info.filename, detail="is compressed; usdz members must be stored")
            # A damaged central directory can point anywhere: check the offset before seeking.
            if not 0 <= info.header_offset <= size - 30:
                rep.add("RB-PKG-006", Location(file=info.filename), path=info.filename,
                        detail=f"local header offset {info.header_offset} lies outside the {size}-byte file")
                continue
            f.seek(info.header_offset + 26)
            name_len, extra_len = np.frombuffer(f.read(4), dtype="<u2")
            start = info.header_offset + 30 + int(name_len) + int(extra_len)
            if start % USDZ_ALIGNMENT:
                rep.add("RB-PKG-006", Location(file=info.filename), path=info.filename,
                        detail=f"data starts at byte {start}, not a multiple of {USDZ_ALIGNMENT}")


def _referenced(b: Bundle) -> dict[str, str]:
    """Bundle-relative path -> what references it."""
    m = b.manifest
    refs = {p: f"files.{k}" for k, p in m.files.items()}
    for i, p in m.light_pool_files.items():
        refs[p] = f"light {i} relight:visibility"
    for s in m.surfaces:
        for p in (s.normal_map, s.height_map):
            if p:
                refs[p] = f"surface {s.name}"
    for name, _key, p in base_look_map_paths(b.base_look):
        rel = m.base_look_file(p)
        if rel is not None:
            refs[os.path.normpath(rel).replace(os.sep, "/")] = f"baseLook surface {name}"
    for key, rel in (m.base_look_maps or {}).items():
        refs.setdefault(os.path.normpath(rel).replace(os.sep, "/"), f"baseLookMaps[{key!r}]")
    return refs


def _check_files(b: Bundle, rep: Report) -> None:
    """Unreferenced files (RB-PKG-004). Missing referenced files are reported by the part loaders
    and by the map checks, each with its own location."""
    refs = _referenced(b)
    for f in b.source.files():
        if f != MANIFEST_NAME and f not in refs:
            rep.add("RB-PKG-004", Location(file=f), path=f)


def _first(mask: np.ndarray) -> tuple[int, int]:
    y, x = np.argwhere(mask)[0][:2]
    return int(x), int(y)


def _check_geometry(b: Bundle, geo, rep: Report) -> None:
    m = b.manifest
    rel = m.files["geometry"]
    for key, arr in (("position", geo.P), ("normal", geo.N), ("tangent", geo.T)):
        bad = ~np.isfinite(arr)
        if bad.any():
            for c, name in enumerate(GEOMETRY_CHANNELS[key]):
                if bad[..., c].any():
                    rep.add("RB-GB-004", Location(file=rel, channel=name, pixel=_first(bad[..., c])), channel=name,
                            count=int(bad[..., c].sum()), pixel=_first(bad[..., c]))
    cov = geo.surface_id != 0
    with np.errstate(invalid="ignore"):
        n_len = np.linalg.norm(geo.N.astype(np.float64), axis=-1)
        t_len = np.linalg.norm(geo.T.astype(np.float64), axis=-1)
        for code, length, ch in (("RB-GB-005", n_len, "N"), ("RB-GB-006", t_len, "T")):
            bad = cov & np.isfinite(length) & (np.abs(length - 1.0) > UNIT_TOLERANCE)
            if bad.any():
                dev = np.where(bad, np.abs(length - 1), -1)
                y, x = np.unravel_index(int(np.argmax(dev)), dev.shape)
                rep.add(code, Location(file=rel, channel=ch, pixel=(int(x), int(y))), count=int(bad.sum()),
                        found=round(float(length[y, x]), 6), pixel=(int(x), int(y)))
        ndt = np.abs(np.einsum("...i,...i->...", geo.N.astype(np.float64), geo.T.astype(np.float64))) / np.maximum(n_len * t_len, 1e-30)
        bad = cov & np.isfinite(ndt) & (ndt > PARALLEL_LIMIT)
    if bad.any():
        x, y = _first(bad)
        rep.add("RB-GB-007", Location(file=rel, pixel=(x, y)), count=int(bad.sum()), found=round(float(ndt[y, x]), 6), pixel=(x, y))
    _check_ids(m, geo.surface_id, rel, rep)
    if m.precision["position"] == "half" and cov.any():
        ratio = _half_position_ratio(m, geo.P, cov)
        if ratio is not None and ratio[0] > HALF_POSITION_RATIO:
            rep.add("RB-GB-009", Location(file=rel, channel="P", pixel=ratio[1]), found=f"{ratio[0]:.2e}", pixel=ratio[1])


def _half_position_ratio(m: Manifest, P: np.ndarray, cov: np.ndarray) -> tuple[float, tuple[int, int]] | None:
    """max over covered subsamples of (half rounding error of P) / (distance to the nearest light),
    with the light's distance bounded below by |x - centre| - world radius (conservative)."""
    x = P[cov].astype(np.float64)
    cam = m.camera.position
    dmin = np.full(x.shape[0], np.inf)
    for l in m.lights:
        centre = l.transform[:3, 3] - cam
        s = abs(np.linalg.det(l.transform[:3, :3])) ** (1 / 3)
        size = s * (l.radius if l.shape == "disk" else 0.5 * np.hypot(l.width, l.height))
        dmin = np.minimum(dmin, np.maximum(np.linalg.norm(x - centre, axis=-1) - size, 1e-9))
    ratio = np.linalg.norm(x, axis=-1) * HALF_EPSILON / dmin
    k = int(np.argmax(ratio))
    ys, xs = np.nonzero(cov)
    return float(ratio[k]), (int(xs[k]), int(ys[k]))


def _check_ids(m: Manifest, ids: np.ndarray, rel: str, rep: Report) -> None:
    # int64: a declared id may be negative (RB-SRF-001, reported by the parser) and no uint32
    declared = np.array(sorted({s.surface_id for s in m.surfaces} | {0}), dtype=np.int64)
    bad = ~np.isin(ids.astype(np.int64), declared)
    if bad.any():
        for sid in np.unique(ids[bad])[:8]:
            where = ids == sid
            rep.add("RB-SRF-002", Location(file=rel, channel="surface_id", pixel=_first(where)), found=int(sid),
                    pixel=_first(where), count=int(where.sum()))


def _check_uv(b: Bundle, uv, rep: Report) -> None:
    rel = b.manifest.files["uv"]
    for c, name in enumerate(("UV.U", "UV.V")):
        bad = ~np.isfinite(uv.uv[..., c])
        if bad.any():
            rep.add("RB-GB-004", Location(file=rel, channel=name, pixel=_first(bad)), channel=name, count=int(bad.sum()), pixel=_first(bad))
    _check_ids(b.manifest, uv.surface_id, rel, rep)


def _check_visibility(b: Bundle, light, vis, covered: np.ndarray | None, rep: Report) -> None:
    m = b.manifest
    n_pool = vis.pool.shape[0]
    mixed = vis.page_class == PAGE_MIXED
    refs = np.bincount(vis.page_index[mixed].astype(np.int64), minlength=n_pool) if n_pool else np.zeros(0, int)
    unref, multi = np.nonzero(refs == 0)[0], np.nonzero(refs > 1)[0]
    if len(unref) or len(multi):
        rep.add("RB-VIS-006", Location(file=m.light_pool_files.get(light.index)), light=light.name,
                detail=f"{len(unref)} unreferenced, {len(multi)} referenced more than once")
    if n_pool == 0:
        return
    p = m.page_size
    rem = light.num_samples % 32
    full_last = np.uint32(0xFFFFFFFF if rem == 0 else (1 << rem) - 1)
    pad = vis.pool[..., -1] & ~full_last
    pad_count = int((pad != 0).sum())
    if pad_count:
        rep.add("RB-VIS-009", Location(file=m.light_pool_files.get(light.index)), light=light.name, count=pad_count)
    if covered is None:
        return
    hs, ws = covered.shape
    uniform = 0
    first = None
    for py, px in np.argwhere(mixed):
        page = vis.pool[int(vis.page_index[py, px])]
        cov = np.zeros((p, p), bool)
        sub = covered[py * p:(py + 1) * p, px * p:(px + 1) * p]
        cov[:sub.shape[0], :sub.shape[1]] = sub
        bits = unpack_bits(page[cov], light.num_samples)
        if bits.size == 0 or bits.all() or not bits.any():
            uniform += 1
            first = first or (int(px), int(py))
    if uniform:
        rep.add("RB-VIS-007", Location(file=m.files.get("pageTable"), channel=class_channel(light.index), pixel=first),
                light=light.name, count=uniform, pixel=first)


def _check_indirect_coverage(b: Bundle, ind, sid_g: np.ndarray, rep: Report) -> None:
    """RB-IND-006: E of a surface is 0 at the pixels it does not cover (spec/indirect.md §2)."""
    m = b.manifest
    s = m.ss_geometry
    per_pixel = sid_g.reshape(m.height, s, m.width, s)
    for sid, E in sorted(ind.E.items()):
        covers = (per_pixel == sid).any(axis=(1, 3))
        stray = ~covers & (E != 0).any(axis=(0, 3))
        if stray.any():
            x, y = _first(stray)
            rep.add("RB-IND-006", Location(file=m.files["indirect"], pixel=(x, y)), sid=sid, count=int(stray.sum()),
                    pixel=(x, y))


def _check_features(b: Bundle, rep: Report) -> None:
    m = b.manifest
    declared = set(m.features)
    used = {"visibility:paged"} | {f"light:{l.shape}" for l in m.lights}
    if "half" in m.precision.values():
        used.add("precision:half")
    if m.ss_geometry != m.ss_uv:
        used.add("gbuffer:splitSS")
    look_s = ((b.base_look or {}).get("surfaces") or {})
    look_s = look_s if isinstance(look_s, dict) else {}
    if any(s.normal_map for s in m.surfaces) or any(isinstance(v, dict) and v.get("normalMap") for v in look_s.values()):
        used.add("maps:normal")
    if any(s.height_map for s in m.surfaces) or any(isinstance(v, dict) and v.get("heightMap") for v in look_s.values()):
        used.add("maps:height")
    if "indirect" in m.files or m.indirect_terms is not None:
        used.add("composite:indirect")
    if (any(s.material.energy_compensation for s in m.surfaces)
            or any(isinstance(v, dict) and v.get("energyCompensation") is True for v in look_s.values())):
        used.add("material:energyCompensation")
    for f in sorted(used - declared):
        rep.add("RB-FEA-003", Location(file=MANIFEST_NAME, pointer="/customLayerData/relight/features"), found=f)
    if "composite:indirect" in declared:
        terms_reported = any(f.code == "RB-IND-002" for f in rep.findings)
        missing = [what for what, ok in (("composite:delta is not declared", "composite:delta" in declared),
                                         ("files.indirect is missing", "indirect" in m.files),
                                         ("indirectTerms is missing", m.indirect_terms is not None or terms_reported))
                   if not ok]
        if missing:
            rep.add("RB-IND-001", Location(file=MANIFEST_NAME, pointer="/customLayerData/relight"),
                    detail="; ".join(missing))
    if "composite:delta" in declared:
        missing = [k for k, ok in (("beauty", "beauty" in m.files), ("baseLook", b.base_look is not None)) if not ok]
        if missing:
            rep.add("RB-BTY-002", Location(file=MANIFEST_NAME), detail=f"{' and '.join(missing)} missing")


def _check_looks(b: Bundle, rep: Report) -> None:
    m = b.manifest
    maps: dict[str, tuple[str, float]] = {}
    for s in m.surfaces:
        if s.normal_map:
            maps[s.normal_map] = ("normal", 1.0)
        if s.height_map:
            maps[s.height_map] = ("height", s.height_scale)
    if b.base_look is not None:
        where = f"{MANIFEST_NAME}#baseLook"
        # schema-valid here: it was checked (and reported) once in validate(). Each map path string
        # names its file through baseLookMaps when the bundle has it (bundle.md §4.2); a string
        # without an entry was reported by the manifest parser (RB-PKG-007).
        for name, s in (b.base_look.get("surfaces") or {}).items():
            for key, kind in (("normalMap", "normal"), ("heightMap", "height")):
                p = s.get(key)
                if not p:
                    continue
                if asset_path_problem(p):
                    rep.add("RB-PKG-003", Location(file=where, pointer=f"/surfaces/{name}/{key}"), path=p)
                elif m.base_look_file(p) is not None:
                    maps[m.base_look_file(p)] = (kind, float(s.get("heightScale", 1.0)))
    for rel, (kind, scale) in sorted(maps.items()):
        if not b.source.exists(rel):
            rep.add("RB-PKG-002", Location(file=rel), path=rel)
            continue
        try:
            size = b.source.size(rel)
            if size > MAX_MAP_FILE_BYTES:  # bundle.md §12: refused before it is read
                rep.add("RB-MEM-001", Location(file=rel), what=f"map {rel}", need=size, limit=MAX_MAP_FILE_BYTES)
                continue
            data = b.source.read(rel)
            if kind == "normal":
                load_normal_map(data, rel)
            else:
                load_height_map(data, rel, scale)
        except MapTooLarge as e:
            rep.add("RB-MEM-001", Location(file=rel), what=f"map {rel} ({e.texels} texels)", need=e.need_bytes,
                    limit=e.limit_bytes)
        except (MapError, OSError) as e:
            rep.add("RB-LOOK-003", Location(file=rel), path=rel, detail=str(e))
