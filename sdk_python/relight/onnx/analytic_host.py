"""The host side of the analytic graph (relight.onnx.analytic_graph): what a browser or C++ embedder
computes once per bundle or per look, in numpy (spec/onnx.md §5).

Once per bundle (look-independent):

* :func:`shading_cells`: the representative subsample of each surface in each k x k shading cell
  and its resolve weight (coverage / S^2);
* :func:`uv_differences`: the UV differences to each representative's neighbouring UV subsamples,
  times the cell's width in UV subsamples, c ssUV / S with c = S / k (the graph applies the look's
  UV transform and picks the shorter);
* :func:`light_polygons` and the light samples padded per light (:func:`light_sample_table`);
* per (subsample, light) the page class from the visibility words, and the mixed pairs' words as
  16-bit halves (:func:`pair_visibility`).

Once per look: :func:`light_radiance`, and per map its mip pyramid (:func:`mip_pyramid`) packed with
the material table (:class:`AnalyticShader`). Everything else is the graph's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..look import ResolvedLook
from ..ltc import CHANNELS as LTC_CHANNELS
from ..ltc import disc_polygon_local, load_ltc_table
from ..reader import Bundle
from .graph import albedo_inputs

__all__ = ["DISC_POLYGON_VERTICES", "shading_cells", "uv_differences", "light_polygons", "light_radiance",
           "light_area", "light_sample_table", "mip_pyramid", "pair_visibility", "AnalyticShader"]

#: K of a disc's polygon (spec/analytic.md): the regular K-gon of the disc's area, vertex 0 on the
#: light-local +x axis (relight.ltc.disc_polygon_local); the torch renderer uses the same K
#: (relight.render.analytic.DISC_POLYGON_VERTICES, a test keeps them equal).
DISC_POLYGON_VERTICES = 32
#: Subsample x light x segment elements per graph call: the widest tensors are [S, J, E, 3] float32
#: (E = V + 3 segments after the three clips), so 2^19 keeps each at 6 MiB.
CHUNK_SEGMENTS = 1 << 19
#: Mixed-pair x sample elements per graph call ([Q, K, 3] float32 tensors: 12 MiB each).
CHUNK_PAIR_SAMPLES = 1 << 20


def shading_cells(covered: np.ndarray, surface: np.ndarray, S: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Representatives of the shading cells (analytic design: shading rate).

    Args:
        covered: bool [H S, W S], the covered shading subsamples (bundle.md §8.5).
        surface: int [H S, W S], their surface ids.
        S: shading subsamples per pixel side; k: cells per pixel side (k divides S).

    Returns:
        (flat indices into the [H S, W S] grid of the representatives, ascending; their subsample
        counts, int64). For each surface in each cell the representative is its first covered
        subsample in row-major order; it stands for all of that surface's covered subsamples in
        the cell (resolve weight count / S^2). k = S gives every covered subsample, count 1.
    """
    hs, ws = covered.shape
    c = S // k
    flat = np.flatnonzero(covered)
    rows, cols = flat // ws, flat % ws
    cell = (rows // c) * (ws // c) + cols // c
    key = cell.astype(np.int64) * (int(surface.max(initial=0)) + 1) + surface.reshape(-1)[flat]
    # flat is ascending (row-major), so the first occurrence of a key is the cell's first subsample
    _, first, counts = np.unique(key, return_index=True, return_counts=True)
    order = np.argsort(flat[first], kind="stable")
    return flat[first][order], counts[order].astype(np.int64)


def uv_differences(flat: np.ndarray, shape: tuple[int, int], S: int, su: int, uv: np.ndarray, uv_surface: np.ndarray,
                   surface: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """``width`` x the (u, v) differences from each representative's UV subsample to its neighbours.

    Args:
        flat: int [m] flat indices of the representatives in the shading grid ``shape`` = (H S, W S).
        su: UV subsamples per pixel side; uv: float [H su, W su, 2]; uv_surface: int [H su, W su];
        surface: int [m] the representatives' surface ids; width: the shading cell's width in UV
            subsamples, c ssUV / S (c = S / k shading subsamples), the footprint's scale.

    Returns:
        (float32 [m, 4, 2] width x (uv(neighbour) - uv(here)) for x forward, x backward, y forward, y
        backward, 0 where absent; float32 [m, 4] 1 where that neighbour exists: inside the UV grid
        with the same surface id). The differences are taken in float64 and rounded once.
    """
    hs, ws = shape
    rows, cols = flat // ws, flat % ws
    uy, ux = rows * su // S, cols * su // S
    hu, wu = uv_surface.shape
    here = uv[uy, ux].astype(np.float64)
    out = np.zeros((len(flat), 4, 2), np.float64)
    ok = np.zeros((len(flat), 4), np.float32)
    for j, (dy, dx) in enumerate(((0, 1), (0, -1), (1, 0), (-1, 0))):
        ny, nx = uy + dy, ux + dx
        inside = (ny >= 0) & (ny < hu) & (nx >= 0) & (nx < wu)
        nyc, nxc = np.clip(ny, 0, hu - 1), np.clip(nx, 0, wu - 1)
        same = inside & (uv_surface[nyc, nxc] == surface)
        d = uv[nyc, nxc].astype(np.float64) - here
        sign = 1.0 if (dy, dx) in ((0, 1), (1, 0)) else -1.0  # backward difference = here - neighbour
        out[same, j] = sign * d[same] * width
        ok[same, j] = 1.0
    return out.astype(np.float32), ok


def light_polygons(b: Bundle, disc_vertices: int = DISC_POLYGON_VERTICES) -> dict[str, np.ndarray]:
    """Each light's polygon (spec/analytic.md), float64 then rounded once to float32:
    ``light_center`` [J,3] c_l camera-relative; ``light_offsets`` [J,V,3] vertices o_i - c_l (a
    rect's corners (+-w/2, +-h/2), a disc's regular K-gon of its area, mapped by the light's 3x3
    block), wound so that sum o_i x o_i+1 points along -n_l (then for a point on the emitting side
    every great-circle normal points into the polygon); ``light_edges`` o_i+1 - o_i;
    ``light_cross`` o_i x o_i+1; ``light_normal`` n_l. A light with fewer than V = max vertices
    repeats its last vertex (zero-length edges contribute nothing)."""
    m = b.manifest
    cam = np.asarray(m.camera.position, np.float64)
    polys, centers, normals = [], [], []
    for light in m.lights:
        M = np.asarray(light.transform, dtype=np.float64)
        if light.shape == "disk":
            local = disc_polygon_local(float(light.radius), int(disc_vertices))
        else:
            hw, hh = 0.5 * float(light.width), 0.5 * float(light.height)
            local = np.array([[hw, hh], [-hw, hh], [-hw, -hh], [hw, -hh]], dtype=np.float64)
        off = np.c_[local, np.zeros(len(local))] @ M[:3, :3].T
        n_l = M[:3, :3] @ np.array([0.0, 0.0, -1.0])
        n_l /= np.linalg.norm(n_l)
        if float(np.cross(off, np.roll(off, -1, axis=0)).sum(0) @ n_l) > 0:
            off = off[::-1].copy()
        polys.append(off)
        centers.append(M[:3, 3] - cam)
        normals.append(n_l)
    V = max(len(p) for p in polys)
    off = np.stack([np.concatenate([p, np.repeat(p[-1:], V - len(p), axis=0)]) for p in polys])  # [J,V,3]
    nxt = np.roll(off, -1, axis=1)
    f = lambda a: np.ascontiguousarray(a, dtype=np.float32)
    return {"light_center": f(np.stack(centers)), "light_offsets": f(off), "light_edges": f(nxt - off),
            "light_cross": f(np.cross(off, nxt)), "light_normal": f(np.stack(normals))}


def light_radiance(b: Bundle, look: ResolvedLook | None) -> np.ndarray:
    """L_e of each light with the look's multipliers (shading.md §9), float64 rounded to float32 [J,3]."""
    out = []
    for light in b.manifest.lights:
        le = np.asarray(light.color, np.float64) * light.intensity * 2.0 ** light.exposure
        if light.normalize:
            le = le / light_area(light)
        if look is not None:
            ll = look.lights[light.name]
            le = le * np.asarray(ll.color_multiplier, np.float64) * ll.intensity_multiplier
        out.append(le)
    return np.asarray(out, dtype=np.float32)


def light_sample_table(b: Bundle) -> tuple[np.ndarray, np.ndarray]:
    """Every light's stored samples, padded to K = 32 x the most words of any light:
    (float32 [J,K,3] camera-relative positions y, computed in float64 and rounded once, shading.md
    §9 and §15 item 1; float32 [J,K] mask, 1 for k < N_l)."""
    m = b.manifest
    cam = np.asarray(m.camera.position, np.float64)
    K = 32 * max(light.num_words for light in m.lights)
    pos = np.zeros((len(m.lights), K, 3), np.float64)
    mask = np.zeros((len(m.lights), K), np.float32)
    for j, light in enumerate(m.lights):
        M = np.asarray(light.transform, dtype=np.float64)
        n = light.num_samples
        local = np.zeros((n, 4))
        local[:, :2] = light.samples
        local[:, 3] = 1.0
        pos[j, :n] = (local @ M.T)[:, :3] - cam
        pos[j, n:] = pos[j, :1]  # padding: a real position (masked), so no inf/NaN enters the graph
        mask[j, :n] = 1.0
    return pos.astype(np.float32), mask


def mip_pyramid(t: np.ndarray) -> list[np.ndarray]:
    """The mip pyramid of per-texel vectors (analytic design: prefiltering), float64 levels.

    Level 0 is ``t`` ([H, W, 3], row 0 = top) widened to float64 and renormalised there (a float32
    unit vector's length is 1 only to ~6e-8, which Toksvig would read as filtering at huge
    shininess; relight.render.prefilter does the same); level l has W_l = ceil(W_{l-1} / 2), H_l likewise,
    and texel (i, j) is the mean of level l-1's texels (2i, 2j), (2i+1, 2j), (2i, 2j+1),
    (2i+1, 2j+1), indices modulo (W_{l-1}, H_{l-1}); not renormalised; down to 1 x 1.
    """
    t0 = np.asarray(t, np.float64)
    ln = np.linalg.norm(t0, axis=-1, keepdims=True)
    levels = [t0 / np.where(ln > 0, ln, 1.0)]
    while levels[-1].shape[0] > 1 or levels[-1].shape[1] > 1:
        p = levels[-1]
        h, w = p.shape[:2]
        hn, wn = (h + 1) // 2, (w + 1) // 2
        r0, r1 = (2 * np.arange(hn)) % h, (2 * np.arange(hn) + 1) % h
        c0, c1 = (2 * np.arange(wn)) % w, (2 * np.arange(wn) + 1) % w
        levels.append(0.25 * (p[r0][:, c0] + p[r0][:, c1] + p[r1][:, c0] + p[r1][:, c1]))
    return levels


def pair_visibility(words: np.ndarray, offsets: list[int], num_words: list[int], num_samples: list[int]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Page classes and mixed pairs from the per-subsample visibility words.

    Args:
        words: int64 [m, total words] per subsample, lights concatenated (OnnxRenderer's layout:
            class 1 pages all ones, class 0 all zero, padding bits cleared).
        offsets, num_words, num_samples: per light, its first word, words and N_l.

    Returns:
        (cls int8 [m, J]: 0 no stored sample visible, 1 all visible, 2 some; for each pair of class
        2 in row-major order its subsample and light, int64 [Q, 2]; their words as 16-bit halves,
        float32 [Q, 2 Wmax]). A pair whose N_l bits are all 1 (all 0) is classed lit (occluded):
        its ratio would be exactly 1 (0) anyway, since the sums with and without V are then the
        same float32 sums (or the one with V is 0).
    """
    m, J = words.shape[0], len(offsets)
    cls = np.zeros((m, J), np.int8)
    for j, (o, nw, n) in enumerate(zip(offsets, num_words, num_samples)):
        w = words[:, o:o + nw]
        full = np.full(nw, 0xFFFFFFFF, np.int64)
        if n % 32:
            full[-1] = (1 << (n % 32)) - 1
        allv = (w == full).all(axis=1)
        nonev = (w == 0).all(axis=1)
        cls[:, j] = np.where(allv, 1, np.where(nonev, 0, 2))
    pairs = np.argwhere(cls == 2)  # row-major: by subsample, then light
    return cls, pairs, _halves(words, pairs, offsets, num_words)


def _halves(words: np.ndarray, pairs: np.ndarray, offsets: list[int], num_words: list[int]) -> np.ndarray:
    """The pairs' light words as 16-bit halves, float32 [Q, 2 Wmax] (the graph's ``pair_vis``)."""
    wmax = max(num_words)
    halves = np.zeros((len(pairs), 2 * wmax), np.float32)
    for j, (o, nw) in enumerate(zip(offsets, num_words)):
        sel = pairs[:, 1] == j
        w = words[pairs[sel, 0], o:o + nw]
        h = np.zeros((int(sel.sum()), 2 * wmax), np.float32)
        h[:, 0:2 * nw:2] = w & 0xFFFF
        h[:, 1:2 * nw:2] = w >> 16
        halves[sel] = h
    return halves


def light_area(light) -> float:
    """A_l of shading.md §9 (the transform's uniform scale applied), float64."""
    M = np.asarray(light.transform, dtype=np.float64)
    s = abs(np.linalg.det(M[:3, :3])) ** (1.0 / 3.0)
    return math.pi * (light.radius * s) ** 2 if light.shape == "disk" else (light.width * s) * (light.height * s)


@dataclass
class _Chunk:
    """One graph call's rows: subsample indices (into the renderer's work arrays) and their pairs."""

    rows: np.ndarray
    pair_rows: np.ndarray


class AnalyticShader:
    """Drives the analytic graph for an :class:`relight.onnx.runtime.OnnxRenderer` (its bundle,
    decoded maps and per-subsample arrays): prepares the look-independent inputs once, the
    material table and pyramids per look, calls the graph in chunks and returns L_o per subsample.
    ``estimator`` "mc" runs the graph's Monte Carlo sums (shading.md §11) over every pair whose page
    is not occluded: the Monte Carlo estimator with the prefiltered lookup (spec/analytic.md §6)."""

    def __init__(self, renderer, session, prefilter: bool, cell: int, estimator: str = "analytic") -> None:
        self.r = renderer
        self.session = session
        self.prefilter = bool(prefilter)
        self.estimator = estimator
        b, m = renderer.bundle, renderer.bundle.manifest
        self.polygons = light_polygons(b)
        self.sample_pos, self.sample_mask = light_sample_table(b)
        offsets = list(np.cumsum([0] + [l.num_words for l in m.lights])[:-1])
        nw, ns = [l.num_words for l in m.lights], [l.num_samples for l in m.lights]
        self.cls, self.pairs, self.halves = pair_visibility(renderer.words, offsets, nw, ns)
        if estimator == "mc":  # the Monte Carlo sums over every pair whose page is not occluded
            self.cls = np.where(self.cls == 0, 0, 2).astype(np.int8)
            self.pairs = np.argwhere(self.cls == 2)
            self.halves = _halves(renderer.words, self.pairs, offsets, nw)
        self.mc_weight = np.array([light_area(l) / l.num_samples for l in m.lights], np.float32)
        H, W = renderer.shape
        flat = renderer.flat_index[renderer.work]
        surf = np.array([m.surfaces[i].surface_id for i in renderer.material[renderer.work]], dtype=np.int64)
        if self.prefilter:
            u = b.uv()
            width = cell * m.ss_uv / renderer.rate  # the cell's width in UV subsamples
            self.uv_diff, self.uv_ok = uv_differences(flat, (H, W), renderer.rate, m.ss_uv, u.uv, u.surface_id, surf, width)
        else:
            self.uv_diff = np.zeros((len(flat), 4, 2), np.float32)
            self.uv_ok = np.zeros((len(flat), 4), np.float32)
        t = load_ltc_table()
        na, nm = t.alpha.size, t.mu.size
        cols = {"m00": t.minv[..., 0, 0], "m02": t.minv[..., 0, 2], "m20": t.minv[..., 2, 0], "m22": t.minv[..., 2, 2],
                "E1": t.e1, "E5": t.e5}
        self.ltc_table = np.stack([cols[c] for c in LTC_CHANNELS], axis=-1).reshape(na * nm, -1).astype(np.float32)
        self.ltc_grid = np.array([na, nm, t.alpha_min, t.alpha_power], np.float32)
        self._pyramids: dict[int, tuple[np.ndarray, list[np.ndarray]]] = {}
        J = len(m.lights)
        V = self.polygons["light_offsets"].shape[1]
        K = self.sample_pos.shape[1]
        self.chunks = self._plan(J * (V + 3), K)
        self.stats = {"subsample_lights": int(self.cls.size), "ratio_pairs": int(len(self.pairs)),
                      "occluded_pairs": int((self.cls == 0).sum())}

    def _plan(self, per_row: int, K: int) -> list[_Chunk]:
        """Split the work rows so that each call stays within both element budgets."""
        n = self.cls.shape[0]
        pairs_per_row = np.bincount(self.pairs[:, 0], minlength=n) if len(self.pairs) else np.zeros(n, np.int64)
        chunks, a = [], 0
        pair_start = np.concatenate([[0], np.cumsum(pairs_per_row)])
        max_rows = max(1, CHUNK_SEGMENTS // per_row)
        max_pairs = max(1, CHUNK_PAIR_SAMPLES // K)
        while a < n:
            e = min(n, a + max_rows)
            # the most rows whose pairs fit the budget (at least one row per chunk)
            lim = int(np.searchsorted(pair_start, pair_start[a] + max_pairs, side="right")) - 1
            e = max(a + 1, min(e, lim))
            chunks.append(_Chunk(np.arange(a, e), np.arange(pair_start[a], pair_start[e])))
            a = e
        return chunks

    def _material_tables(self, look: ResolvedLook) -> dict[str, np.ndarray]:
        """Material rows, each map's mip pyramid (level 0 only without prefiltering) and the level table."""
        m = self.r.bundle.manifest
        M = len(m.surfaces)
        color = np.zeros((M, 3), np.float32)
        params = np.zeros((M, 4), np.float32)
        uvt = np.zeros((M, 6), np.float32)
        mmip = np.zeros((M, 2), np.int32)  # unmapped rows: level row 0, the 1x1 flat map, top level 0
        energy = np.zeros(M, np.float32)
        texels = [np.array([[0.0, 0.0, 1.0, 0.0]], np.float32)]
        levels = [(0, 1, 1)]
        offset = 1
        for i, s in enumerate(m.surfaces):
            sl = look.surfaces[s.name]
            mat = sl.material
            t = self.r._map(sl, s.name)
            color[i] = mat.base_color
            params[i] = (mat.reflectivity, mat.r0, mat.shininess, 0.0 if t is None else 1.0)
            energy[i] = 1.0 if mat.energy_compensation else 0.0
            th = math.radians(math.fmod(float(sl.uv_rotation_deg), 360.0))
            uvt[i] = (sl.uv_scale[0], sl.uv_scale[1], math.cos(th), math.sin(th), sl.uv_offset[0], sl.uv_offset[1])
            if t is None:
                continue
            pyr = self._pyramid(t) if self.prefilter else mip_pyramid(t)[:1]
            mmip[i] = (len(levels), len(pyr) - 1)
            for li, lv in enumerate(pyr):
                levels.append((offset, lv.shape[1], lv.shape[0]))
                v = lv.reshape(-1, 3)
                deficit = np.zeros(len(v)) if li == 0 else 1.0 - np.einsum("ij,ij->i", v, v)  # level 0 is unit
                texels.append(np.c_[v, deficit].astype(np.float32))
                offset += lv.shape[0] * lv.shape[1]
        return {"mat_base_color": color, "mat_params": params, "mat_uv": uvt, "mat_mip": mmip, "mat_energy": energy,
                "mip_levels": np.asarray(levels, np.int32), "texels": np.concatenate(texels), **albedo_inputs()}

    def _pyramid(self, t: np.ndarray) -> list[np.ndarray]:
        """The pyramid of a decoded map, cached with the map (the renderer caches decoded maps)."""
        hit = self._pyramids.get(id(t))
        if hit is None or hit[0] is not t:
            hit = self._pyramids[id(t)] = (t, mip_pyramid(t))
        return hit[1]

    def shade(self, look: ResolvedLook) -> np.ndarray:
        """L_o of every work row of the renderer (float32 [rows, 3]) under ``look``."""
        r = self.r
        tables = self._material_tables(look)
        common = {**self.polygons, "light_radiance": light_radiance(r.bundle, look), "sample_pos": self.sample_pos,
                  "sample_mask": self.sample_mask, **tables, "prefilter": np.array([1.0 if self.prefilter else 0.0], np.float32),
                  "estimator": np.array([1.0 if self.estimator == "mc" else 0.0], np.float32), "mc_weight": self.mc_weight,
                  "ltc_table": self.ltc_table, "ltc_grid": self.ltc_grid}
        work = r.work
        L = np.zeros((len(work), 3), np.float32)
        for ch in self.chunks:
            idx = work[ch.rows]
            pr = self.pairs[ch.pair_rows]
            q = len(pr)
            ratio_index = np.where(self.cls[ch.rows] == 1, q, q + 1).astype(np.int32)
            ratio_index[pr[:, 0] - ch.rows[0], pr[:, 1]] = np.arange(q, dtype=np.int32)
            feeds = {"P": r.P[idx], "N": r.N[idx], "T": r.T[idx], "UV": r.UV[idx],
                     "uv_diff": self.uv_diff[ch.rows], "uv_diff_ok": self.uv_ok[ch.rows],
                     "material": r.material[idx].astype(np.int32), "ratio_index": ratio_index,
                     "pair_subsample": (pr[:, 0] - ch.rows[0]).astype(np.int32), "pair_light": pr[:, 1].astype(np.int32),
                     "pair_vis": self.halves[ch.pair_rows], **common}
            L[ch.rows] = self.session.run(["L_o"], feeds)[0]
        return L
