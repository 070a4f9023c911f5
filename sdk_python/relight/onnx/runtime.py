"""``OnnxRenderer``: drives the shading graph (relight.onnx.graph) with onnxruntime, chunk by chunk.

The host side does what the graph leaves to it (spec/onnx.md §3): it maps shading subsamples to
their geometry and UV subsamples and keeps the covered ones, expands the sparse visibility pages
into per-subsample words, computes the light samples in float64 and rounds them once, builds the
material table and the texel array from a look, and resolves and composites the image.
"""

from __future__ import annotations

import math
import os

import numpy as np
import onnx
import onnxruntime as ort

from ..errors import InvalidRequest, Location, RelightError
from ..features import require_features
from ..limits import check_finite_image
from ..look import ResolvedLook, SurfaceLook, load_look, read_map_file, resolve_look
from ..maps import MapError, MapTooLarge, load_height_map, load_normal_map
from ..model import NO_PAGE, PAGE_LIT, PAGE_MIXED
from ..reader import Bundle, open_bundle
from ..reshading import IndirectImages, coverage_fractions, dind, read_indirect
from ..threads import ONNX_RESERVED_CORES, choose_threads
from ..validate import validate
from .analytic_graph import build_analytic_graph
from .analytic_host import AnalyticShader, shading_cells
from .graph import GRAPH_FEATURES, albedo_inputs, build_graph

__all__ = ["OnnxRenderer", "light_samples", "session_options", "check_request", "DEFAULT_CHUNK_ELEMENTS"]

ESTIMATORS = ("mc", "analytic")


def check_request(estimator: str, prefilter: bool, shading_rate: int | None, S: int) -> tuple[str, bool, int]:
    """The resolved (estimator, prefilter, shading rate k) of a request, or ValueError naming the
    argument: estimator one of ESTIMATORS; k an integer from 1 to S that divides S (None: S), else
    relight.errors.InvalidRequest (a ValueError; relight render exits 2, spec/analytic.md §1)."""
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator={estimator!r}: use one of {list(ESTIMATORS)}")
    k = S if shading_rate is None else shading_rate
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= S or S % k:
        detail = (f"use a whole number k from 1 to S = {S} that divides S (k x k shading cells per pixel), "
                  "or None for every subsample")
        raise InvalidRequest(f"shading_rate={shading_rate!r}: {detail}", detail)
    return estimator, bool(prefilter), int(k)

#: Subsample x sample pairs per graph call: the graph's widest tensors are [S, K, 3] float32, so
#: 2^21 pairs keep each at 24 MiB and the whole call well under 1 GiB of intermediates.
DEFAULT_CHUNK_ELEMENTS = 1 << 21


