"""Write a Relight Bundle atomically.

Everything is written into a temporary folder beside the destination (relight.files.atomic_output),
the manifest last, every part checked as it is written (read back, compared) and synced, then
renamed into place (an existing bundle is swapped atomically where the OS can). A killed process
leaves at most a ``.relight-partial-*`` folder, removed by the next write into the same folder, and
never a half-written bundle under the requested name; a failed write (a full disk) raises
relight.files.OutputError and leaves the destination as it was.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .format import (
    BEAUTY_FILE, GEOMETRY_CHANNELS, GEOMETRY_FILE, ID_CHANNEL, INDIRECT_FILE, MANIFEST_NAME, PAGE_TABLE_FILE,
    SPEC_VERSION, UV_CHANNELS, UV_FILE, WORD_CHANNEL, class_channel, indirect_channel, page_channel, pool_file,
)
from .exrio import write_exr
from .files import atomic_output, write_bytes
from .manifest import asset_path_problem, base_look_map_paths, write_manifest
from .model import BundleData, Manifest

__all__ = ["write_bundle", "features_of"]

_NP = {"float": np.float32, "half": np.float16}


def features_of(data: BundleData) -> list[str]:
    """The feature list a bundle must declare for what ``data`` uses."""
    f = {"visibility:paged"}
    f |= {f"light:{l.shape}" for l in data.lights}
    if data.beauty is not None and data.base_look is not None:
        f.add("composite:delta")
    if data.indirect is not None:
        f.add("composite:indirect")
    if "half" in data.precision.values():  # G-buffer channels only (a half beauty needs no feature)
        f.add("precision:half")
    if data.ss_geometry != data.ss_uv:
        f.add("gbuffer:splitSS")
    look_surfaces = (data.base_look or {}).get("surfaces", {}) or {}
    if any(s.normal_map for s in data.surfaces) or any(v.get("normalMap") for v in look_surfaces.values()):
        f.add("maps:normal")
    if any(s.height_map for s in data.surfaces) or any(v.get("heightMap") for v in look_surfaces.values()):
        f.add("maps:height")
    if (any(s.material.energy_compensation for s in data.surfaces)
            or any(v.get("energyCompensation") is True for v in look_surfaces.values())):
        f.add("material:energyCompensation")
    return sorted(f)


def _check(data: BundleData) -> None:
    w, h = data.resolution
    sg, su = data.ss_geometry, data.ss_uv
    g, u = data.geometry, data.uv
    for name, a, shape in (
        ("geometry.P", g.P, (h * sg, w * sg, 3)), ("geometry.N", g.N, (h * sg, w * sg, 3)),
        ("geometry.T", g.T, (h * sg, w * sg, 3)), ("geometry.surface_id", g.surface_id, (h * sg, w * sg)),
        ("uv.uv", u.uv, (h * su, w * su, 2)), ("uv.surface_id", u.surface_id, (h * su, w * su)),
    ):
        if tuple(a.shape) != shape:
            raise ValueError(f"{name} has shape {tuple(a.shape)}, expected {shape} for resolution {w}x{h}")
    if len(data.visibility) != len(data.lights):
        raise ValueError(f"{len(data.visibility)} visibility entries for {len(data.lights)} lights")
    for i, l in enumerate(data.lights):
        if l.index != i:
            raise ValueError(f"light {l.name!r} has index {l.index}, expected {i} (lights in index order)")
    for rel in data.maps:
        if asset_path_problem(rel):
            raise ValueError(f"map path {rel!r} must be relative and inside the bundle")
    if data.beauty is not None and tuple(data.beauty.shape) != (h, w, 3):
        raise ValueError(f"beauty has shape {tuple(data.beauty.shape)}, expected {(h, w, 3)}")
    if data.indirect is not None:
        _check_indirect(data)


def _check_indirect(data: BundleData) -> None:
    """composite:indirect needs composite:delta and E for exactly the declared surfaces (spec/indirect.md)."""
    from .manifest import parse_indirect_terms, indirect_terms_text

    ind = data.indirect
    w, h = data.resolution
    if data.beauty is None or data.base_look is None:
        raise ValueError("indirect terms need a beauty and a base look (composite:indirect requires composite:delta)")
    sids = {s.surface_id for s in data.surfaces}
    _, problem = parse_indirect_terms(indirect_terms_text(ind.terms), sids)
    if problem is not None:
        raise ValueError(f"indirect terms: {problem}")
    if set(ind.E) != sids:
        raise ValueError(f"indirect E has surface ids {sorted(ind.E)}, expected the declared {sorted(sids)}")
    if ind.storage not in ("half", "float"):
        raise ValueError(f"indirect storage {ind.storage!r}: use 'half' or 'float'")
    for sid, a in ind.E.items():
        if tuple(a.shape) != (len(ind.terms), h, w, 3):
            raise ValueError(f"indirect E[{sid}] has shape {tuple(a.shape)}, expected {(len(ind.terms), h, w, 3)}")
        if not np.all(np.isfinite(a) & (a >= 0)):
            raise ValueError(f"indirect E[{sid}] has negative or non-finite values (RB-IND-005)")
        if ind.storage == "half" and np.any(np.isinf(np.asarray(a, np.float16))):
            raise ValueError(f"indirect E[{sid}] exceeds half range (65504); store it as float")


def write_bundle(path: str | os.PathLike, data: BundleData, overwrite: bool = False) -> Path:
    """Write ``data`` as a bundle directory at ``path`` (atomically). Returns the path.

    Raises ValueError for inconsistent data and FileExistsError when ``path`` exists and
    ``overwrite`` is False.
    """
    _check(data)
    dest = Path(path)
    if dest.exists() and not overwrite:
        raise FileExistsError(f"{dest} exists; pass overwrite=True (CLI: --force) to replace it")
    with atomic_output(dest, kind="dir", overwrite=overwrite) as tmp:
        _write_parts(tmp, data)
    return dest


def _write_parts(root: Path, data: BundleData) -> None:
    w, h = data.resolution
    (root / "gbuffer").mkdir()
    (root / "visibility").mkdir()
    g = data.geometry
    chans: dict[str, np.ndarray] = {}
    for key, arr in (("position", g.P), ("normal", g.N), ("tangent", g.T)):
        dt = _NP[data.precision.get(key, "float")]
        for c, name in enumerate(GEOMETRY_CHANNELS[key]):
            chans[name] = np.asarray(arr[..., c], dtype=dt)
    chans[ID_CHANNEL] = np.asarray(g.surface_id, dtype=np.uint32)
    write_exr(root / GEOMETRY_FILE, chans, {"relight:part": "geometry"})
    u = data.uv
    if data.precision.get("uv", "float") != "float":
        raise ValueError("UV must be stored as float (spec rule RB-GB-010)")
    write_exr(root / UV_FILE, {
        UV_CHANNELS[0]: np.asarray(u.uv[..., 0], np.float32),
        UV_CHANNELS[1]: np.asarray(u.uv[..., 1], np.float32),
        ID_CHANNEL: np.asarray(u.surface_id, np.uint32),
    }, {"relight:part": "uv"})

    p = data.page_size
    pages_x, pages_y = -(-w * data.ss_geometry // p), -(-h * data.ss_geometry // p)
    table: dict[str, np.ndarray] = {}
    pools: dict[int, str] = {}
    mixed: dict[int, int] = {}
    for light, vis in zip(data.lights, data.visibility):
        if vis.page_class.shape != (pages_y, pages_x):
            raise ValueError(f"light {light.name!r}: page table {vis.page_class.shape}, expected {(pages_y, pages_x)}")
        table[class_channel(light.index)] = vis.page_class.astype(np.uint32)
        table[page_channel(light.index)] = vis.page_index.astype(np.uint32)
        n = int(vis.pool.shape[0])
        mixed[light.index] = n
        if n:
            if vis.pool.shape[1:] != (p, p, light.num_words):
                raise ValueError(f"light {light.name!r}: pool pages {vis.pool.shape[1:]}, expected {(p, p, light.num_words)}")
            flat = vis.pool.reshape(n * p, p, light.num_words)
            rel = pool_file(light.index)
            write_exr(root / rel, {WORD_CHANNEL(k): np.ascontiguousarray(flat[..., k]) for k in range(light.num_words)},
                      {"relight:part": "pool", "relight:light": light.name})
            pools[light.index] = rel
    write_exr(root / PAGE_TABLE_FILE, table, {"relight:part": "pageTable"})

    files = {"geometry": GEOMETRY_FILE, "uv": UV_FILE, "pageTable": PAGE_TABLE_FILE}
    if data.beauty is not None:
        (root / "beauty").mkdir()
        dt = np.float16 if data.beauty.dtype == np.float16 else np.float32
        write_exr(root / BEAUTY_FILE, {c: np.asarray(data.beauty[..., i], dt) for i, c in enumerate("RGB")},
                  {"relight:part": "beauty"})
        files["beauty"] = BEAUTY_FILE
    if data.indirect is not None:
        (root / "indirect").mkdir()
        ind = data.indirect
        dt = _NP[ind.storage]
        write_exr(root / INDIRECT_FILE, {indirect_channel(sid, t, c): np.asarray(ind.E[sid][t, :, :, k], dt)
                                         for sid in sorted(ind.E) for t in range(len(ind.terms))
                                         for k, c in enumerate("RGB")}, {"relight:part": "indirect"})
        files["indirect"] = INDIRECT_FILE
    for rel, blob in data.maps.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        write_bytes(root / rel, blob)

    # Every base-look map path also as an asset value (bundle.md §4.2, baseLookMaps), so that USD's
    # packaging tools, which rewrite asset values only, relocate those maps too.
    look_maps = sorted({p for _, _, p in base_look_map_paths(data.base_look)})
    man = Manifest(
        spec_version=SPEC_VERSION, features=features_of(data), resolution=(w, h),
        ss_geometry=data.ss_geometry, ss_uv=data.ss_uv, page_size=p, precision=dict(data.precision),
        files=files, camera=data.camera, lights=data.lights, surfaces=data.surfaces,
        meters_per_unit=data.meters_per_unit, up_axis=data.up_axis, light_pool_files=pools, mixed_pages=mixed,
        base_look_maps={p: p for p in look_maps} if look_maps else None,
        indirect_terms=[dict(t) for t in data.indirect.terms] if data.indirect is not None else None,
    )
    # The manifest goes last: without it the temporary directory is not a bundle at all.
    write_manifest(str(root / MANIFEST_NAME), man, json.loads(json.dumps(data.base_look)) if data.base_look else None)
