"""The analytic estimator (spec/analytic.md) as a second ONNX graph, beside the Monte Carlo one of graph.py.

Per shading subsample and light the graph integrates the light's polygon in closed form
(design of issue #12; references in relight.ltc):

* clip the polygon (rect: its 4 corners; disc: the regular K-gon of the disc's area) by the plane
  N^.w = 0 and then by n.w = 0 (the fixed-size clip of :func:`_clip`, each in an If that runs it
  only where needed, and all of them skipped by one If when no row needs any); Lambert's edge
  formula gives IB1 and the vector form factor, from which IB3 ~ IB1 (1 - phi(w_F));
* the LTC integral: the clipped polygon in the frame (t1, t2, n), times M^-1 of the LTC table
  (an input tensor: the graph holds no data), clipped at z = 0, cosine integral I; the specular
  integrals are (E1, E5) I / horizon;
* shadows by the ratio estimator: for each (subsample, light) pair in a mixed page the host lists
  the pair, and the graph sums Ws = (n.h)^s' G' cos_l/d^2 and Wd = cos_i cos_l/d^2 over the light's
  stored samples with and without V (chi' without V: cos_i > 0, N^.w_i > 0, cos_l > 0, the distance
  guard); R = sum with V / sum without V, or the visible fraction where a denominator is 0. Lit
  pages take R = 1 and occluded pages R = 0 from two extra rows, so the whole choice is one Gather;
* the map lookup: trilinear in the map's mip pyramid at the footprint of the shading cell, and
  Toksvig's widened shininess s' (with ``prefilter`` = 1), or §5 bilinear at level 0 (``prefilter``
  = 0 and zero UV differences);
* the material combine: L_o = sum_l L_e,l [ r (R0 X1 + (1 - R0) X5) R_s
  + rho/pi ((1 - r) IB1 + r (1 - R0) IB3) R_d ], X1, X5 the LTC estimates of int f dw, int f phi dw.

With ``estimator`` = 1 the graph is instead the Monte Carlo estimator of shading.md §11 with the
prefiltered lookup (spec/analytic.md §6-§7): the host lists every pair whose page is not occluded,
the graph sums A1, A2, B1, B3 (relight.render.shading) over their samples and skips the polygons.

Nothing of a bundle is baked in: every quantity is an input with a dynamic axis. ``INPUTS`` and
``OUTPUTS`` are the machine-readable interface (spec/onnx.md §5 embeds :func:`interface_markdown`).

Portability: every operator is in onnxruntime-web's WebGPU operator table (``WEB_OPERATORS``, a
test checks it): no And/Or/Max/Min/Mod/IsNaN/IsInf/BitShift/BitwiseAnd (Where, Less and Abs stand
in), float32 throughout, int32 indices computed on the graph, 16-bit visibility halves decoded
with Floor on float32 (exact below 2^24).
"""

from __future__ import annotations

import math

import numpy as np
import onnx
from onnx import TensorProto, helper

from ..format import SPEC_VERSION
from ..ltc import CHANNELS as LTC_CHANNELS
from .graph import DIST_EPSILON, OPSET, _B, _specular_albedo, finish_model

__all__ = ["build_analytic_graph", "INPUTS", "OUTPUTS", "WEB_OPERATORS", "VIS_BITS", "interface_markdown", "all_nodes"]

F32, I32 = TensorProto.FLOAT, TensorProto.INT32
#: Visibility bits per float32 element of ``pair_vis``: a 16-bit half of a 32-bit word, exact in float32.
VIS_BITS = 16
#: |w_o - (n.w_o) n| at or below which the frame's t1 is any perpendicular of n (as the torch
#: renderer, relight.render.analytic.FRAME_MIN_TANGENT): below 1e-4 (mu_o > 1 - 5e-9, i.e. 1 in
#: float32) its direction is rounding noise, and the lobe there is rotation invariant.
FRAME_MIN_TANGENT = 1e-4

#: Operators of onnxruntime-web's WebGPU execution provider (js/web/docs/webgpu-operators.md of
#: onnxruntime 1.17; later releases add more). The graph uses only these.
WEB_OPERATORS = frozenset("""
Abs Acos Acosh Add ArgMax ArgMin Asin Asinh Atan Atanh AveragePool BatchNormalization BiasAdd Cast Ceil
Clip Concat Conv ConvTranspose Cos Cosh Div Einsum Elu Equal Erf Exp Expand Flatten Floor Gather
GatherElements Gemm GlobalAveragePool GlobalMaxPool Greater GreaterOrEqual If InstanceNormalization
LayerNormalization LeakyRelu Less LessOrEqual Log MatMul MaxPool Mul Neg Not Pad Pow Range Reciprocal
ReduceL1 ReduceL2 ReduceLogSum ReduceLogSumExp ReduceMax ReduceMean ReduceMin ReduceProd ReduceSum
ReduceSumSquare Relu Reshape Resize Shape Sigmoid Sin Sinh Slice Softmax Split Sqrt Squeeze Sub Tan
Tanh ThresholdedRelu Tile Transpose Unsqueeze Where""".split())