def session_options(threads: int | None = None, spinning: bool = False) -> ort.SessionOptions:
    """onnxruntime session options of the renderer: ``threads`` intra-op threads
    (:func:`relight.threads.choose_threads`: explicit, else RELIGHT_NUM_THREADS, else
    OMP_NUM_THREADS, else the usable physical cores, at most 8); one inter-op thread with sequential execution (the graph is one
    chain of operators per chunk, with no independent branches worth running side by side); and
    no spin-waiting unless ``spinning`` (a spinning pool thread burns the time slice its partners
    need on a busy CPU, see relight.threads)."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = choose_threads(threads, ONNX_RESERVED_CORES)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    flag = "1" if spinning else "0"
    so.add_session_config_entry("session.intra_op.allow_spinning", flag)
    so.add_session_config_entry("session.inter_op.allow_spinning", flag)
    return so


def light_samples(b: Bundle, look: ResolvedLook | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """Light samples of all lights, each light padded to whole words: (pos [K,3], normal [K,3],
    weight [K,3]) float32 with K = 32 * total words, and the word offset of each light. Positions
    are computed in float64 and camera-relative (spec §9, §15 item 1) before rounding."""
    m = b.manifest
    cam = m.camera.position
    pos, nrm, wgt, offsets = [], [], [], []
    words = 0
    for light in m.lights:
        M = np.asarray(light.transform, dtype=np.float64)
        s = abs(np.linalg.det(M[:3, :3])) ** (1.0 / 3.0)
        area = math.pi * (light.radius * s) ** 2 if light.shape == "disk" else (light.width * s) * (light.height * s)
        le = np.asarray(light.color, np.float64) * light.intensity * 2.0 ** light.exposure
        if light.normalize:
            le = le / area
        if look is not None:
            ll = look.lights[light.name]
            le = le * np.asarray(ll.color_multiplier, np.float64) * ll.intensity_multiplier
        n_l = M[:3, :3] @ np.array([0.0, 0.0, -1.0])
        n_l /= np.linalg.norm(n_l)
        k = light.num_samples
        kp = light.num_words * 32
        local = np.zeros((kp, 4))
        local[:k, :2] = light.samples
        local[:, 3] = 1.0
        y = (local @ M.T)[:, :3] - cam
        w = np.zeros((kp, 3))
        w[:k] = le * (area / k)
        pos.append(y)
        nrm.append(np.broadcast_to(n_l, (kp, 3)))
        wgt.append(w)
        offsets.append(words)
        words += light.num_words
    return (np.concatenate(pos).astype(np.float32), np.concatenate(nrm).astype(np.float32),
            np.concatenate(wgt).astype(np.float32), offsets)


class OnnxRenderer:
    """Re-shade a bundle with the ONNX graph on onnxruntime.

    bundle: a path or an opened :class:`relight.Bundle`. providers: onnxruntime execution providers
    (default ["CPUExecutionProvider"]; "CUDAExecutionProvider" where a GPU is present).
    model: an exported graph file (``relight export-onnx``); built in memory when omitted.
    threads: intra-op threads of the session (None: RELIGHT_NUM_THREADS, else OMP_NUM_THREADS, else
    the usable physical cores, at most 8; ValueError for a count that is not a whole number from 1 to 1024);
    spinning: let idle pool threads spin-wait (faster on an otherwise idle CPU, far slower on a
    busy one; default off). The options used are :attr:`session_options`.
    indirect: re-shade the stored indirect light in delta mode (spec/indirect.md, relight.reshading):
    None = when the bundle declares composite:indirect; False = never (not loaded); True = require it
    (ValueError if not declared).
    estimator: "mc" (spec/shading.md §11, the graph of relight.onnx.graph) or "analytic"
    (spec/analytic.md, the graph of relight.onnx.analytic_graph, hosted by
    relight.onnx.analytic_host); prefilter: mip-mapped map lookups and Toksvig's shininess (with
    "mc" the analytic graph's Monte Carlo sums run, as its lookup is the one that prefilters);
    shading_rate: k x k shading cells per pixel (None: S = max(ssGeometry, ssUV), every subsample;
    k must divide S). As relight.render.Renderer: ValueError for a value outside these, naming the
    argument. ``model`` must then be the graph the request runs: the analytic one for "analytic"
    or prefiltering.
    """

    def __init__(self, bundle: Bundle | str | os.PathLike, providers: list[str] | None = None,
                 model: str | os.PathLike | None = None, chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
                 validate_bundle: bool = True, threads: int | None = None, spinning: bool = False,
                 indirect: bool | None = None, estimator: str = "mc", prefilter: bool = False,
                 shading_rate: int | None = None) -> None:
        self.session_options = session_options(threads, spinning)
        self.threads = self.session_options.intra_op_num_threads
        self.bundle = bundle if isinstance(bundle, Bundle) else open_bundle(bundle)
        m = self.bundle.manifest
        if validate_bundle:
            # A runtime never makes an image from a bundle the validator rejects (conformance/README.md).
            rep = validate(self.bundle.path, memory_limit=self.bundle.memory_limit)
            if rep.errors:
                raise RelightError.from_finding(rep.errors[0])
        require_features(m, GRAPH_FEATURES, "onnx")
        providers = providers or ["CPUExecutionProvider"]
        missing = [p for p in providers if p not in ort.get_available_providers()]
        if missing:
            raise ValueError(f"onnxruntime execution provider(s) {missing} not available here; "
                             f"available: {ort.get_available_providers()}")
        self.estimator, self.prefilter, self.shading_rate = check_request(
            estimator, prefilter, shading_rate, max(m.ss_geometry, m.ss_uv))
        if model is not None:
            proto = onnx.load(str(model))
        else:
            proto = build_analytic_graph() if self.estimator == "analytic" or self.prefilter else build_graph()
        self.session = ort.InferenceSession(proto.SerializeToString(), sess_options=self.session_options,
                                            providers=providers)
        self.chunk_elements = chunk_elements
        self._maps: dict[tuple, np.ndarray] = {}
        self._base: np.ndarray | None = None
        self._prepare()
        self._analytic = None
        if self.estimator == "analytic" or self.prefilter:
            self._analytic = AnalyticShader(self, self.session, self.prefilter, self.rate // self.shading_rate,
                                            self.estimator)
        self.indirect: IndirectImages | None = None
        declared = "composite:indirect" in m.features
        if indirect and not declared:
            raise ValueError(f"indirect=True: {self.bundle.path} does not declare composite:indirect "
                             f"(it declares {sorted(m.features)})")
        if declared and indirect is not False:
            self.indirect = self._load_indirect()

    # -- loading, once -------------------------------------------------------------------------
    def _prepare(self) -> None:
        b, m = self.bundle, self.bundle.manifest
        sg, su = m.ss_geometry, m.ss_uv
        S = max(sg, su)
        self.rate = S
        H, W = m.height * S, m.width * S
        rows, cols = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
        gy, gx = rows * sg // S, cols * sg // S
        uy, ux = rows * su // S, cols * su // S
        g, u = b.geometry(), b.uv()
        gid = g.surface_id[gy, gx]
        # shading.md §11: a subsample at the camera position (x = 0) has no w_o and contributes 0
        covered = (gid != 0) & (gid == u.surface_id[uy, ux]) & g.P[gy, gx].any(axis=-1)
        # Shading cells: one representative per surface and cell, weighted by its coverage (None: k = S).
        self.cell_weights = None
        if self.shading_rate != S:
            reps, counts = shading_cells(covered, gid, S, self.shading_rate)
            covered = np.zeros_like(covered)
            covered.flat[reps] = True
            self.cell_weights = counts / float(S * S)
        self.flat_index = np.flatnonzero(covered)
        gy, gx, uy, ux = gy[covered], gx[covered], uy[covered], ux[covered]
        row_of = {s.surface_id: i for i, s in enumerate(m.surfaces)}
        self.material = np.array([row_of[int(i)] for i in gid[covered]], dtype=np.int64)
        self.P = g.P[gy, gx].astype(np.float32)
        self.N = g.N[gy, gx].astype(np.float32)
        self.T = g.T[gy, gx].astype(np.float32)
        self.UV = u.uv[uy, ux].astype(np.float32)
        total_words = sum(l.num_words for l in m.lights)
        words = np.zeros((len(self.flat_index), total_words), dtype=np.int64)
        p = m.page_size
        off = 0
        for light in m.lights:
            vis = b.visibility(light.index)
            py, px = gy // p, gx // p
            cls = vis.page_class[py, px]
            nw = light.num_words
            rem = light.num_samples % 32
            full = np.full(nw, 0xFFFFFFFF, dtype=np.int64)
            if rem:
                full[-1] = (1 << rem) - 1
            words[cls == PAGE_LIT, off:off + nw] = full
            mixed = cls == PAGE_MIXED
            if mixed.any():
                q = vis.page_index[py[mixed], px[mixed]]
                if (q == NO_PAGE).any():
                    raise RelightError("RB-VIS-003", Location(file=m.files.get("pageTable")), pixel="?",
                                       light=light.name, detail="mixed page without a pool page")
                wds = vis.pool[q.astype(np.int64), gy[mixed] - py[mixed] * p, gx[mixed] - px[mixed] * p]
                words[mixed, off:off + nw] = wds.astype(np.int64)
                if rem:
                    words[mixed, off + nw - 1] &= (1 << rem) - 1  # padding bits MUST be ignored
            off += nw
        # Subsamples that see no sample of any light need no work at all (spec §15 item 7).
        lit = words.any(axis=1)
        self.work = np.flatnonzero(lit)
        self.words = words[lit]
        self.shape = (H, W)

    def _load_indirect(self) -> IndirectImages:
        """The stored terms and E images, with c_sigma from this bundle's coverage (host side)."""
        b, m = self.bundle, self.bundle.manifest
        data = read_indirect(b)
        g, u = b.geometry(), b.uv()
        cov = coverage_fractions(g.surface_id, u.surface_id, ~g.P.any(axis=-1), m.width, m.height, m.ss_geometry,
                                 m.ss_uv, sorted(data.E))
        return IndirectImages(data.terms, {sid: np.asarray(e, np.float32) for sid, e in data.E.items()}, cov)

    def clear_cache(self) -> None:
        """Forget D(base) of delta mode: the next delta render shades the base look again
        (benchmarks time full renders this way). Decoded maps stay cached."""
        self._base = None

    # -- looks ---------------------------------------------------------------------------------
    def resolve(self, look: ResolvedLook | dict | str | os.PathLike | None) -> ResolvedLook:
        """A look file path, a look dict (paths relative to the working directory), a ResolvedLook,
        or None (the bundle's default materials)."""
        m = self.bundle.manifest
        if isinstance(look, ResolvedLook):
            return look
        if look is None:  # as the torch renderer: the base look, else the default materials
            if self.bundle.base_look is not None:
                return self.base_look()
            return resolve_look({"relightLook": "1.0"}, m, None, "<defaults>")
        if isinstance(look, dict):
            return resolve_look(look, m, os.getcwd(), "<look>")
        return load_look(look, m)

    def base_look(self) -> ResolvedLook:
        """The bundle's base look, resolved (its map paths are bundle-relative)."""
        b = self.bundle
        if b.base_look is None:
            raise RelightError("RB-BTY-002", Location(file="bundle.usda"), detail="the bundle has no base look")
        return resolve_look(b.base_look, b.manifest, None, "bundle.usda#baseLook")

    def _map(self, sl: SurfaceLook, where: str) -> np.ndarray | None:
        path = sl.normal_map or sl.height_map
        if not path:
            return None
        key = (path, sl.in_bundle, bool(sl.height_map), sl.height_scale)
        if key not in self._maps:
            data = read_map_file(self.bundle, path, sl.in_bundle, Location(file=path))
            try:
                t = load_height_map(data, path, sl.height_scale) if sl.height_map else load_normal_map(data, path)
            except MapTooLarge as e:
                raise RelightError("RB-MEM-001", Location(file=path), what=f"map {path} ({e.texels} texels)",
                                   need=e.need_bytes, limit=e.limit_bytes) from e
            except MapError as e:
                raise RelightError("RB-LOOK-003", Location(file=path), path=path, detail=str(e)) from e
            self._maps[key] = t
        return self._maps[key]

    def _tables(self, look: ResolvedLook) -> dict[str, np.ndarray]:
        m = self.bundle.manifest
        M = len(m.surfaces)
        color = np.zeros((M, 3), np.float32)
        params = np.zeros((M, 4), np.float32)
        energy = np.zeros(M, np.float32)
        uvt = np.zeros((M, 6), np.float32)
        mmap = np.zeros((M, 3), np.int64)
        texels = [np.array([[0.0, 0.0, 1.0]], np.float32)]  # a 1x1 flat map for unmapped rows
        mmap[:] = (0, 1, 1)
        offset = 1
        for i, s in enumerate(m.surfaces):
            sl = look.surfaces[s.name]
            mat = sl.material
            t = self._map(sl, s.name)
            color[i] = mat.base_color
            params[i] = (mat.reflectivity, mat.r0, mat.shininess, 0.0 if t is None else 1.0)
            energy[i] = 1.0 if mat.energy_compensation else 0.0
            th = math.radians(math.fmod(float(sl.uv_rotation_deg), 360.0))  # shading.md §4: reduced exactly first
            uvt[i] = (sl.uv_scale[0], sl.uv_scale[1], math.cos(th), math.sin(th), sl.uv_offset[0], sl.uv_offset[1])
            if t is not None:
                mmap[i] = (offset, t.shape[1], t.shape[0])
                texels.append(t.reshape(-1, 3).astype(np.float32))
                offset += t.shape[0] * t.shape[1]
        return {"mat_base_color": color, "mat_params": params, "mat_uv": uvt, "mat_map": mmap,
                "texels": np.concatenate(texels), "mat_energy": energy, **albedo_inputs()}

    # -- shading -------------------------------------------------------------------------------
    def direct(self, look: ResolvedLook) -> np.ndarray:
        """The resolved direct image D(look), float32 [H, W, 3] (spec §12)."""
        m = self.bundle.manifest
        L = self._analytic.shade(look) if self._analytic is not None else self._shade_mc(look)
        H, W = self.shape
        S = self.rate
        if self.cell_weights is not None:  # shading cells: each representative weighted by its coverage
            flat = self.flat_index[self.work]
            pix = (flat // W // S) * m.width + (flat % W) // S
            acc = np.zeros((m.height * m.width, 3), np.float64)
            np.add.at(acc, pix, L * self.cell_weights[self.work, None])
            return acc.reshape(m.height, m.width, 3).astype(np.float32)
        img = np.zeros((H * W, 3), np.float32)
        img[self.flat_index[self.work]] = L
        return img.reshape(m.height, S, m.width, S, 3).mean(axis=(1, 3), dtype=np.float64).astype(np.float32)

    def _shade_mc(self, look: ResolvedLook) -> np.ndarray:
        """L_o of every work row by the Monte Carlo graph (float32 [rows, 3])."""
        pos, nrm, wgt, _ = light_samples(self.bundle, look)
        tables = self._tables(look)
        K = pos.shape[0]
        L = np.zeros((len(self.work), 3), np.float32)
        step = max(1, self.chunk_elements // max(K, 1))
        for a in range(0, len(self.work), step):
            idx = self.work[a:a + step]
            feeds = {"P": self.P[idx], "N": self.N[idx], "T": self.T[idx], "UV": self.UV[idx],
                     "material": self.material[idx], "vis_words": self.words[a:a + step],
                     "sample_pos": pos, "sample_normal": nrm, "sample_weight": wgt, **tables}
            L[a:a + step] = self.session.run(["L_o"], feeds)[0]
        return L

    def render(self, look: ResolvedLook | dict | str | os.PathLike | None = None, mode: str = "direct",
               indirect: bool | None = None) -> np.ndarray:
        """Render ``look`` in ``mode`` ('direct' or 'delta'); float32 [H, W, 3]. Delta mode adds
        Dind (the re-shaded indirect light) where the renderer holds indirect data, unless
        ``indirect`` is False: I = beauty + ((D(look) - D(base)) + Dind)."""
        if mode not in ("direct", "delta"):
            raise ValueError(f"mode must be 'direct' or 'delta', got {mode!r}")
        if indirect and self.indirect is None:
            raise ValueError("indirect=True: this renderer holds no indirect data")
        rl = self.resolve(look)
        d = self.direct(rl)
        if mode == "direct":
            check_finite_image(d)  # RB-SHD-001: never return a non-finite image
            return d
        b = self.bundle
        if "composite:delta" not in b.manifest.features:
            raise RelightError("RB-BTY-003", Location(file="bundle.usda", pointer="/customLayerData/relight/features"),
                               detail=f"features are {b.manifest.features}")
        if self._base is None:
            self._base = self.direct(self.base_look())
        change = d - self._base
        if self.indirect is not None and indirect is not False:
            surface_ids = {s.name: s.surface_id for s in b.manifest.surfaces}
            change = change + dind(self.indirect, rl, self.base_look(), surface_ids)
        img = b.beauty() + change
        check_finite_image(img)
        return img
