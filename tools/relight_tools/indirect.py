"""The indirect irradiance terms of ``composite:indirect`` (spec/indirect.md), computed with Mitsuba.

For every geometry subsample on a re-shadable surface sigma (its world point x0 and camera-facing
shading normal N^, exactly the bake's G-buffer values) the tracer estimates

    E_{sigma,t}(x0) = integral over the hemisphere of N^ of L_t(x0, w) (N^ . w) dw

where L_t is the radiance arriving along w by the paths of term t, *excluding* the emission of a light
reached straight from x0 (that is relight's direct term). Which term a path belongs to is decided by a
:class:`Scheme`, a small state machine run along the re-shadable surfaces at which the path bounced
*diffusely*, counted from x0 outwards (x0 itself excluded): :func:`bundle_scheme` is the bake's (its
first ``order`` bounces give the monomial; further bounces are folded, spec/indirect.md §3).

Estimator (per subsample, ``spp`` independent paths):

* w ~ cosine-weighted hemisphere of N^ (pdf (N^.w)/pi), so E = pi * mean(L); a direction below the
  geometric surface (N_g . w <= 0) carries no light;
* from x1 on: Mitsuba's path-tracing estimator exactly as its ``path`` integrator forms it (emitter
  sampling and BSDF sampling combined by the power heuristic, Russian roulette from ``rr_depth``,
  ``max_depth`` counted like Mitsuba: x0 has depth 0, emission is counted at depths 2..max_depth-1,
  emitter sampling at depths 1..max_depth-2), with the scene's own BSDFs (the re-shadable surfaces
  carry the ``relight`` BSDF of their base-look material, like the beauty);
* the diffuse/specular split at a re-shadable vertex: the ``relight`` BSDF is linear in its base
  colour rho, f = f_spec + f_diff with f_spec = the same BSDF with rho = 0. Emitter sampling adds
  beta f_diff L / p to the term one diffuse bounce further and beta f_spec L / p to the current one;
  a BSDF-sampled continuation picks the diffuse part with probability q = mean(f_diff) / mean(f)
  and weights it by f_diff / (p q) (the specular part by f_spec / (p (1 - q))), which is unbiased
  for each term separately. So the terms sum to the total indirect irradiance exactly in
  expectation (``tools/tests/test_tools_indirect.py`` checks it against Mitsuba's own ``path``
  integrator).

Memory is bounded: subsamples are traced in bands of whole pixel rows and wavefronts of at most
:data:`LANES_PER_WAVEFRONT` paths; per band only its subsamples' sums are kept.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from itertools import combinations_with_replacement
from types import ModuleType
from typing import Any, Callable

import numpy as np
from tqdm import tqdm

from relight.model import IndirectIrradiance

from .bsdf import RelightMaterial
from .scene import SceneError, SceneInfo, registry_id

__all__ = [
    "DEFAULT_ORDER",
    "DEFAULT_SPP",
    "DEFAULT_FOLD",
    "LANES_PER_WAVEFRONT",
    "IndirectTracer",
    "term_list",
    "Scheme",
    "FOLDS",
    "bundle_scheme",
    "study_scheme",
    "project",
    "collect",
    "scene_depths",
    "bounce_cap",
    "UNBOUNDED_CAP",
    "bake_indirect",
    "trace_pixels",
    "effective_albedo",
    "specular_albedo",
    "FRESNEL_MEAN_SCHLICK",
]

#: Order 1 with the fold "last" by default, chosen in ``relight_tools.indirect_study`` (spec/indirect.md
#: §5): on curved-tiny (walls grey -> blue, ideal parts) it takes delta's +151 % bias to +10 % with 25
#: terms (about 100 bytes per pixel), where "truncate" leaves +21 % and order 2 "last" (79 terms, ~2.5x
#: the bytes) +7 %; the rest is mostly the specular reflection of the changed light, which the spec's
#: formula does not model (spec/indirect.md §5).
DEFAULT_ORDER = 1
#: The fold of paths beyond the order (bundle_scheme); see spec/indirect.md §5.
DEFAULT_FOLD = "last"
#: Hemisphere paths per pixel (spread over its geometry subsamples). See spec/indirect.md §5.
DEFAULT_SPP = 256
#: Paths traced at once: the wavefront keeps ~300 bytes of state per path alive (ray, throughput,
#: term, RNG, the previous interaction), so 2^20 paths stay near 300 MB.
LANES_PER_WAVEFRONT = 1 << 20
#: Cosine-weighted hemispherical mean of Schlick's (1 - mu)^5: 2 * integral_0^1 (1 - mu)^5 mu dmu = 1/21.
FRESNEL_MEAN_SCHLICK = 1.0 / 21.0
#: Floats of per-term sums one wavefront keeps (128 MB): bounds the points per wavefront when a
#: scheme has many terms (the study sums into hundreds at once).
ACCUMULATOR_FLOATS = 1 << 25
#: Bounces counted for an unbounded max_depth: Russian roulette ends paths from depth 5; a
#: 16th bounce carries rho^16 (< 2 % at rho 0.78) of the light, and the cap folds longer paths in.
UNBOUNDED_CAP = 16
#: Largest finite half-precision value; terms above it are stored as FLOAT.
HALF_MAX = 65504.0
#: Mitsuba prints an unbounded max_depth (-1) as the uint32 maximum.
_UNBOUNDED = (1 << 32) - 1


def effective_albedo(base_color, reflectivity: float, r0: float) -> np.ndarray:
    """Diffuse effective albedo rt = rho (1 - r Fbar), Fbar = R0 + (1 - R0)/21 (spec/indirect.md §4),
    float64 [3]."""
    fbar = r0 + (1.0 - r0) * FRESNEL_MEAN_SCHLICK
    return np.asarray(base_color, np.float64) * (1.0 - reflectivity * fbar)


def specular_albedo(reflectivity: float, r0: float) -> float:
    """The specular lobe's share of reflected light, r Fbar (colourless): the energy the dielectric
    part reflects for a unit irradiance, taking the lobe to integrate to Fbar (shading.md §10 with the
    normalised Blinn-Phong D; exact up to the G term's grazing gain)."""
    return reflectivity * (r0 + (1.0 - r0) * FRESNEL_MEAN_SCHLICK)


def term_list(surface_ids: list[int], order: int) -> list[dict[int, int]]:
    """Every monomial of total degree 0..order over the surfaces: [{}] then degree 1 in surface-id
    order, then degree 2 (lexicographic in the sorted ids), ..."""
    if order < 0:
        raise ValueError(f"indirect order must be >= 0, got {order}")
    ids = sorted(surface_ids)
    out: list[dict[int, int]] = []
    for deg in range(order + 1):
        for combo in combinations_with_replacement(ids, deg):
            t: dict[int, int] = {}
            for sid in combo:
                t[sid] = t.get(sid, 0) + 1
            out.append(t)
    return out


def _key(t: dict[int, int]) -> tuple[tuple[int, int], ...]:
    return tuple(sorted(t.items()))


def _plus(t: dict[int, int], sid: int, n: int = 1) -> dict[int, int]:
    d = dict(t)
    d[sid] = d.get(sid, 0) + n
    return d


@dataclass(frozen=True)
class Scheme:
    """How paths are split into stored terms: a small state machine run along each path.

    A path starts in state 0; a diffuse bounce on re-shadable surface k (1-based, sorted surface-id
    order) moves it to ``table[state, k]`` (column 0, no re-shadable surface, keeps it); light it
    carries is accumulated into term ``output[state]``. ``states``: the state objects (hashable),
    ``terms``: the output terms (monomials {surface id: exponent} for a bundle)."""

    surface_ids: list[int]
    states: list
    table: np.ndarray  # uint32 [S, 1 + n]
    output: np.ndarray  # uint32 [S]
    terms: list

    @staticmethod
    def build(surface_ids: list[int], start, step: Callable, out: Callable, term_order: Callable | None = None,
              max_states: int = 100_000) -> "Scheme":
        """Enumerate the states reachable from ``start`` by ``step(state, sid) -> state`` (breadth first);
        ``out(state)`` is a state's term (hashable or a dict); terms sorted by ``term_order`` (default:
        first reached)."""
        ids = sorted(surface_ids)
        states, index = [start], {start: 0}
        rows: list[list[int]] = []
        i = 0
        while i < len(states):
            row = [i]
            for sid in ids:
                nxt = step(states[i], sid)
                if nxt not in index:
                    if len(states) >= max_states:
                        raise ValueError(f"more than {max_states} indirect states: lower the order or the cap")
                    index[nxt] = len(states)
                    states.append(nxt)
                row.append(index[nxt])
            rows.append(row)
            i += 1
        outs = [out(q) for q in states]
        keys = [(_key(o) if isinstance(o, dict) else o) for o in outs]
        uniq: dict = {}
        for k_, o in zip(keys, outs):
            uniq.setdefault(k_, o)
        order = sorted(uniq, key=term_order) if term_order else list(uniq)
        tix = {k_: j for j, k_ in enumerate(order)}
        return Scheme(ids, states, np.array(rows, np.uint32), np.array([tix[k_] for k_ in keys], np.uint32),
                      [uniq[k_] for k_ in order])


def _term_rank(ids: list[int]) -> Callable:
    """Sort key of monomial keys: total degree, then the exponent vector over the sorted ids, largest first."""
    def rank(key: tuple[tuple[int, int], ...]):
        d = dict(key)
        return (sum(d.values()), [-d.get(s, 0) for s in ids])
    return rank


#: The folds a bundle scheme can use for paths with more than ``order`` re-shadable diffuse bounces.
FOLDS = ("last", "truncate")


def bundle_scheme(surface_ids: list[int], order: int, fold: str = "last", cap: int = 8) -> Scheme:
    """The bake's split (spec/indirect.md §3). The first ``order`` re-shadable diffuse bounces of a
    path (counted from x0 outwards, x0 itself excluded) give its monomial; a further bounce

    * ``fold="last"``: adds to the exponent of the surface of the ``order``-th bounce (the tail of the
      path is attributed to the surface it last entered the counted part from), up to a total degree
      of ``cap``, beyond which it is not counted;
    * ``fold="truncate"``: is not counted (the tail keeps the base look's colour).

    With ``order`` 0 every path is in the constant term {} (the same incident light, re-shaded)."""
    if order < 0:
        raise ValueError(f"indirect order must be >= 0, got {order}")
    if fold not in FOLDS:
        raise ValueError(f"indirect fold {fold!r}: use one of {', '.join(FOLDS)}")
    if cap < order:
        raise ValueError(f"indirect cap {cap} is below the order {order}")
    ids = sorted(surface_ids)

    # state: (monomial key, surface of the order-th bounce or 0)
    def step(q, sid):
        key, last = q
        t = dict(key)
        deg = sum(t.values())
        if deg < order:
            return (_key(_plus(t, sid)), sid if deg + 1 == order else 0)
        if fold == "last" and order > 0 and deg < cap:
            return (_key(_plus(t, last)), last)
        return q

    return Scheme.build(ids, ((), 0), step, lambda q: dict(q[0]), _term_rank(ids))


def study_scheme(surface_ids: list[int], prefix: int, cap: int) -> Scheme:
    """The study's finest split: state = (the surfaces of the first ``prefix`` bounces in path order,
    the full monomial of all bounces up to total degree ``cap``); every state is its own term, so that
    any bundle scheme of order <= ``prefix`` (and the exact weight of every path) can be evaluated from
    one trace (:func:`project`)."""
    ids = sorted(surface_ids)

    def step(q, sid):
        seq, key = q
        t = dict(key)
        if sum(t.values()) >= cap:
            return q
        return (seq + (sid,) if len(seq) < prefix else seq, _key(_plus(t, sid)))

    return Scheme.build(ids, ((), ()), step, lambda q: q)


def project(study: Scheme, target: Scheme | None) -> tuple[list, np.ndarray]:
    """(target terms, index int64 [S]): the target term each of the study's states belongs to, found
    by running the target's machine along the state's bounce sequence (the prefix, then the remaining
    bounces of the monomial in any order: the target must not depend on their order, which holds for
    every bundle scheme of order <= the study's prefix). ``target`` None: the exact monomials (each
    state's full monomial as its own term). Sum with :func:`collect`."""
    if target is None:
        keys = sorted({q[1] for q in study.states}, key=_term_rank(study.surface_ids))
        ix = {k: j for j, k in enumerate(keys)}
        return [dict(k) for k in keys], np.array([ix[q[1]] for q in study.states], np.int64)
    col = {sid: k for k, sid in enumerate(target.surface_ids, start=1)}
    m = np.zeros(len(study.states), np.int64)
    for j, (seq, key) in enumerate(study.states):
        rest = dict(key)
        for sid in seq:
            rest[sid] -= 1
        state = 0
        for sid in list(seq) + [s for s, e in sorted(rest.items()) for _ in range(e)]:
            state = int(target.table[state, col[sid]])
        m[j] = target.output[state]
    return target.terms, m


def collect(E: np.ndarray, index: np.ndarray, n_terms: int) -> np.ndarray:
    """Sum E [n, S, 3] over states into terms: out [n, n_terms, 3], out[:, t] = sum of E[:, index == t]."""
    order = np.argsort(index, kind="stable")
    idx = index[order]
    starts = np.searchsorted(idx, np.arange(n_terms))
    present = np.zeros(n_terms, bool)
    present[np.unique(idx)] = True
    sums = np.add.reduceat(E[:, order], np.minimum(starts, len(idx) - 1), axis=1)
    return np.where(present[None, :, None], sums, 0.0)


def bounce_cap(max_depth: int) -> int:
    """Most re-shadable diffuse bounces a path of ``max_depth`` can make before its light is counted:
    x1 .. x_{max_depth-2} (emitter sampling stops there); UNBOUNDED_CAP for an unbounded depth."""
    return UNBOUNDED_CAP if max_depth == -1 else max(0, max_depth - 2)


def scene_depths(info: SceneInfo) -> tuple[int, int]:
    """(max_depth, rr_depth) of the scene's own integrator, Mitsuba's meaning (-1: unbounded). A scene
    without an integrator element gets Mitsuba's default ``path`` (max_depth -1, rr_depth 5); the
    ``direct`` integrator counts as max_depth 2. Raises SceneError for an integrator without a depth."""
    integ = info.scene.integrator()
    text = str(integ) if integ is not None else "PathIntegrator[max_depth = 4294967295, rr_depth = 5]"
    if text.startswith("DirectIntegrator"):
        return 2, 5
    m = re.search(r"max_depth = (\d+)", text)
    if m is None:
        raise SceneError(info.path, "<integrator>", f"cannot read a max_depth from {text.splitlines()[0]}",
                         "pass --max-depth N")
    md = int(m.group(1))
    rr = re.search(r"rr_depth = (\d+)", text)
    return (-1 if md == _UNBOUNDED else md), (int(rr.group(1)) if rr else 5)


@dataclass(frozen=True)
class _Surfaces:
    """Re-shadable surfaces as the tracer indexes them: index k >= 1 in sorted surface-id order."""

    ids: list[int]
    lut: Any  # mi.UInt32: registry id -> k (0 = not re-shadable)
    spec: list[Any]  # the relight BSDF of each surface's material with base colour 0


class IndirectTracer:
    """Traces the terms of a :class:`Scheme` for batches of surface points (see the module docstring).

    ``info``: a scene loaded by :func:`relight_tools.scene.load_scene` (its re-shadable shapes carry
    their ``relight`` BSDF); ``max_depth`` -1 means unbounded (Russian roulette ends the paths).
    ``outputs``: int [S, V], several splits at once (the study): light in state q is added to output
    terms ``outputs[q, v]`` for every v (the caller's blocks of term indices, ``n_outputs`` in all);
    default: the scheme's own terms."""

    def __init__(self, mi: ModuleType, info: SceneInfo, scheme: Scheme, max_depth: int, rr_depth: int = 5,
                 outputs: np.ndarray | None = None, n_outputs: int | None = None) -> None:
        if mi.variant().startswith("scalar"):
            raise ValueError("the indirect bake needs a vectorised Mitsuba variant (llvm_ad_rgb or cuda_ad_rgb); "
                             "install libllvm19 (see relight_tools.mitsuba_env) or bake with --no-indirect")
        if max_depth != -1 and max_depth < 1:
            raise ValueError(f"max_depth must be -1 or >= 1, got {max_depth}")
        import drjit as dr

        self.mi, self.dr, self.info, self.scheme = mi, dr, info, scheme
        self.max_depth, self.rr_depth = max_depth, rr_depth
        ids = sorted(s.surface_id for s in info.surfaces)
        if ids != scheme.surface_ids:
            raise ValueError(f"the scheme is for surfaces {scheme.surface_ids}, the scene has {ids}")
        self.terms = scheme.terms
        by_id = {s.surface_id: s for s in info.surfaces}
        regs = [registry_id(mi, s, info.scene) for s in info.scene.shapes()]
        lut = np.zeros(max(regs) + 1, np.uint32)
        for k, sid in enumerate(ids, start=1):
            lut[by_id[sid].registry_id] = k
        spec = []
        for sid in ids:
            m = by_id[sid].material
            spec.append(mi.load_dict(RelightMaterial(
                (0.0, 0.0, 0.0), m.reflectivity, m.r0, m.shininess, m.normal_map, m.height_map, m.height_scale,
                m.uv_scale, m.uv_rotation_deg, m.uv_offset).to_dict(mi)))
        self.surfaces = _Surfaces(ids, mi.UInt32(lut), spec)
        self._table = mi.UInt32(scheme.table.ravel())
        if outputs is None:
            outputs, n_outputs = scheme.output[:, None], len(scheme.terms)
        if outputs.shape[0] != len(scheme.states) or n_outputs is None or outputs.max() >= n_outputs:
            raise ValueError("outputs must be int [states, V] with values below n_outputs")
        self._outputs = [mi.UInt32(np.ascontiguousarray(outputs[:, v], np.uint32)) for v in range(outputs.shape[1])]
        self._n_out = int(n_outputs)

    @property
    def n_terms(self) -> int:
        """Output terms per point: the scheme's terms, or ``n_outputs``."""
        return self._n_out

    def trace(self, origins: np.ndarray, normals: np.ndarray, geo_normals: np.ndarray, spp: int,
              seed: int) -> np.ndarray:
        """Mean irradiance per point and term, float64 [n, T, 3], from ``spp`` paths per point.

        origins: float64 [n, 3] world points already moved off their surface; normals: float64 [n, 3]
        unit camera-facing shading normals N^; geo_normals: float64 [n, 3] unit geometric normals on the
        same side. At most :data:`LANES_PER_WAVEFRONT` paths run at once."""
        n = origins.shape[0]
        out = np.zeros((n, self.n_terms, 3))
        if n == 0 or spp < 1:
            return out
        # points per wavefront with all their paths, and at most ACCUMULATOR_FLOATS of sums
        per = max(1, min(LANES_PER_WAVEFRONT // spp, ACCUMULATOR_FLOATS // (3 * self.n_terms)))
        for a in range(0, n, per):
            b = min(n, a + per)
            k_left, k_pass = spp, 0
            while k_left > 0:
                k = min(k_left, max(1, LANES_PER_WAVEFRONT // (b - a)))
                # Python's hash of a tuple of ints is deterministic (no hash randomisation for ints)
                sums = self._wavefront(origins[a:b], normals[a:b], geo_normals[a:b], k,
                                       hash((seed, a, k_pass)) % (1 << 64))
                out[a:b] += sums
                k_left -= k
                k_pass += 1
        return out * (math.pi / spp)

    # -- one wavefront ---------------------------------------------------------------------------
    def _wavefront(self, o: np.ndarray, n_sh: np.ndarray, n_g: np.ndarray, k: int, seed: int) -> np.ndarray:
        """Sum over k paths per point of the radiance per term, float64 [m, T, 3] (times pi / spp later)."""
        mi, dr, scene = self.mi, self.dr, self.info.scene
        m = o.shape[0]
        lanes = m * k
        T = self.n_terms
        ncol = self.scheme.table.shape[1]
        idx = dr.arange(mi.UInt32, lanes)
        point = idx // k

        def vec(a: np.ndarray, cls):
            src = cls(*[a[:, j].astype(np.float32) for j in range(3)])
            return dr.gather(cls, src, point)

        origin = vec(o, mi.Point3f)
        nsh = dr.normalize(vec(n_sh, mi.Vector3f))
        ng = vec(n_g, mi.Vector3f)
        rng = mi.PCG32(size=lanes, initstate=mi.UInt64(seed), initseq=mi.UInt64(idx))

        def next_2d():
            return mi.Point2f(rng.next_float32(), rng.next_float32())

        acc = dr.zeros(mi.Float, m * T * 3)

        def add(value, state, active):
            for out in self._outputs:
                base = (point * T + dr.gather(mi.UInt32, out, state, active)) * 3
                for c in range(3):
                    dr.scatter_reduce(dr.ReduceOp.Add, acc, value[c], base + c, active)

        d = mi.Frame3f(nsh).to_world(mi.warp.square_to_cosine_hemisphere(next_2d()))
        active = dr.dot(d, ng) > 0
        ray = mi.Ray3f(origin, d)
        beta = mi.Spectrum(1.0)
        state = mi.UInt32(0)
        ctx = mi.BSDFContext()
        si = scene.ray_intersect(ray, active)
        prev_si = None
        prev_pdf = mi.Float(1.0)
        prev_delta = mi.Bool(True)
        depth = 1
        while True:
            active &= si.is_valid()
            if depth >= 2:  # emission reached by BSDF sampling from x_{depth-1}, depth-1 >= 1
                ds = mi.DirectionSample3f(scene, si=si, ref=prev_si)
                em_pdf = scene.pdf_emitter_direction(prev_si, ds, ~prev_delta)
                mis = _mis(dr, prev_pdf, em_pdf)
                add(beta * mis * ds.emitter.eval(si, active), state, active)
            if self.max_depth != -1 and depth + 1 >= self.max_depth:
                break
            bsdf = si.bsdf(ray)
            k_srf = dr.gather(mi.UInt32, self.surfaces.lut,
                              dr.minimum(dr.reinterpret_array(mi.UInt32, si.shape), dr.width(self.surfaces.lut) - 1),
                              active)
            resh = active & (k_srf > 0)
            state_d = dr.gather(mi.UInt32, self._table, state * ncol + k_srf, active)
            spec = dr.zeros(mi.BSDFPtr, lanes)
            for j, b in enumerate(self.surfaces.spec, start=1):
                spec = dr.select(k_srf == j, mi.BSDFPtr(b), spec)

            # emitter sampling
            active_em = active & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
            ds, em_w = scene.sample_emitter_direction(si, next_2d(), True, active_em)
            active_em &= ds.pdf != 0.0
            wo = si.to_local(ds.d)
            f_em, pdf_em = bsdf.eval_pdf(ctx, si, wo, active_em)
            fs_em = spec.eval(ctx, si, wo, active_em & resh)
            fs_em = dr.select(active_em & resh, fs_em, 0.0)
            mis_em = dr.select(ds.delta, 1.0, _mis(dr, ds.pdf, pdf_em))
            w_em = beta * mis_em * em_w
            add(w_em * dr.maximum(f_em - fs_em, 0.0), state_d, active_em)
            add(w_em * fs_em, state, active_em & resh)

            # BSDF sampling, with the diffuse/specular choice at re-shadable vertices
            bs, bw = bsdf.sample(ctx, si, rng.next_float32(), next_2d(), active)
            f_all = bw * bs.pdf
            fs = dr.select(resh, spec.eval(ctx, si, bs.wo, resh), 0.0)
            fd = dr.maximum(f_all - fs, 0.0)
            mean_all = f_all[0] + f_all[1] + f_all[2]
            q = dr.select(mean_all > 0, dr.minimum((fd[0] + fd[1] + fd[2]) / dr.maximum(mean_all, 1e-30), 1.0), 1.0)
            pick_d = rng.next_float32() < q
            w_d = fd / dr.maximum(bs.pdf * q, 1e-30)
            w_s = fs / dr.maximum(bs.pdf * (1.0 - q), 1e-30)
            beta = dr.select(resh, dr.select(pick_d, beta * w_d, beta * w_s), beta * bw)
            state = dr.select(resh & pick_d, state_d, state)
            prev_si = si
            prev_pdf = bs.pdf
            prev_delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
            ray = si.spawn_ray(si.to_world(bs.wo))

            beta_max = dr.maximum(dr.maximum(beta[0], beta[1]), beta[2])
            active &= (beta_max != 0) & (bs.pdf > 0)
            if depth >= self.rr_depth:
                rr = dr.minimum(beta_max, 0.95)
                beta = beta * dr.rcp(dr.maximum(rr, 1e-30))
                active &= rng.next_float32() < rr
            si = scene.ray_intersect(ray, active)
            depth += 1
            dr.eval(si, ray, beta, state, active, prev_si, prev_pdf, prev_delta, rng, acc)
            if not dr.any(active):
                break
        return np.asarray(acc, np.float64).reshape(m, T, 3)


def _mis(dr, a, b):
    """Power heuristic a^2 / (a^2 + b^2), 0 where not finite (Mitsuba's mis_weight)."""
    a2, b2 = a * a, b * b
    w = a2 / (a2 + b2)
    return dr.select(dr.isfinite(w), w, 0.0)


def bake_indirect(band: Callable[[int, int], tuple], resolution: tuple[int, int], ss: int,
                  tracer: IndirectTracer, spp: int, seed: int, progress: bool) -> IndirectIrradiance:
    """The bundle's indirect terms at pixel resolution (spec/indirect.md §2): :func:`trace_pixels`
    with a tracer of monomial terms."""
    E = trace_pixels(band, resolution, ss, tracer, spp, seed, progress)
    # HALF unless a value would overflow it (65504: a scene with very bright lights), then FLOAT
    peak = max((float(e.max()) for e in E.values() if e.size), default=0.0)
    return IndirectIrradiance([dict(t) for t in tracer.terms], E, "half" if peak < HALF_MAX else "float")


def trace_pixels(band: Callable[[int, int], tuple], resolution: tuple[int, int], ss: int,
                 tracer: IndirectTracer, spp: int, seed: int, progress: bool,
                 reduce: tuple[int, Callable[[np.ndarray], np.ndarray]] | None = None) -> dict[int, np.ndarray]:
    """Per surface id, float32 [T, H, W, 3]: the tracer's terms at pixel resolution, band by band.
    ``reduce`` (T', fn): each band's per-point sums [n, T, 3] are first mapped by fn to [n, T', 3]
    (a linear map: the study sums thousands of states into the terms it compares).

    ``band(r0, r1)`` gives geometry subsample rows [r0, r1) at ``ss`` x ``ss`` per pixel as (world
    points, camera-facing unit shading normals N^, camera-facing unit geometric normals, all float64
    [r1 - r0, W ss, 3]; surface ids uint32 [r1 - r0, W ss], 0 = none; the distance to move each origin
    along its geometric normal, float64 [r1 - r0, W ss]). ``spp``: paths per pixel, round(spp / ss^2)
    (at least 1) per geometry subsample. A pixel's E_{sid,t} is the mean over its subsamples of id
    sid, 0 where sid covers none of them."""
    W, H = resolution
    T = tracer.n_terms if reduce is None else reduce[0]
    per_sub = max(1, int(round(spp / (ss * ss))))
    E = {sid: np.zeros((T, H, W, 3), np.float32) for sid in tracer.surfaces.ids}
    ws = W * ss
    # pixel rows per band: at most LANES_PER_WAVEFRONT paths and ACCUMULATOR_FLOATS of per-point sums
    rows_per_band = max(1, min(LANES_PER_WAVEFRONT // max(1, per_sub * ws * ss),
                               ACCUMULATOR_FLOATS // (ws * ss * 3 * tracer.n_terms)))
    bar = tqdm(total=H, desc="indirect terms", unit="row", disable=not progress, leave=False)
    for y0 in range(0, H, rows_per_band):
        y1 = min(H, y0 + rows_per_band)
        p_w, n_sh, n_g, sid, off = band(y0 * ss, y1 * ss)
        cov = sid != 0
        if cov.any():
            origins = (p_w + off[..., None] * n_g)[cov]
            e = tracer.trace(origins, n_sh[cov], n_g[cov], per_sub, hash((seed, y0)) % (1 << 63))
            if reduce is not None:
                e = reduce[1](e)
            full = np.zeros((y1 - y0) * ss * ws * T * 3).reshape((y1 - y0) * ss, ws, T, 3)
            full[cov] = e
            blocks = full.reshape(y1 - y0, ss, W, ss, T, 3)
            ids = sid.reshape(y1 - y0, ss, W, ss)
            for s in tracer.surfaces.ids:
                m = ids == s
                count = m.sum(axis=(1, 3))
                tot = (blocks * m[..., None, None]).sum(axis=(1, 3))  # [rows, W, T, 3]
                mean = np.where(count[..., None, None] > 0, tot / np.maximum(count, 1)[..., None, None], 0.0)
                E[s][:, y0:y1] = np.moveaxis(mean, 2, 0).astype(np.float32)
        bar.update(y1 - y0)
    bar.close()
    return E