# name, element type, shape (named dims), meaning
INPUTS: list[tuple[str, int, list[str | int], str]] = [
    ("P", F32, ["S", 3], "camera-relative position x of each shading subsample (a cell's representative)"),
    ("N", F32, ["S", 3], "stored shading normal N"),
    ("T", F32, ["S", 3], "stored tangent T"),
    ("UV", F32, ["S", 2], "texture coordinate (u, v) before the look's UV transform"),
    ("uv_diff", F32, ["S", 4, 2], "(u, v) differences to the UV neighbours times the cell's width in UV subsamples: "
                                  "x forward, x backward, y forward, y backward (0 where absent; all 0 without prefiltering)"),
    ("uv_diff_ok", F32, ["S", 4], "1 where that neighbour exists (same surface), else 0"),
    ("material", I32, ["S"], "row of the material table for this subsample's surface"),
    ("ratio_index", I32, ["S", "J"], "per light: row of the shadow ratio (0..Q-1: mixed pair; Q: lit page, "
                                     "R = 1; Q+1: occluded page, R = 0)"),
    ("light_center", F32, ["J", 3], "camera-relative centre c_l of each light"),
    ("light_offsets", F32, ["J", "V", 3], "polygon vertices o_i - c_l (float64, rounded once), wound so that "
                                          "sum o_i x o_i+1 points along -n_l; a light with fewer repeats its last"),
    ("light_edges", F32, ["J", "V", 3], "o_i+1 - o_i (float64, rounded once; index i+1 modulo V)"),
    ("light_cross", F32, ["J", "V", 3], "o_i x o_i+1 (float64, rounded once)"),
    ("light_normal", F32, ["J", 3], "emitting direction n_l of each light"),
    ("light_radiance", F32, ["J", 3], "L_e of each light (RGB, look multipliers applied)"),
    ("pair_subsample", I32, ["Q"], "mixed pair (estimator 1: every pair of a page not occluded): its subsample (row of P)"),
    ("pair_light", I32, ["Q"], "mixed pair: its light (row of light_center)"),
    ("pair_vis", F32, ["Q", "B"], "mixed pair: the light's visibility bits as 16-bit halves 0..65535; "
                                  "sample 16 b + i is bit i of element b"),
    ("sample_pos", F32, ["J", "K", 3], "camera-relative light sample positions y (K = 16 B, padded)"),
    ("sample_mask", F32, ["J", "K"], "1 for a stored sample (k < N_l), 0 for padding"),
    ("mat_base_color", F32, ["M", 3], "rho per material"),
    ("mat_params", F32, ["M", 4], "reflectivity r, R0, shininess s, has_map (0 or 1)"),
    ("mat_energy", F32, ["M"], "1: energy compensation (diffuse weight 1 - r E_spec(s', n.wo), shading.md §10.2); 0: the 1.0 model"),
    ("mat_uv", F32, ["M", 6], "UV transform: scale_u, scale_v, cos(theta), sin(theta), offset_u, offset_v"),
    ("mat_mip", I32, ["M", 2], "first row of the material's map in mip_levels, and its top level L"),
    ("mip_levels", I32, ["R", 3], "per pyramid level: first texel in `texels`, width W_l, height H_l"),
    ("texels", F32, ["X", 4], "per texel of all pyramid levels of all maps, row-major per level: the vector t "
                              "and 1 - |t|^2 (float64, rounded once; 0 at level 0)"),
    ("prefilter", F32, [1], "1: Toksvig's s' from the filtered vector's length; 0: s unchanged"),
    ("estimator", F32, [1], "0: analytic (spec/analytic.md §4); 1: Monte Carlo (shading.md §11) over the listed pairs"),
    ("mc_weight", F32, ["J"], "A_l / N_l of each light (estimator 1 only)"),
    ("ltc_table", F32, ["A", len(LTC_CHANNELS)], "LTC table rows, alpha-major (relight.ltc): " + ", ".join(LTC_CHANNELS)),
    ("ltc_grid", F32, [4], "LTC grid: n_alpha, n_mu, alpha_min, alpha_power (relight.ltc)"),
    ("albedo_table", F32, ["A2", 2], "E1, E5 of relight.energy's table (the Monte Carlo graph's input of that name)"),
    ("albedo_grid", F32, [5], "that table's grid: nAlpha, nMu, ln(alphaMin), kappa, w (relight.energy)"),
]
OUTPUTS: list[tuple[str, int, list[str | int], str]] = [
    ("L_o", F32, ["S", 3], "direct radiance of each subsample (analytic estimator)"),
    ("integrals", F32, ["S", "J", 4], "unshadowed X1 = int f dw, X5 = int f phi dw (LTC), IB1, IB3 per light (0 with estimator 1)"),
    ("ratio", F32, ["S", "J", 2], "shadow ratios R_s, R_d per light"),
]


class _W(_B):
    """The expression builder restricted to WebGPU operators: logic, min, max and finiteness from
    Where, Less, Greater and Abs."""

    def all_(self, *conds):
        """Logical and of bool tensors (broadcast): the product of their 0/1 casts, > 0.5 (ONNX And
        is not a WebGPU operator, and onnxruntime's CPU Where takes no bool operands)."""
        m = self.f32(conds[0])
        for c in conds[1:]:
            m = self.mul(m, self.f32(c))
        return self.gt(m, self.const(0.5))

    def lt(self, a, b): return self.op("Less", a, b)
    def min2(self, a, b): return self.where(self.lt(a, b), a, b)
    def max2(self, a, b): return self.where(self.gt(a, b), a, b)
    def f32(self, a): return self.op("Cast", a, to=F32)
    def i32(self, a): return self.op("Cast", a, to=I32)

    def finite(self, x):
        """|x| < inf: false for inf and NaN."""
        return self.lt(self.op("Abs", x), self.const(np.inf))

    def sum_axis(self, x, axis: int, keep: int = 0):
        return self.op("ReduceSum", x, self.const([axis], np.int64), keepdims=keep)

    def comp(self, x, i: int):
        """Component i of the last axis, keeping it (size 1)."""
        return self.slice_last(x, i, i + 1)

    def sq(self, x, axis: int = -1):
        return self.op("Squeeze", x, self.const([axis], np.int64))

    def atan2_pos(self, y, x):
        """atan2(y, x) for y >= 0 from Atan: atan(y/x) where x > y (an angle below pi/4), else
        pi/2 - atan(x/y). Undefined (NaN) only at y = x = 0, which callers mask."""
        small = self.op("Atan", self.div(y, x))
        big = self.sub(self.const(math.pi / 2), self.op("Atan", self.div(x, y)))
        return self.where(self.gt(x, y), small, big)


Vec = tuple[str, str, str]


def _vdot(b: _W, u: Vec, v: Vec) -> str:
    return b.add(b.add(b.mul(u[0], v[0]), b.mul(u[1], v[1])), b.mul(u[2], v[2]))


def _vcross(b: _W, u: Vec, v: Vec) -> Vec:
    return (b.sub(b.mul(u[1], v[2]), b.mul(u[2], v[1])), b.sub(b.mul(u[2], v[0]), b.mul(u[0], v[2])),
            b.sub(b.mul(u[0], v[1]), b.mul(u[1], v[0])))


def _split(b: _W, x: str, *unsq_axes: int) -> Vec:
    """The three components of a [..., 3] tensor as [...] tensors, each unsqueezed at ``unsq_axes``."""
    out = []
    for i in range(3):
        c = b.sq(b.comp(x, i))
        for ax in unsq_axes:
            c = b.unsq(c, ax)
        out.append(c)
    return tuple(out)


Seg = tuple[Vec, Vec, Vec, str]


