"""Loading a bundle once into device tensors: G-buffers, per-light samples and pages, and the
per-surface lists of covered shading subsamples (spec/bundle.md §8.5, §9).

Nothing here depends on a Look. Shapes: ``Hg, Wg`` geometry subsamples, ``Hu, Wu`` UV subsamples,
``S`` the shading rate max(sg, su), ``n`` covered shading subsamples of a surface.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import torch

from relight.errors import Location, RelightError
from relight.format import GEOMETRY_FILE, INDIRECT_FILE, SPEC_VERSION, UV_FILE
from relight.limits import light_radiance_problem
from relight.model import PAGE_LIT, PAGE_MIXED, PAGE_OCCLUDED, BundleData, Light, LightVisibility, Manifest
from relight.reader import Bundle, open_bundle

__all__ = ["LightData", "SurfaceData", "Scene", "MemoryBundle", "as_bundle", "load_scene", "light_geometry"]


@dataclass
class LightData:
    """One light, ready to shade. ``samples``: float32 [5, N] rows of shading.SAMPLE_ROWS;
    ``page_class``: uint8 [pages_y * pages_x]; ``page_index``: int64 [pages]; ``pool``: int32
    [mixed * P * P, words] (the uint32 words reinterpreted, bit k % 32 of word k // 32)."""

    name: str
    index: int
    num_samples: int
    num_words: int
    weight: np.ndarray  # float64 [3]: (A_l / N_l) * L_e,l before the Look's multipliers
    center: np.ndarray  # float64 [3]: light centre, camera-relative (c_l)
    normal: np.ndarray  # float64 [3]: emitting direction n_l
    samples: torch.Tensor
    page_class: torch.Tensor
    page_index: torch.Tensor
    pool: torch.Tensor
    class_counts: dict[str, int] = field(default_factory=dict)


@dataclass
class SurfaceData:
    """The covered shading subsamples of one surface, in tile-major order (each pixel's subsamples
    contiguous), with everything a render reads per subsample, gathered once at load:

    ``subs``: int64 [n] shading-grid linear index j * (W S) + i; ``x``, ``Nh``, ``Tp``: float32
    [n, 3] camera-relative position, unit normal N^ and Gram-Schmidt tangent T' (§3) of the
    geometry subsample it uses; ``uv``: float32 [n, 2] of its UV subsample; ``page``: int32 [n]
    flat page index py * pages_x + px; ``in_page``: int32 [n] (y - py P) * P + (x - px P);
    ``slot``: int64 [n] index into ``pix``; ``pix``: int64 [n_pixels] flat pixel index py * W + px;
    ``groups``: where ssUV > ssGeometry, int64 [G, R] with R = (ssUV / ssGeometry)^2: per geometry
    subsample (in order of first appearance), the indices into the arrays above of its R shading
    subsamples on this surface, -1 where one is absent (column 0 is always present); else None."""

    name: str
    surface_id: int
    subs: torch.Tensor
    x: torch.Tensor
    Nh: torch.Tensor
    Tp: torch.Tensor
    uv: torch.Tensor
    page: torch.Tensor
    in_page: torch.Tensor
    slot: torch.Tensor
    pix: torch.Tensor
    groups: torch.Tensor | None = None

    @property
    def count(self) -> int:
        return int(self.subs.shape[0])

    def tensors(self) -> list[torch.Tensor]:
        ts = [self.subs, self.x, self.Nh, self.Tp, self.uv, self.page, self.in_page, self.slot, self.pix]
        return ts if self.groups is None else ts + [self.groups]


@dataclass
class Scene:
    """Everything the renderer keeps on the device: per-light samples and pages, per-surface
    subsample data, and the beauty (float32 [H * W, 3] or None)."""

    manifest: Manifest
    device: torch.device
    rate: int
    lights: list[LightData]
    surfaces: list[SurfaceData]
    beauty: torch.Tensor | None

    def nbytes(self) -> int:
        """Bytes of every tensor held on the device."""
        ts = [t for l in self.lights for t in (l.samples, l.page_class, l.page_index, l.pool)]
        ts += [t for s in self.surfaces for t in s.tensors()]
        if self.beauty is not None:
            ts.append(self.beauty)
        return sum(t.numel() * t.element_size() for t in ts)

    def pairs_per_render(self) -> int:
        """(Covered shading subsample, light sample) pairs of a full render, ignoring page classes."""
        n = sum(s.count for s in self.surfaces)
        return n * sum(l.num_samples for l in self.lights)


def _f32(v: float) -> float:
    return float(np.float32(v))


class MemoryBundle:
    """A :class:`relight.model.BundleData` seen through the read interface of
    :class:`relight.reader.Bundle` (manifest, geometry(), uv(), visibility(i), beauty(), base_look,
    read_file). Values are rounded exactly as writing and reading the bundle would: channels
    declared ``half`` to half, the manifest's ``float`` attributes (light sizes, colour, intensity,
    exposure, materials) to float32."""

    def __init__(self, data: BundleData) -> None:
        from dataclasses import replace

        from relight.model import Material
        from relight.writer import features_of

        self.data = data
        lights = [replace(l, radius=_f32(l.radius), width=_f32(l.width), height=_f32(l.height),
                          color=tuple(_f32(c) for c in l.color), intensity=_f32(l.intensity), exposure=_f32(l.exposure))
                  for l in data.lights]
        surfaces = [replace(s, height_scale=_f32(s.height_scale), material=Material(
            tuple(_f32(c) for c in s.material.base_color), _f32(s.material.reflectivity), _f32(s.material.r0),
            _f32(s.material.shininess), bool(s.material.energy_compensation))) for s in data.surfaces]
        files = {"geometry": GEOMETRY_FILE, "uv": UV_FILE}
        if data.indirect is not None:
            files["indirect"] = INDIRECT_FILE
        self.manifest = Manifest(
            spec_version=SPEC_VERSION, features=features_of(data), resolution=tuple(data.resolution),
            ss_geometry=data.ss_geometry, ss_uv=data.ss_uv, page_size=data.page_size,
            precision=dict(data.precision), files=files, camera=data.camera, lights=lights,
            surfaces=surfaces, mixed_pages={l.index: int(v.pool.shape[0]) for l, v in zip(data.lights, data.visibility)},
            indirect_terms=None if data.indirect is None else [dict(t) for t in data.indirect.terms],
        )
        self.base_look = data.base_look
        self.path = "<memory>"

    def geometry(self):
        from relight.model import GeometryBuffer

        g = self.data.geometry

        def rd(a: np.ndarray, key: str) -> np.ndarray:
            dt = np.float16 if self.data.precision.get(key) == "half" else np.float32
            return np.asarray(a).astype(dt).astype(np.float32)

        return GeometryBuffer(rd(g.P, "position"), rd(g.N, "normal"), rd(g.T, "tangent"), np.asarray(g.surface_id, np.uint32))

    def uv(self):
        return self.data.uv

    def visibility(self, light_index: int) -> LightVisibility:
        return self.data.visibility[light_index]

    def beauty(self) -> np.ndarray | None:
        b = self.data.beauty
        return None if b is None else np.asarray(b, np.float32)

    def indirect(self):
        """The indirect terms (relight.model.IndirectIrradiance) rounded as the writer stores them
        (``storage`` half or float), or None."""
        from relight.model import IndirectIrradiance

        ind = self.data.indirect
        if ind is None:
            return None
        dt = np.float16 if ind.storage == "half" else np.float32
        return IndirectIrradiance([dict(t) for t in ind.terms],
                                  {sid: np.asarray(e).astype(dt).astype(np.float32) for sid, e in ind.E.items()},
                                  ind.storage)

    def read_file(self, rel: str) -> bytes:
        if rel not in self.data.maps:
            raise FileNotFoundError(rel)
        return self.data.maps[rel]


def as_bundle(bundle: Bundle | MemoryBundle | BundleData | str | os.PathLike) -> Bundle | MemoryBundle:
    """Open a path, wrap in-memory data, or pass an opened bundle through."""
    if isinstance(bundle, (Bundle, MemoryBundle)):
        return bundle
    if isinstance(bundle, BundleData):
        return MemoryBundle(bundle)
    return open_bundle(bundle)


def light_geometry(light: Light, camera_position: np.ndarray) -> dict[str, np.ndarray | float]:
    """§9 in float64: area A, emitting direction n_l, camera-relative centre c_l and sample
    positions y (float64 [N, 3]), the radiance L_e (before Look multipliers)."""
    bad = light_radiance_problem(light.shape, light.radius, light.width, light.height, light.color, light.intensity,
                                 light.exposure, light.normalize, light.transform, len(light.samples))
    if bad is not None:  # in-memory data is not parsed: the range of bundle.md §6.1 is checked here
        raise RelightError("RB-LIT-007", Location(prim=f"/Bundle/Lights/{light.name}"), field=bad[0], found=bad[1],
                           detail=bad[2])
    M = np.asarray(light.transform, dtype=np.float64)
    M3 = M[:3, :3]
    s = float(np.cbrt(np.linalg.det(M3)))
    if light.shape == "disk":
        area = math.pi * (light.radius * s) ** 2
    else:
        area = (light.width * s) * (light.height * s)
    n_l = M3 @ np.array([0.0, 0.0, -1.0])
    n_l = n_l / np.linalg.norm(n_l)
    ab = np.asarray(light.samples, dtype=np.float64)
    local = np.c_[ab, np.zeros(len(ab))]
    offsets = local @ M3.T  # y - c_l = M3 (a, b, 0) in float64: small numbers, no camera offset in them
    center = M[:3, 3] - np.asarray(camera_position, dtype=np.float64)
    le = np.asarray(light.color, dtype=np.float64) * float(light.intensity) * 2.0 ** float(light.exposure)
    if light.normalize:
        le = le / area
    return {"area": area, "normal": n_l, "center": center, "offsets": offsets, "y": center + offsets, "le": le}


def _fail(code: str, rel: str, bad: np.ndarray, **fields: object) -> None:
    yx = np.argwhere(bad)[0]
    raise RelightError(code, Location(file=rel, pixel=(int(yx[1]), int(yx[0]))), count=int(bad.sum()),
                       pixel=(int(yx[1]), int(yx[0])), **fields)


def _check_gbuffers(geo, uvb, cov_g: np.ndarray, cov_u: np.ndarray) -> None:
    """Refuse data that would make the shading undefined (NaN), with the rule it breaks. The
    validator checks the full rules (tolerances included); this is what the math needs."""
    for name, a, cov in (("P", geo.P, cov_g), ("N", geo.N, cov_g), ("T", geo.T, cov_g), ("UV", uvb.uv, cov_u)):
        bad = cov & ~np.isfinite(a).all(axis=-1)
        if bad.any():
            _fail("RB-GB-004", GEOMETRY_FILE if name != "UV" else UV_FILE, bad, channel=f"{name}.*")
    n_len = np.linalg.norm(geo.N, axis=-1)
    bad = cov_g & ~(n_len > 0)
    if bad.any():
        _fail("RB-GB-005", GEOMETRY_FILE, bad, found=0.0)
    Nh = geo.N / np.where(n_len > 0, n_len, 1.0)[..., None]
    tp = geo.T - (Nh * geo.T).sum(-1, keepdims=True) * Nh
    bad = cov_g & ~(np.linalg.norm(tp, axis=-1) > 0)
    if bad.any():
        _fail("RB-GB-007", GEOMETRY_FILE, bad, found=1.0)


def _subsample_lists(gid: np.ndarray, uid: np.ndarray, W: int, H: int, sg: int, su: int, tile: int,
                     ids: list[int]) -> dict[int, np.ndarray]:
    """Covered shading subsamples per surface id (bundle.md §8.5 coverage rule), as int64 linear
    indices j * (W S) + i in tile-major order: tiles of ``tile`` x ``tile`` pixels, inside a tile
    pixel rows, pixels, then the pixel's S x S subsamples. Built one band of tile rows at a time."""
    S = max(sg, su)
    WS = W * S
    ntx = -(-W // tile)
    cols = np.arange(ntx * tile * S)
    col_ok = cols < WS
    cols_c = np.minimum(cols, WS - 1)
    gcol = cols_c * sg // S
    ucol = cols_c * su // S
    out: dict[int, list[np.ndarray]] = {i: [] for i in ids}
    for r0 in range(0, H, tile):
        r1 = min(H, r0 + tile)
        rows = np.arange(r0 * S, r1 * S)
        g = gid[(rows * sg // S)[:, None], gcol[None, :]]
        u = uid[(rows * su // S)[:, None], ucol[None, :]]
        cov = (g == u) & (g != 0) & col_ok[None, :]
        lin = rows[:, None] * WS + cols_c[None, :]
        nr = r1 - r0
        # [nr, S(b), ntx, tile(px), S(a)] -> [ntx, nr, px, b, a]
        order = (2, 0, 3, 1, 4)
        g = g.reshape(nr, S, ntx, tile, S).transpose(order).ravel()
        cov = cov.reshape(nr, S, ntx, tile, S).transpose(order).ravel()
        lin = lin.reshape(nr, S, ntx, tile, S).transpose(order).ravel()
        g = np.where(cov, g, 0)
        for sid in ids:
            sel = lin[g == sid]
            if sel.size:
                out[sid].append(sel)
    return {sid: (np.concatenate(v) if v else np.zeros(0, np.int64)) for sid, v in out.items()}


def geometry_groups(gi: np.ndarray, R: int) -> np.ndarray:
    """int64 [G, R]: for each distinct geometry index of ``gi`` (int64 [n], in order of first
    appearance) the positions in ``gi`` where it occurs (at most R), padded with -1."""
    if gi.size == 0:
        return np.zeros((0, R), np.int64)
    _, first, inv = np.unique(gi, return_index=True, return_inverse=True)
    rank = np.empty(first.size, np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    grp = rank[inv.ravel()]
    order = np.argsort(grp, kind="stable")
    counts = np.bincount(grp, minlength=first.size)
    if counts.max() > R:
        raise ValueError(f"a geometry subsample has {counts.max()} shading subsamples, more than {R}")
    within = np.empty(gi.size, np.int64)
    within[order] = np.arange(gi.size) - np.repeat(np.cumsum(counts) - counts, counts)
    out = np.full((first.size, R), -1, np.int64)
    out[grp, within] = np.arange(gi.size)
    return out


def load_scene(bundle: Bundle | MemoryBundle, device: torch.device, tile_pixels: int | None = None) -> Scene:
    """Read every part a render needs and move it to ``device`` (float32 / int tensors).

    Raises RelightError for data the shading cannot use: undeclared surface ids (RB-SRF-002),
    non-finite G-buffer values, zero normals or tangents parallel to the normal on covered
    subsamples (RB-GB-004 / -005 / -007)."""
    man = bundle.manifest
    W, H = man.width, man.height
    sg, su, P = man.ss_geometry, man.ss_uv, man.page_size
    S = max(sg, su)
    geo = bundle.geometry()
    uvb = bundle.uv()
    gid = np.asarray(geo.surface_id, np.int64)
    uid = np.asarray(uvb.surface_id, np.int64)
    declared = {s.surface_id for s in man.surfaces}
    for rel, ids_ in ((GEOMETRY_FILE, gid), (UV_FILE, uid)):
        bad = (ids_ != 0) & ~np.isin(ids_, list(declared))
        if bad.any():
            yx = np.argwhere(bad)[0]
            raise RelightError("RB-SRF-002", Location(file=rel, channel="surface_id", pixel=(int(yx[1]), int(yx[0]))),
                               found=int(ids_[yx[0], yx[1]]), pixel=(int(yx[1]), int(yx[0])), count=int(bad.sum()))
    tile = tile_pixels or max(1, P // sg)
    # shading.md §11: a subsample at the camera position (x = 0) has no w_o and contributes 0, like
    # an uncovered one; dropping it from the lists keeps NaN out of the kernels
    at_camera = ~np.asarray(geo.P).any(axis=-1)
    lists = _subsample_lists(np.where(at_camera, 0, gid), uid, W, H, sg, su, tile, [s.surface_id for s in man.surfaces])
    # coverage of the geometry / UV subsamples (used by some covered shading subsample)
    cov_g = np.zeros(gid.size, bool)
    cov_u = np.zeros(uid.size, bool)
    for sub in lists.values():
        j, i = sub // (W * S), sub % (W * S)
        cov_g[(j * sg // S) * (W * sg) + i * sg // S] = True
        cov_u[(j * su // S) * (W * su) + i * su // S] = True
    cov_g = cov_g.reshape(gid.shape)
    cov_u = cov_u.reshape(uid.shape)
    _check_gbuffers(geo, uvb, cov_g, cov_u)

    def dev(a: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a)).to(device=device, dtype=dtype)

    from .shading import tangent_frame

    c = man.camera.position
    lights = []
    for l in sorted(man.lights, key=lambda l: l.index):
        lg = light_geometry(l, c)
        vis = bundle.visibility(l.index)
        n = l.num_samples
        y = lg["y"]
        rows = np.stack([lg["offsets"][:, 0], lg["offsets"][:, 1], lg["offsets"][:, 2],
                         (y * y).sum(-1), lg["offsets"] @ lg["normal"]])
        pool = np.ascontiguousarray(vis.pool, dtype=np.uint32).view(np.int32).reshape(-1, l.num_words)
        cls = np.asarray(vis.page_class, np.uint8).ravel()
        lights.append(LightData(
            name=l.name, index=l.index, num_samples=n, num_words=l.num_words,
            weight=lg["le"] * (lg["area"] / n), center=lg["center"], normal=lg["normal"],
            samples=dev(rows, torch.float32), page_class=dev(cls, torch.uint8),
            page_index=dev(np.asarray(vis.page_index, np.int64).ravel(), torch.int64), pool=dev(pool, torch.int32),
            class_counts={"occluded": int((cls == PAGE_OCCLUDED).sum()), "lit": int((cls == PAGE_LIT).sum()),
                          "mixed": int((cls == PAGE_MIXED).sum())},
        ))
    Pg, Ng, Tg = geo.P.reshape(-1, 3), geo.N.reshape(-1, 3), geo.T.reshape(-1, 3)
    UVu = uvb.uv.reshape(-1, 2)
    pages_x = man.pages[0]
    surfaces = []
    for s in man.surfaces:
        sub = lists[s.surface_id]
        j, i = sub // (W * S), sub % (W * S)
        gy, gx = j * sg // S, i * sg // S
        gi = gy * (W * sg) + gx
        ui = (j * su // S) * (W * su) + i * su // S
        pix = (j // S) * W + i // S
        new = np.ones(sub.size, bool)
        new[1:] = pix[1:] != pix[:-1]
        slot = np.cumsum(new) - 1
        Nh, Tp = tangent_frame(dev(Ng[gi], torch.float32), dev(Tg[gi], torch.float32))
        surfaces.append(SurfaceData(
            s.name, s.surface_id, subs=dev(sub, torch.int64), x=dev(Pg[gi], torch.float32), Nh=Nh, Tp=Tp,
            uv=dev(UVu[ui], torch.float32), page=dev((gy // P) * pages_x + gx // P, torch.int32),
            in_page=dev((gy % P) * P + gx % P, torch.int32), slot=dev(slot, torch.int64), pix=dev(pix[new], torch.int64),
            groups=dev(geometry_groups(gi, (su // sg) ** 2), torch.int64) if su > sg else None))
    beauty = bundle.beauty()
    bt = None if beauty is None else dev(np.asarray(beauty, np.float32).reshape(-1, 3), torch.float32)
    return Scene(man, device, S, lights, surfaces, bt)
