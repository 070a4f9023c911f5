"""``bundle_info(bundle)``: what a bundle holds and what it costs, on disk and loaded."""

from __future__ import annotations

from .reader import Bundle, declared_bytes

__all__ = ["bundle_info", "format_info"]


def bundle_info(b: Bundle) -> dict:
    """A JSON-able summary. Visibility sizes: ``dense`` is one bit per (subsample, sample) as if
    every page were stored; ``stored`` is what the pools hold."""
    m = b.manifest
    sg, su = m.ss_geometry, m.ss_uv
    px, py = m.pages
    loaded = declared_bytes(m)
    on_disk = {}
    for key, rel in m.files.items():
        on_disk[key] = b.source.size(rel) if b.source.exists(rel) else None
    lights = []
    dense_total = stored_total = 0
    for l in m.lights:
        dense = m.width * sg * m.height * sg * l.num_words * 4
        stored = loaded[f"pool:{l.name}"]
        dense_total += dense
        stored_total += stored
        rel = m.light_pool_files.get(l.index)
        if rel:
            on_disk[f"pool:{l.name}"] = b.source.size(rel) if b.source.exists(rel) else None
        entry = {
            "name": l.name, "index": l.index, "shape": l.shape, "samples": l.num_samples,
            "size": {"radius": l.radius} if l.shape == "disk" else {"width": l.width, "height": l.height},
            "mixed_pages": m.mixed_pages.get(l.index, 0), "pages": px * py,
            "dense_visibility_bytes": dense, "stored_visibility_bytes": stored,
        }
        lights.append(entry)
    return {
        "path": b.path,
        "spec_version": m.spec_version,
        "features": m.features,
        "resolution": list(m.resolution),
        "supersampling": {"geometry": sg, "uv": su},
        "subsamples": {"geometry": m.width * sg * m.height * sg, "uv": m.width * su * m.height * su},
        "page_size": m.page_size,
        "pages": [px, py],
        "precision": m.precision,
        "lights": lights,
        "samples_total": sum(l.num_samples for l in m.lights),
        "surfaces": [{"name": s.name, "id": s.surface_id, "normal_map": s.normal_map, "height_map": s.height_map}
                     for s in m.surfaces],
        "bytes_on_disk": on_disk,
        "bytes_loaded": loaded,
        "visibility": {"dense_bytes": dense_total, "stored_bytes": stored_total,
                       "stored_fraction": (stored_total / dense_total) if dense_total else 0.0},
        "has_beauty": "beauty" in m.files,
        "has_base_look": b.base_look is not None,
    }


def _mb(n: int | None) -> str:
    return "missing" if n is None else f"{n / 1e6:9.3f} MB"


def format_info(d: dict) -> str:
    w, h = d["resolution"]
    ss = d["supersampling"]
    lines = [
        f"bundle      {d['path']}",
        f"spec        {d['spec_version']}   features: {', '.join(d['features'])}",
        f"resolution  {w} x {h}   supersampling geometry {ss['geometry']}x{ss['geometry']}, uv {ss['uv']}x{ss['uv']}"
        f"   ({d['subsamples']['geometry']} geometry subsamples)",
        f"precision   " + ", ".join(f"{k} {v}" for k, v in d["precision"].items()),
        f"pages       {d['pages'][0]} x {d['pages'][1]} of {d['page_size']}x{d['page_size']} subsamples",
        f"lights      {len(d['lights'])}, {d['samples_total']} samples in all",
    ]
    for l in d["lights"]:
        size = ", ".join(f"{k} {v:g}" for k, v in l["size"].items())
        lines.append(f"  [{l['index']}] {l['name']:<16} {l['shape']:<4} {size:<24} {l['samples']:5d} samples  "
                     f"mixed pages {l['mixed_pages']}/{l['pages']}  stored {_mb(l['stored_visibility_bytes'])} of dense {_mb(l['dense_visibility_bytes'])}")
    lines.append(f"surfaces    {len(d['surfaces'])}")
    for s in d["surfaces"]:
        m = s["normal_map"] or s["height_map"] or "-"
        lines.append(f"  id {s['id']:<3} {s['name']:<16} map {m}")
    lines.append("part                      on disk        loaded")
    for k, v in d["bytes_loaded"].items():
        lines.append(f"  {k:<22} {_mb(d['bytes_on_disk'].get(k)) if k in d['bytes_on_disk'] else '      -     '}  {_mb(v)}")
    v = d["visibility"]
    lines.append(f"visibility  dense {_mb(v['dense_bytes'])}, stored {_mb(v['stored_bytes'])} ({100 * v['stored_fraction']:.1f}%)")
    lines.append(f"beauty      {'yes' if d['has_beauty'] else 'no'}   base look {'yes' if d['has_base_look'] else 'no'}")
    return "\n".join(lines)