def _segments(b: _W, X: Vec) -> Seg:
    """The lights' polygon edges relative to the points x, as segments (s, e, g, k), structure of
    arrays (each component float32 [S,J,V]): start, end, unit great-circle normal g = normalize(s x e)
    and k = |s x e|. ``X`` = x - c_l, components [S,J,1]. The cross product comes from the host's
    float64 constants, (o_i - X) x (o_j - X) = o_i x o_j + (o_j - o_i) x X, so a small distant light
    keeps float32 accuracy in every edge term (no cancellation of two nearly parallel vectors)."""
    rolled = b.op("Concat", b.op("Slice", "light_offsets", b.const([1], np.int64), b.const([2**62], np.int64),
                                 b.const([1], np.int64)),
                  b.op("Slice", "light_offsets", b.const([0], np.int64), b.const([1], np.int64), b.const([1], np.int64)),
                  axis=1)
    o, o_next = _split(b, "light_offsets", 0), _split(b, rolled, 0)  # [1,J,V]
    E, C = _split(b, "light_edges", 0), _split(b, "light_cross", 0)
    s_ = tuple(b.sub(o[i], X[i]) for i in range(3))
    e_ = tuple(b.sub(o_next[i], X[i]) for i in range(3))
    ex = _vcross(b, E, X)
    cr = tuple(b.add(C[i], ex[i]) for i in range(3))
    k = b.op("Sqrt", _vdot(b, cr, cr))
    pos = b.gt(k, b.const(0.0))
    inv = b.where(pos, b.div(b.const(1.0), b.where(pos, k, b.const(1.0))), b.const(0.0))
    return s_, e_, tuple(b.mul(c, inv) for c in cr), k


def _clip(b: _W, seg: Seg, p: Vec, ds: str | None = None, de: str | None = None) -> Seg:
    """Clip convex polygons held as segments (:func:`_segments`, components [..., E]) to the
    half-space p.w >= 0 (p's components broadcast, e.g. [S,1,1]); ``ds``, ``de``: p.s and p.e where
    the caller has them.

    Returns E + 1 segments: each segment's part with p.w >= 0 (an empty one has s = e = 0 and
    k = 0), and the closing chord on the plane from the exit to the entry point, g = p. A
    sub-segment of s -> e keeps g, and its k scales exactly by the parameter of the cut. A convex
    loop crosses the plane at most once each way, so the exit (entry) point is the sum over
    segments of the crossing point of the one segment that leaves (enters); shared endpoints have
    identical values, so the classification is consistent along the loop. Masks are float 0/1
    products (every operand is finite), which onnxruntime evaluates faster than Where."""
    s_, e_, g, k = seg
    ds = ds or _vdot(b, s_, p)
    de = de or _vdot(b, e_, p)
    zero, one = b.const(0.0), b.const(1.0)
    fs, fe = b.f32(b.ge(ds, zero)), b.f32(b.ge(de, zero))
    both = b.mul(fs, fe)
    leaves, enters = b.sub(fs, both), b.sub(fe, both)  # s above and e below; s below and e above
    crosses = b.gt(b.add(leaves, enters), b.const(0.5))
    t = b.where(crosses, b.div(ds, b.where(crosses, b.sub(ds, de), one)), zero)
    q = tuple(b.add(s_[i], b.mul(t, b.sub(e_[i], s_[i]))) for i in range(3))  # finite: t = 0 off crossings
    s2 = tuple(b.add(b.mul(fs, s_[i]), b.mul(enters, q[i])) for i in range(3))
    e2 = tuple(b.add(b.mul(fe, e_[i]), b.mul(leaves, q[i])) for i in range(3))
    # k of the kept part: k (both above), t k (the end cut), (1 - t) k (the start cut), 0 (none).
    k2 = b.mul(k, b.add(both, b.add(b.mul(leaves, t), b.mul(enters, b.sub(one, t)))))
    keep = b.add(both, b.add(leaves, enters))
    g2 = tuple(b.mul(g[i], keep) for i in range(3))
    xa = tuple(b.sum_axis(b.mul(leaves, q[i]), -1, keep=1) for i in range(3))  # [..., 1]
    xb = tuple(b.sum_axis(b.mul(enters, q[i]), -1, keep=1) for i in range(3))
    cc = _vcross(b, xa, xb)
    kc = b.op("Sqrt", _vdot(b, cc, cc))
    gc = tuple(b.add(b.mul(xa[i], zero), p[i]) for i in range(3))  # p broadcast to the chord's shape
    cat = lambda u, v: b.op("Concat", u, v, axis=-1)
    return (tuple(cat(s2[i], xa[i]) for i in range(3)), tuple(cat(e2[i], xb[i]) for i in range(3)),
            tuple(cat(g2[i], gc[i]) for i in range(3)), cat(k2, kc))


def _clip_if_needed(b: _W, seg: Seg, p: Vec, ds: str | None = None, de: str | None = None) -> Seg:
    """:func:`_clip` inside an ONNX If that runs it only where some segment of the call starts below
    the plane (every end is some segment's start, so the starts decide). Otherwise the clip would
    change nothing: each kept value is multiplied by 1 and gets 0 added, and the chord is empty (a
    zero term in the later sums); the else branch passes the segments on unchanged (a Reshape to
    their own shape), one segment fewer."""
    ds = ds or _vdot(b, seg[0], p)
    below = b.lt(b.op("ReduceMin", b.op("Reshape", ds, b.const([-1], np.int64)), keepdims=0), b.const(0.0))
    flat = list(seg[0]) + list(seg[1]) + list(seg[2]) + [seg[3]]
    sub = _W([], b.inits, b.n)
    out = _clip(sub, seg, p, ds, de)
    outs = list(out[0]) + list(out[1]) + list(out[2]) + [out[3]]
    b.n = sub.n
    then_outs = [helper.make_tensor_value_info(o, F32, None) for o in outs]
    then_g = helper.make_graph(sub.nodes, b._name("clip_then"), [], then_outs)
    keep = b.const([0, 0, -1], np.int64)
    else_nodes, else_names = [], []
    for x in flat:
        nm = b._name("pass")
        else_nodes.append(helper.make_node("Reshape", [x, keep], [nm]))
        else_names.append(nm)
    else_g = helper.make_graph(else_nodes, b._name("clip_else"), [], [helper.make_tensor_value_info(o, F32, None) for o in else_names])
    res = [b._name("clipped") for _ in flat]
    b.nodes.append(helper.make_node("If", [below], res, then_branch=then_g, else_branch=else_g))
    return tuple(res[0:3]), tuple(res[3:6]), tuple(res[6:9]), res[9]


def _edge_sum(b: _W, seg: Seg, comps: tuple[int, ...] = (0, 1, 2)) -> list[str]:
    """sum over the segments of theta g (the components ``comps``, each [...]), theta =
    atan2(k, s.e) (accurate for tiny angles, unlike acos); empty segments (k = 0) give 0."""
    s_, e_, g, k = seg
    pos = b.gt(k, b.const(0.0))
    theta = b.where(pos, b.atan2_pos(k, _vdot(b, s_, e_)), b.const(0.0))
    return [b.sum_axis(b.mul(g[i], theta), -1) for i in comps]


def _to_ltc(b: _W, seg: Seg, Q: list[Vec], C: list[Vec]) -> Seg:
    """Segments mapped by the per-subsample 3x3 matrix Q (rows, components [S,1,1]); C = cof(Q)
    maps the great-circle normals (Qa x Qb = cof(Q)(a x b)), and k scales by |cof(Q) g|."""
    s_, e_, g, k = seg
    s2 = tuple(_vdot(b, Q[r], s_) for r in range(3))
    e2 = tuple(_vdot(b, Q[r], e_) for r in range(3))
    gp = tuple(_vdot(b, C[r], g) for r in range(3))
    gl = b.op("Sqrt", _vdot(b, gp, gp))
    pos = b.gt(gl, b.const(0.0))
    inv = b.where(pos, b.div(b.const(1.0), b.where(pos, gl, b.const(1.0))), b.const(0.0))
    return s2, e2, tuple(b.mul(c, inv) for c in gp), b.mul(k, gl)


def _wrap(b: _W, i: str, w: str) -> str:
    """Non-negative remainder of the integral float i modulo w (float32, exact below 2^24), from
    Floor: i - w floor(i/w), with one correction step for a quotient that rounded across an integer."""
    r = b.sub(i, b.mul(w, b.op("Floor", b.div(i, w))))
    r = b.where(b.lt(r, b.const(0.0)), b.add(r, w), r)
    return b.where(b.ge(r, w), b.sub(r, w), r)


def _bilinear_level(b: _W, up: str, vp: str, level: str, mmip: str) -> list[tuple[str, str]]:
    """§5 bilinear repeat lookup at pyramid level ``level`` (float32 [S,1], integral) of each
    subsample's map: continuous texel coordinates (u' W_l, (1 - v') H_l). Returns the four
    (weight [S,1], texel [S,4]) pairs: texel = (t, 1 - |t|^2) of ``texels``."""
    first = b.f32(b.comp(mmip, 0))
    row = b.i32(b.sq(b.add(first, level)))  # [S]
    lv = b.op("Gather", "mip_levels", row, axis=0)  # [S,3] int32
    off, wt, ht = (b.f32(b.comp(lv, k)) for k in range(3))  # [S,1] float32
    half = b.const(0.5)
    xi = b.sub(b.mul(up, wt), half)
    eta = b.sub(b.mul(b.sub(b.const(1.0), vp), ht), half)
    xi0, eta0 = b.op("Floor", xi), b.op("Floor", eta)
    dx, dy = b.sub(xi, xi0), b.sub(eta, eta0)
    one = b.const(1.0)
    i0, j0 = _wrap(b, xi0, wt), _wrap(b, eta0, ht)
    i1 = b.where(b.ge(b.add(i0, one), wt), b.const(0.0), b.add(i0, one))
    j1 = b.where(b.ge(b.add(j0, one), ht), b.const(0.0), b.add(j0, one))
    off_i, wt_i = b.i32(off), b.i32(wt)

    def tex(i: str, j: str) -> str:
        idx = b.add(off_i, b.add(b.mul(b.i32(j), wt_i), b.i32(i)))  # int32 [S,1]
        return b.op("Gather", "texels", b.sq(idx), axis=0)  # [S,4]

    w00 = b.mul(b.sub(one, dx), b.sub(one, dy))
    w10 = b.mul(dx, b.sub(one, dy))
    w01 = b.mul(b.sub(one, dx), dy)
    w11 = b.mul(dx, dy)
    return [(w00, tex(i0, j0)), (w10, tex(i1, j0)), (w01, tex(i0, j1)), (w11, tex(i1, j1))]


def _perturbed_normal(b: _W, n_hat: str, t_p: str, shin: str, has_map: str, muv: str, mmip: str) -> tuple[str, str]:
    """§4-§8 with the prefiltered lookup: the perturbed normal n [S,3] and the shininess s' [S,1]."""
    su, sv = b.comp(muv, 0), b.comp(muv, 1)
    cos_t, sin_t = b.comp(muv, 2), b.comp(muv, 3)
    ou, ov = b.comp(muv, 4), b.comp(muv, 5)

    def transform(u: str, v: str) -> tuple[str, str]:  # R(theta) (a . u), without the offset
        au, av = b.mul(su, u), b.mul(sv, v)
        return b.sub(b.mul(cos_t, au), b.mul(sin_t, av)), b.add(b.mul(sin_t, au), b.mul(cos_t, av))

    ru, rv = transform(b.comp("UV", 0), b.comp("UV", 1))
    up, vp = b.add(ru, ou), b.add(rv, ov)
    # Footprint: the level-0 texel-unit lengths of the four transformed UV differences.
    lv0 = b.op("Gather", "mip_levels", b.sq(b.comp(mmip, 0)), axis=0)
    w0, h0 = b.f32(b.comp(lv0, 1)), b.f32(b.comp(lv0, 2))  # [S,1]
    d_u = b.sq(b.slice_last("uv_diff", 0, 1))  # [S,4]
    d_v = b.sq(b.slice_last("uv_diff", 1, 2))
    tu, tv = transform(d_u, d_v)
    lu, lvv = b.mul(tu, w0), b.mul(tv, h0)
    length = b.op("Sqrt", b.add(b.mul(lu, lu), b.mul(lvv, lvv)))  # [S,4]
    ok = b.gt("uv_diff_ok", b.const(0.5))
    big = b.const(np.inf)
    lm = b.where(ok, length, big)

    def shorter(i: int, j: int) -> str:
        m = b.min2(b.comp(lm, i), b.comp(lm, j))
        return b.where(b.lt(m, big), m, b.const(0.0))

    footprint = b.max2(shorter(0, 1), shorter(2, 3))  # [S,1]
    top = b.f32(b.comp(mmip, 1))
    lam = b.op("Div", b.op("Log", footprint), b.const(math.log(2.0)))  # log2; -inf at 0
    lam = b.min2(b.max2(lam, b.const(0.0)), top)
    l0 = b.op("Floor", lam)
    frac = b.sub(lam, l0)
    l1 = b.min2(b.add(l0, b.const(1.0)), top)
    # Trilinear: the 8 texels of both levels with weights (1 - frac) w and frac w.
    taps = ([(b.mul(b.sub(b.const(1.0), frac), w), t) for w, t in _bilinear_level(b, up, vp, l0, mmip)]
            + [(b.mul(frac, w), t) for w, t in _bilinear_level(b, up, vp, l1, mmip)])
    wts = b.op("Concat", *(w for w, _ in taps), axis=-1)  # [S,8]
    tx = b.op("Concat", *(b.unsq(t, 1) for _, t in taps), axis=1)  # [S,8,4]
    vec = b.op("Slice", tx, b.const([0], np.int64), b.const([3], np.int64), b.const([-1], np.int64))  # [S,8,3]
    dfc = b.sq(b.slice_last(tx, 3, 4))  # [S,8] 1 - |t|^2 per texel
    m = b.sum_axis(b.mul(b.unsq(wts, -1), vec), 1)  # [S,3] m_bar
    # 1 - |m_bar|^2 without cancellation (sum w = 1, the weighted variance identity):
    # sum_a w_a (1 - |t_a|^2) + sum_a w_a |t_a - m_bar|^2. float32 rounds |m_bar| near 1 to 6e-8,
    # which Toksvig would read as filtering at s ~ 1e7; the differences keep the deficit's relative
    # accuracy (flat texels give ~1e-15, not 6e-8; the torch renderer works in float64).
    dev = b.sub(vec, b.unsq(m, 1))  # [S,8,3]
    deficit = b.sum_axis(b.mul(wts, b.add(dfc, b.dot(dev, dev))), -1, 1)  # [S,1]
    deficit = b.min2(b.max2(deficit, b.const(0.0)), b.const(1.0))
    # §8 step 1 on the filtered vector: zero or non-finite -> flat.
    mlen = b.norm(m)  # [S]
    fin = b.finite(mlen)
    good = b.all_(b.gt(mlen, b.const(0.0)), fin)
    use = b.all_(b.sq(b.gt(has_map, b.const(0.5))), good)  # [S]
    use1 = b.unsq(use, -1)
    safe_len = b.unsq(b.where(good, mlen, b.const(1.0)), -1)
    mu = b.where(use1, b.div(m, safe_len), b.const([0.0, 0.0, 1.0]))
    # Toksvig: len = |m_bar| = sqrt(1 - deficit) (0 for a zero m_bar; 1 where it is not finite or
    # there is no map), s' = len s / (len + s (1 - len)), 1 - len = deficit / (1 + len).
    has1 = b.gt(has_map, b.const(0.5))
    ln = b.op("Sqrt", b.sub(b.const(1.0), deficit))
    omln = b.div(deficit, b.add(b.const(1.0), ln))
    keep = b.unsq(b.all_(b.sq(has1), fin), -1)  # [S,1]
    ln, omln = b.where(keep, ln, b.const(1.0)), b.where(keep, omln, b.const(0.0))
    den = b.add(ln, b.mul(shin, omln))
    dpos = b.gt(den, b.const(0.0))
    s_t = b.where(dpos, b.div(b.mul(ln, shin), b.where(dpos, den, b.const(1.0))), b.const(0.0))
    s_p = b.where(b.gt("prefilter", b.const(0.5)), s_t, shin)
    # §8 step 2: rotate xy by -theta; step 3: into the frame.
    mx, my, mz = (b.comp(mu, i) for i in range(3))
    mxp = b.add(b.mul(mx, cos_t), b.mul(my, sin_t))
    myp = b.sub(b.mul(my, cos_t), b.mul(mx, sin_t))
    bit = b.cross(n_hat, t_p)
    comb = b.add(b.add(b.mul(mxp, t_p), b.mul(myp, bit)), b.mul(mz, n_hat))
    clen = b.unsq(b.norm(comb), -1)
    cok = b.all_(b.gt(clen, b.const(0.0)), b.finite(clen))
    n = b.where(cok, b.div(comb, b.where(cok, clen, b.const(1.0))), n_hat)  # §15 item 6
    return n, s_p


def _ltc_lookup(b: _W, s: str, mu: str) -> dict[str, str]:
    """The LTC lookup at (s', mu_o) [S,1] as relight.ltc.lookup does: the table's bilinear channels
    (relight.ltc.CHANNELS), M^-1's entries m00, m02, m20, m22 after the view rotation, each float32
    [S,1], and the horizon mass of that M^-1 (relight.ltc.horizon_mass):
    (1 + m00 / sqrt(m00^2 + m20^2)) / 2."""
    g = "ltc_grid"
    na, nm = b.slice_last(g, 0, 1), b.slice_last(g, 1, 2)  # [1]
    amin, apow = b.slice_last(g, 2, 3), b.slice_last(g, 3, 4)
    one, zero = b.const(1.0), b.const(0.0)
    alpha = b.op("Sqrt", b.div(b.const(2.0), b.add(b.max2(s, zero), b.const(2.0))))
    ta = b.min2(b.max2(b.div(b.sub(alpha, amin), b.sub(one, amin)), zero), one)
    ta = b.op("Pow", ta, b.div(one, apow))
    xa = b.mul(ta, b.sub(na, one))
    xm = b.mul(b.op("Sqrt", b.min2(b.max2(b.sub(one, mu), zero), one)), b.sub(nm, one))
    two = b.const(2.0)
    i0 = b.min2(b.max2(b.op("Floor", xa), zero), b.sub(na, two))
    j0 = b.min2(b.max2(b.op("Floor", xm), zero), b.sub(nm, two))
    fa, fm = b.sub(xa, i0), b.sub(xm, j0)
    nm_i = b.i32(nm)

    def row(i: str, j: str) -> str:
        idx = b.add(b.mul(b.i32(i), nm_i), b.i32(j))  # [S,1]
        return b.op("Gather", "ltc_table", b.sq(idx), axis=0)  # [S,C]

    i1, j1 = b.add(i0, one), b.add(j0, one)
    v = b.add(b.add(b.mul(b.mul(b.sub(one, fa), b.sub(one, fm)), row(i0, j0)),
                    b.mul(b.mul(fa, b.sub(one, fm)), row(i1, j0))),
              b.add(b.mul(b.mul(b.sub(one, fa), fm), row(i0, j1)), b.mul(b.mul(fa, fm), row(i1, j1))))
    ch = {name: b.comp(v, k) for k, name in enumerate(LTC_CHANNELS)}
    # The table's M^-1 is stored in the frame rotated by the view angle: M^-1 = M_t^-1 R_t with
    # R_t = [[mu, 0, so], [0, 1, 0], [-so, 0, mu]], mu clamped to [0, 1], so = sqrt(1 - mu^2).
    mu_c = b.min2(b.max2(mu, zero), one)
    so = b.op("Sqrt", b.sub(one, b.mul(mu_c, mu_c)))
    ta_, tb_, tc_, td_ = ch["m00"], ch["m02"], ch["m20"], ch["m22"]
    ch["m00"] = b.sub(b.mul(ta_, mu_c), b.mul(tb_, so))
    ch["m02"] = b.add(b.mul(ta_, so), b.mul(tb_, mu_c))
    ch["m20"] = b.sub(b.mul(tc_, mu_c), b.mul(td_, so))
    ch["m22"] = b.add(b.mul(tc_, so), b.mul(td_, mu_c))
    m00, m20 = ch["m00"], ch["m20"]
    ch["horizon"] = b.mul(b.const(0.5), b.add(one, b.div(m00, b.op("Sqrt", b.add(b.mul(m00, m00), b.mul(m20, m20))))))
    return ch


def _ratio_rows(b: _W, P: str, n: str, n_hat: str, wo: str, n_wo: str, s_p: str) -> tuple[str, str]:
    """Shadow ratios (R_s, R_d) of the Q listed pairs, float32 [Q, 2], then the two constant rows
    (1, 1) for lit and (0, 0) for occluded pages: [Q + 2, 2]; and the pairs' Monte Carlo sums
    (A1, A2, B1, B3 with V) [Q, 4], then two rows of 0: [Q + 2, 4]."""
    ps = "pair_subsample"
    x = b.unsq(b.op("Gather", P, ps, axis=0), 1)  # [Q,1,3]
    nq = b.unsq(b.op("Gather", n, ps, axis=0), 1)
    Nq = b.unsq(b.op("Gather", n_hat, ps, axis=0), 1)
    woq = b.unsq(b.op("Gather", wo, ps, axis=0), 1)
    nwo = b.op("Gather", n_wo, ps, axis=0)  # [Q,1]
    sq_ = b.op("Gather", s_p, ps, axis=0)  # [Q,1]
    y = b.op("Gather", "sample_pos", "pair_light", axis=0)  # [Q,K,3]
    mask = b.op("Gather", "sample_mask", "pair_light", axis=0)  # [Q,K]
    nl = b.unsq(b.op("Gather", "light_normal", "pair_light", axis=0), 1)  # [Q,1,3]
    # V: bit i of half b = floor(h / 2^i) - 2 floor(h / 2^(i+1)), exact for h < 2^16.
    p2 = b.const((2.0 ** -np.arange(VIS_BITS)).reshape(1, 1, VIS_BITS))
    h = b.unsq("pair_vis", -1)  # [Q,B,1]
    bits = b.sub(b.op("Floor", b.mul(h, p2)), b.mul(b.const(2.0), b.op("Floor", b.mul(h, b.mul(p2, b.const(0.5))))))
    qk = b.op("Concat", b.op("Shape", "pair_vis", end=1), b.op("Shape", "sample_mask", start=1), axis=0)
    vis = b.op("Reshape", bits, qk)  # [Q,K] (explicit, as -1 is undefined for Q = 0)
    d = b.sub(y, x)
    dist2 = b.dot(d, d)
    dist = b.op("Sqrt", dist2)
    wi = b.div(d, b.unsq(dist, -1))
    zero, one = b.const(0.0), b.const(1.0)
    cos_i = b.dot(nq, wi)
    cos_n = b.dot(Nq, wi)
    cos_l = b.neg(b.dot(nl, wi))
    scale = b.max2(b.unsq(b.norm(b.sq(x, 1)), -1), b.norm(y))  # [Q,K]
    hv = b.add(wi, woq)
    hl = b.norm(hv)
    chi = b.all_(b.gt(cos_i, zero), b.gt(cos_n, zero), b.gt(cos_l, zero), b.gt(dist, zero),
                 b.ge(dist, b.mul(b.const(DIST_EPSILON), scale)), b.gt(mask, b.const(0.5)), b.gt(hl, zero))
    hh = b.div(hv, b.unsq(b.where(chi, hl, one), -1))
    n_h = b.min2(b.dot(nq, hh), one)
    wo_h = b.mul(b.const(0.5), hl)
    pos_nh = b.gt(n_h, zero)
    powv = b.where(pos_nh, b.op("Exp", b.mul(sq_, b.op("Log", b.where(pos_nh, n_h, one)))), zero)
    pos_wo = b.gt(nwo, zero)
    safe_nwo = b.where(pos_wo, nwo, one)
    two = b.const(2.0)
    g1 = b.div(one, b.mul(b.const(4.0), safe_nwo))
    g2 = b.div(n_h, b.mul(two, wo_h))
    g3 = b.div(b.mul(n_h, cos_i), b.mul(b.mul(two, wo_h), safe_nwo))
    gst = b.where(pos_wo, b.min2(g1, b.min2(g2, g3)), zero)
    wl = b.div(cos_l, dist2)
    ws = b.where(chi, b.mul(b.mul(powv, gst), wl), zero)
    wd = b.where(chi, b.mul(cos_i, wl), zero)
    k = -1
    wsv, wdv = b.mul(ws, vis), b.mul(wd, vis)
    a1v, a1 = b.sum_axis(wsv, k, 1), b.sum_axis(ws, k, 1)  # [Q,1]
    b1v, b1 = b.sum_axis(b.mul(wd, vis), k, 1), b.sum_axis(wd, k, 1)
    frac = b.div(b.sum_axis(b.mul(vis, mask), k, 1), b.sum_axis(mask, k, 1))
    r_s = b.where(b.gt(a1, zero), b.div(a1v, b.where(b.gt(a1, zero), a1, one)), frac)
    r_d = b.where(b.gt(b1, zero), b.div(b1v, b.where(b.gt(b1, zero), b1, one)), frac)
    ratio = b.op("Concat", b.op("Concat", r_s, r_d, axis=-1), b.const([[1.0, 1.0], [0.0, 0.0]]), axis=0)
    # The Monte Carlo sums of shading.md §11 (estimator "mc", relight.render.shading's A1, A2, B1,
    # B3 with V), phi = (1 - h.w_i)^5 with h.w_i = |w_i + w_o| / 2.
    om = b.sub(one, wo_h)
    om2 = b.mul(om, om)
    phi = b.mul(b.mul(om2, om2), om)
    a2v = b.sum_axis(b.mul(wsv, phi), k, 1)
    b3v = b.sum_axis(b.mul(wdv, b.sub(one, phi)), k, 1)
    mc = b.op("Concat", b.op("Concat", a1v, a2v, b1v, b3v, axis=-1), b.const(np.zeros((2, 4))), axis=0)
    return ratio, mc


def build_analytic_graph() -> onnx.ModelProto:
    """Build and check the analytic-estimator graph (opset 18)."""
    b = _W([], [])
    zero, one = b.const(0.0), b.const(1.0)
    material = "material"
    rho = b.op("Gather", "mat_base_color", material, axis=0)  # [S,3]
    params = b.op("Gather", "mat_params", material, axis=0)
    r, r0, shin, has_map = (b.comp(params, i) for i in range(4))  # [S,1]
    muv = b.op("Gather", "mat_uv", material, axis=0)
    mmip = b.op("Gather", "mat_mip", material, axis=0)  # [S,2] int32

    # §3 frame, §4-§8 perturbed normal and shininess s'.
    n_hat = b.normalize("N")
    t_p = b.normalize(b.sub("T", b.mul(b.unsq(b.dot(n_hat, "T"), -1), n_hat)))
    n, s_p = _perturbed_normal(b, n_hat, t_p, shin, has_map, muv, mmip)
    wo = b.div(b.neg("P"), b.unsq(b.norm("P"), -1))  # [S,3]
    n_wo = b.unsq(b.dot(n, wo), -1)  # [S,1]

    # Polygons relative to x as segments; clipped by N^.w >= 0, then n.w >= 0.
    Pc, Lc = _split(b, "P", -1), _split(b, "light_center", 0)  # [S,1], [1,J]
    X = tuple(b.sub(Pc[i], Lc[i]) for i in range(3))  # x - c_l, [S,J]
    X3 = tuple(b.unsq(c, -1) for c in X)  # [S,J,1]
    nh3, n3 = _split(b, n_hat, -1, -1), _split(b, n, -1, -1)  # [S,1,1]
    # LTC: frame rows (t1, t2, n); t1 from w_o, else any perpendicular of n (relight.ltc.local_frame).
    t = b.sub(wo, b.mul(n_wo, n))
    tl = b.unsq(b.norm(t), -1)
    ax = b.where(b.lt(b.op("Abs", b.comp(n, 0)), b.const(0.9)), b.const([1.0, 0.0, 0.0]), b.const([0.0, 1.0, 0.0]))
    ta = b.sub(ax, b.mul(b.unsq(b.dot(n, ax), -1), n))
    t1 = b.normalize(b.where(b.gt(tl, b.const(FRAME_MIN_TANGENT)), t, ta))
    t2 = b.cross(n, t1)
    lk = _ltc_lookup(b, s_p, b.min2(n_wo, one))
    a_, b_, c_, d_ = (lk[k] for k in ("m00", "m02", "m20", "m22"))  # [S,1]
    # Q = M^-1 (t1, t2, n) and its cofactor matrix, rows
    rows3 = [b.add(b.mul(a_, t1), b.mul(b_, n)), t2, b.add(b.mul(c_, t1), b.mul(d_, n)),
             b.sub(b.mul(d_, t1), b.mul(c_, n)), b.mul(b.sub(b.mul(a_, d_), b.mul(b_, c_)), t2),
             b.sub(b.mul(a_, n), b.mul(b_, t1))]
    rows3 = [_split(b, r, -1, -1) for r in rows3]  # [S,1,1] components

    # Polygon sums: the Lambert vector F = sum theta g after the N^ and n clips (twice the vector
    # form factor), and the z part of the LTC sum after the z = 0 clip in LTC space; zeros (no
    # polygon work) with estimator "mc". Most calls need no clip at all (every light above both
    # horizons and the LTC's z = 0 plane of every row): an If tests that on the unclipped segments
    # and runs the clip-free sums then; otherwise each clip runs in its own If.
    pb = _W([], b.inits, b.n)  # the analytic branch
    seg = _segments(pb, X3)
    below = [_vdot(pb, seg[0], nh3), _vdot(pb, seg[0], n3), _vdot(pb, rows3[2], seg[0])]
    flat = [pb.op("Reshape", d, pb.const([-1], np.int64)) for d in below]
    any_below = pb.lt(pb.op("ReduceMin", pb.op("Concat", *flat, axis=0), keepdims=0), zero)

    def sums(sb: _W, clip: bool) -> list[str]:
        sg = seg
        if clip:
            sg = _clip_if_needed(sb, sg, nh3, ds=below[0])
            sg = _clip_if_needed(sb, sg, n3)
        f = _edge_sum(sb, sg)  # [S,J] each
        lsg = _to_ltc(sb, sg, rows3[:3], rows3[3:])
        if clip:
            zc, oc = sb.const(0.0), sb.const(1.0)
            lsg = _clip_if_needed(sb, lsg, (zc, zc, oc), ds=lsg[0][2], de=lsg[1][2])
        return f + _edge_sum(sb, lsg, (2,))

    branches = []
    for clip in (True, False):
        sb = _W([], b.inits, pb.n)
        outs = sums(sb, clip)
        pb.n = sb.n
        branches.append(helper.make_graph(sb.nodes, pb._name("sums_clip" if clip else "sums_noclip"), [],
                                          [helper.make_tensor_value_info(o, F32, None) for o in outs]))
    pres = [pb._name("polysum") for _ in range(4)]
    pb.nodes.append(helper.make_node("If", [any_below], pres, then_branch=branches[0], else_branch=branches[1]))
    zb = _W([], b.inits, pb.n)  # the Monte Carlo branch: no polygon work
    zeros = [zb.mul(X[0], zero) for _ in range(4)]
    b.n = zb.n
    is_mc = b.gt("estimator", b.const(0.5))  # [1]
    res = [b._name("polysum") for _ in range(4)]
    b.nodes.append(helper.make_node(
        "If", [b.sq(is_mc, 0)], res,
        then_branch=helper.make_graph(zb.nodes, b._name("poly_mc"), [], [helper.make_tensor_value_info(o, F32, None) for o in zeros]),
        else_branch=helper.make_graph(pb.nodes, b._name("poly_analytic"), [], [helper.make_tensor_value_info(o, F32, None) for o in pres])))
    F, zsum = res[:3], res[3]
    # Lambert: IB1 = F.n / 2 (>= 0 for the host's winding; the clamp only removes rounding);
    # IB3 = IB1 (1 - phi(w_F)), h_F = normalize(w_F + w_o).
    n2, wo2 = _split(b, n, -1), _split(b, wo, -1)  # [S,1]
    ib1 = b.max2(b.mul(b.const(0.5), _vdot(b, F, n2)), zero)
    fl = b.op("Sqrt", _vdot(b, F, F))
    finv = b.div(one, b.where(b.gt(fl, zero), fl, one))
    w_f = tuple(b.mul(c, finv) for c in F)
    hf = tuple(b.add(w_f[i], wo2[i]) for i in range(3))
    hfl = b.op("Sqrt", _vdot(b, hf, hf))
    hpos = b.gt(hfl, zero)
    om = b.sub(one, b.where(hpos, b.div(_vdot(b, hf, w_f), b.where(hpos, hfl, one)), one))
    om2 = b.mul(om, om)
    ib3 = b.mul(ib1, b.sub(one, b.mul(b.mul(om2, om2), om)))
    cos_int = b.mul(b.max2(zsum, zero), b.const(1.0 / (2.0 * math.pi)))
    scale = b.where(b.gt(n_wo, zero), b.div(cos_int, lk["horizon"]), zero)  # [S,J]; f_spec = 0 where n.w_o <= 0
    x1, x5 = b.mul(scale, lk["E1"]), b.mul(scale, lk["E5"])

    # One-sided light: x on the emitting side of its plane, n_l.(x - c_l) > 0 (all or nothing).
    front = b.f32(b.gt(_vdot(b, _split(b, "light_normal", 0), X), zero))  # [S,J]
    x1, x5, ib1, ib3 = (b.mul(q, front) for q in (x1, x5, ib1, ib3))
    b.nodes.append(helper.make_node("Concat", [b.unsq(q, -1) for q in (x1, x5, ib1, ib3)], ["integrals"], axis=-1))

    rows, mc_rows = _ratio_rows(b, "P", n, n_hat, wo, n_wo, s_p)
    b.nodes.append(helper.make_node("Gather", [rows, "ratio_index"], ["ratio"], axis=0))  # [S,J,2]
    ratio = "ratio"
    r_s, r_d = b.sq(b.slice_last(ratio, 0, 1)), b.sq(b.slice_last(ratio, 1, 2))
    spec = b.mul(b.mul(r, b.add(b.mul(r0, x1), b.mul(b.sub(one, r0), x5))), r_s)  # [S,J]
    # energy compensation (shading.md §10.2, analytic.md §3.2): the diffuse weight 1 - r E_spec(s', n.w_o)
    # instead of (1 - r) + r (1 - R0)(1 - phi); IB3 and B3 are then not needed
    comp = b.unsq(b.gt(b.op("Gather", "mat_energy", "material", axis=0), b.const(0.5)), -1)  # [S,1]
    w_comp = b.sub(one, b.mul(r, _specular_albedo(b, s_p, r0, n_wo, "albedo_grid", "albedo_table")))  # [S,1]
    diff = b.where(comp, b.mul(w_comp, ib1), b.add(b.mul(b.sub(one, r), ib1), b.mul(b.mul(r, b.sub(one, r0)), ib3)))
    diff = b.mul(diff, r_d)
    # estimator "mc": (A/N) [r (s'+2)/(2 pi) (R0 A1 + (1 - R0) A2)] and (A/N) [(1 - r) B1 + r (1 - R0) B3]
    mcs = b.op("Gather", mc_rows, "ratio_index", axis=0)  # [S,J,4]
    A1, A2, B1, B3 = (b.sq(b.slice_last(mcs, i, i + 1)) for i in range(4))
    w_mc = b.unsq("mc_weight", 0)  # [1,J]
    ds = b.div(b.mul(r, b.add(s_p, b.const(2.0))), b.const(2.0 * math.pi))  # [S,1]
    spec_mc = b.mul(b.mul(ds, b.add(b.mul(r0, A1), b.mul(b.sub(one, r0), A2))), w_mc)
    diff_mc = b.where(comp, b.mul(w_comp, B1), b.add(b.mul(b.sub(one, r), B1), b.mul(b.mul(r, b.sub(one, r0)), B3)))
    diff_mc = b.mul(diff_mc, w_mc)
    spec, diff = b.where(is_mc, spec_mc, spec), b.where(is_mc, diff_mc, diff)
    inv_pi = b.const(1.0 / math.pi)
    L_spec = b.op("MatMul", spec, "light_radiance")  # [S,3]
    L_diff = b.op("MatMul", b.mul(diff, inv_pi), "light_radiance")
    b.nodes.append(helper.make_node("Add", [L_spec, b.mul(rho, L_diff)], ["L_o"]))

    return finish_model(b, "relight_shade_analytic", INPUTS, OUTPUTS,
                        "Relight analytic estimator (spec/analytic.md); interface in spec/onnx.md §5",
                        {"relight:estimator": "analytic",
                         "relight:visibility": "16-bit halves in float32, decoded with Floor"})


_TYPES = {F32: "float32", I32: "int32"}


def all_nodes(graph: onnx.GraphProto) -> list[onnx.NodeProto]:
    """The graph's nodes and, recursively, those of its subgraphs (the If branches)."""
    out = []
    for node in graph.node:
        out.append(node)
        for attr in node.attribute:
            if attr.type == onnx.AttributeProto.GRAPH:
                out += all_nodes(attr.g)
    return out


def interface_markdown(model: onnx.ModelProto | None = None) -> str:
    """The graph's inputs, outputs and operator list as Markdown tables (spec/onnx.md §5 embeds this)."""
    model = model or build_analytic_graph()
    out = ["| name | dtype | shape | meaning |", "|---|---|---|---|"]
    for nm, t, shape, doc in INPUTS:
        out.append(f"| `{nm}` | {_TYPES[t]} | [{', '.join(map(str, shape))}] | {doc} |")
    out += ["", "| output | dtype | shape | meaning |", "|---|---|---|---|"]
    for nm, t, shape, doc in OUTPUTS:
        out.append(f"| `{nm}` | {_TYPES[t]} | [{', '.join(map(str, shape))}] | {doc} |")
    ops: dict[str, int] = {}
    nodes = all_nodes(model.graph)
    for node in nodes:
        ops[node.op_type] = ops.get(node.op_type, 0) + 1
    out += ["", f"Operators (opset {OPSET}, {len(nodes)} nodes, those of the If branches included): "
            + ", ".join(f"`{k}` x{v}" for k, v in sorted(ops.items()))]
    return "\n".join(out) + "\n"
