"""The spec's shading stage (spec/shading.md §3-§11) as one ONNX graph.

The graph shades a batch of covered shading subsamples against every stored light sample of every
light. Nothing of a bundle is baked in: all bundle and look data are inputs with dynamic axes
(S subsamples, W visibility words, K = 32 W light samples, M materials, X texels). Its interface
is documented in spec/onnx.md; ``INPUTS`` and ``OUTPUTS`` below are the machine-readable form.

Visibility bits are decoded with integer Div and Mod (bit b of word w = (w // 2^b) mod 2) rather
than BitShift/BitwiseAnd, which onnxruntime-web's WebGPU backend lacks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from ..energy import load_albedo_table
from ..format import SPEC_VERSION

__all__ = ["build_graph", "INPUTS", "OUTPUTS", "OPSET", "GRAPH_FEATURES", "DIST_EPSILON", "albedo_inputs"]

OPSET = 18
#: §15 item 3: a sample closer than this fraction of max(|x|, |y|) contributes 0.
DIST_EPSILON = 1e-12
#: Features a bundle may use and still be shaded by this graph (the host handles composite modes).
GRAPH_FEATURES = ("light:disk", "light:rect", "visibility:paged", "composite:delta", "precision:half",
                  "gbuffer:splitSS", "maps:normal", "maps:height", "composite:indirect", "material:energyCompensation")

F32, I64 = TensorProto.FLOAT, TensorProto.INT64

# name, element type, shape (named dims), meaning
INPUTS: list[tuple[str, int, list[str | int], str]] = [
    ("P", F32, ["S", 3], "camera-relative position x of each shading subsample"),
    ("N", F32, ["S", 3], "stored shading normal N (need not be exactly unit)"),
    ("T", F32, ["S", 3], "stored tangent T"),
    ("UV", F32, ["S", 2], "texture coordinate (u, v) before the look's UV transform"),
    ("material", I64, ["S"], "row of the material table for this subsample's surface"),
    ("vis_words", I64, ["S", "W"], "visibility words 0..2^32-1; global sample 32 w + b is bit b of word w"),
    ("sample_pos", F32, ["K", 3], "camera-relative light sample positions y (K = 32 W, padding allowed)"),
    ("sample_normal", F32, ["K", 3], "emitting direction n_l of each sample's light"),
    ("sample_weight", F32, ["K", 3], "A_l / N_l * L_e,l (RGB, look multipliers applied); 0 for padding samples"),
    ("mat_base_color", F32, ["M", 3], "rho per material"),
    ("mat_params", F32, ["M", 4], "reflectivity r, R0, shininess s, has_map (0 or 1)"),
    ("mat_uv", F32, ["M", 6], "UV transform: scale_u, scale_v, cos(theta), sin(theta), offset_u, offset_v"),
    ("mat_map", I64, ["M", 3], "map texels: first texel offset in `texels`, width W_t, height H_t"),
    ("texels", F32, ["X", 3], "decoded unit tangent-space normals of all maps, row-major per map"),
    ("mat_energy", F32, ["M"], "1: energy compensation (diffuse weight 1 - E_spec(n.wo), shading.md §10.2); 0: the 1.0 model"),
    ("albedo_table", F32, ["A", 2], "E1, E5 of relight.energy's table, node (i, j) at row i * nMu + j (A = nAlpha nMu)"),
    ("albedo_grid", F32, [5], "the table's grid: nAlpha, nMu, ln(alphaMin), kappa, w (relight.energy)"),
]
OUTPUTS: list[tuple[str, int, list[str | int], str]] = [
    ("L_o", F32, ["S", 3], "direct radiance of each subsample (spec/shading.md §11)"),
]


@dataclass
class _B:
    """A tiny expression builder over onnx.helper: each method adds one node, returns its output."""

    nodes: list
    inits: list
    n: int = 0

    def _name(self, hint: str) -> str:
        self.n += 1
        return f"{hint}_{self.n}"

    def op(self, op: str, *inputs: str, hint: str | None = None, **attrs) -> str:
        out = self._name(hint or op.lower())
        self.nodes.append(helper.make_node(op, list(inputs), [out], **attrs))
        return out

    def const(self, value, dtype=np.float32, hint: str = "c") -> str:
        name = self._name(hint)
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    # arithmetic
    def add(self, a, b): return self.op("Add", a, b)
    def sub(self, a, b): return self.op("Sub", a, b)
    def mul(self, a, b): return self.op("Mul", a, b)
    def div(self, a, b): return self.op("Div", a, b)
    def neg(self, a): return self.op("Neg", a)
    def min2(self, a, b): return self.op("Min", a, b)
    def max2(self, a, b): return self.op("Max", a, b)
    def where(self, c, a, b): return self.op("Where", c, a, b)
    def gt(self, a, b): return self.op("Greater", a, b)
    def ge(self, a, b): return self.op("GreaterOrEqual", a, b)
    def and_(self, a, b): return self.op("And", a, b)

    def slice_last(self, x, start: int, end: int) -> str:
        return self.op("Slice", x, self.const([start], np.int64), self.const([end], np.int64), self.const([-1], np.int64))

    def dot(self, a, b) -> str:
        """Dot product over the last axis (size 3), keepdims=False."""
        return self.op("ReduceSum", self.mul(a, b), self.const([-1], np.int64), keepdims=0)

    def norm(self, a) -> str:
        return self.op("Sqrt", self.dot(a, a))

    def unsq(self, a, axis: int) -> str:
        return self.op("Unsqueeze", a, self.const([axis], np.int64))

    def normalize(self, a) -> str:
        return self.div(a, self.unsq(self.norm(a), -1))

    def cross(self, a, b) -> str:
        ax, ay, az = (self.slice_last(a, i, i + 1) for i in range(3))
        bx, by, bz = (self.slice_last(b, i, i + 1) for i in range(3))
        cx = self.sub(self.mul(ay, bz), self.mul(az, by))
        cy = self.sub(self.mul(az, bx), self.mul(ax, bz))
        cz = self.sub(self.mul(ax, by), self.mul(ay, bx))
        return self.op("Concat", cx, cy, cz, axis=-1)


def _bilinear_normal(b: _B, uv: str, mat_uv: str, mat_map: str, has_map: str, texels: str) -> tuple[str, str]:
    """§4-§6, §8 steps 1-2: the filtered, rotated tangent-space normal m' [S,3]; returns (m', has_map_bool)."""
    su, sv = b.slice_last(mat_uv, 0, 1), b.slice_last(mat_uv, 1, 2)
    cos_t, sin_t = b.slice_last(mat_uv, 2, 3), b.slice_last(mat_uv, 3, 4)
    ou, ov = b.slice_last(mat_uv, 4, 5), b.slice_last(mat_uv, 5, 6)
    u, v = b.slice_last(uv, 0, 1), b.slice_last(uv, 1, 2)
    au, av = b.mul(su, u), b.mul(sv, v)
    up = b.add(b.sub(b.mul(cos_t, au), b.mul(sin_t, av)), ou)  # u' = R(theta)(a . u) + o
    vp = b.add(b.add(b.mul(sin_t, au), b.mul(cos_t, av)), ov)
    off = b.slice_last(mat_map, 0, 1)
    wt, ht = b.slice_last(mat_map, 1, 2), b.slice_last(mat_map, 2, 3)
    wtf, htf = b.op("Cast", wt, to=F32), b.op("Cast", ht, to=F32)
    half = b.const(0.5)
    xi = b.sub(b.mul(up, wtf), half)
    eta = b.sub(b.mul(b.sub(b.const(1.0), vp), htf), half)
    xi0, eta0 = b.op("Floor", xi), b.op("Floor", eta)
    dx, dy = b.sub(xi, xi0), b.sub(eta, eta0)
    i0, j0 = b.op("Cast", xi0, to=I64), b.op("Cast", eta0, to=I64)
    one_i = b.const([1], np.int64)
    # Non-negative remainders (ONNX integer Mod with fmod=0 takes the divisor's sign).
    i_0, i_1 = b.op("Mod", i0, wt, fmod=0), b.op("Mod", b.add(i0, one_i), wt, fmod=0)
    j_0, j_1 = b.op("Mod", j0, ht, fmod=0), b.op("Mod", b.add(j0, one_i), ht, fmod=0)

    def tex(i: str, j: str) -> str:
        idx = b.add(off, b.add(b.mul(j, wt), i))  # [S,1]
        return b.op("Gather", texels, b.op("Squeeze", idx, b.const([-1], np.int64)), axis=0)  # [S,3]

    one = b.const(1.0)
    w00 = b.mul(b.sub(one, dx), b.sub(one, dy))
    w10 = b.mul(dx, b.sub(one, dy))
    w01 = b.mul(b.sub(one, dx), dy)
    w11 = b.mul(dx, dy)
    m = b.add(b.add(b.mul(w00, tex(i_0, j_0)), b.mul(w10, tex(i_1, j_0))),
              b.add(b.mul(w01, tex(i_0, j_1)), b.mul(w11, tex(i_1, j_1))))
    # §8 step 1: zero or non-finite -> (0,0,1), else normalise.
    mlen = b.norm(m)
    ok = b.and_(b.gt(mlen, b.const(0.0)), b.op("Not", b.op("IsInf", mlen)))
    ok = b.and_(ok, b.op("Not", b.op("IsNaN", mlen)))
    flat = b.const([0.0, 0.0, 1.0])
    has = b.gt(has_map, b.const(0.5))  # [S,1]
    use = b.unsq(b.and_(b.op("Squeeze", has, b.const([-1], np.int64)), ok), -1)
    safe_len = b.where(b.unsq(ok, -1), b.unsq(mlen, -1), b.const(1.0))
    m = b.where(use, b.div(m, safe_len), flat)
    # §8 step 2: rotate xy by -theta.
    mx, my, mz = (b.slice_last(m, i, i + 1) for i in range(3))
    mxp = b.add(b.mul(mx, cos_t), b.mul(my, sin_t))
    myp = b.sub(b.mul(my, cos_t), b.mul(mx, sin_t))
    return b.op("Concat", mxp, myp, mz, axis=-1), use


def albedo_inputs() -> dict[str, np.ndarray]:
    """The feeds ``albedo_table`` (float32 [nAlpha nMu, 2]) and ``albedo_grid`` (float32 [5]) from
    relight.energy's packaged table: the same for every bundle and look."""
    t = load_albedo_table()
    na, nm = t.shape
    grid = np.array([na, nm, math.log(t.alpha_min), t.kappa, t.w], np.float32)
    return {"albedo_table": t.e.reshape(na * nm, 2).astype(np.float32), "albedo_grid": grid}


def _specular_albedo(b: _B, shin: str, r0: str, n_wo: str, grid: str, table: str) -> str:
    """§10.2: E_spec = R0 E1 + (1 - R0) E5 [S,1] by relight.energy's bilinear lookup at (s, n.w_o);
    0 where n.w_o <= 0. ``shin``, ``r0``: [S,1]; ``n_wo``: [S,1]."""
    zero, one = b.const(0.0), b.const(1.0)
    na, nm = b.slice_last(grid, 0, 1), b.slice_last(grid, 1, 2)  # [1] each
    ln_amin, kappa, w = b.slice_last(grid, 2, 3), b.slice_last(grid, 3, 4), b.slice_last(grid, 4, 5)
    alpha = b.op("Sqrt", b.div(b.const(2.0), b.add(b.max2(shin, zero), b.const(2.0))))
    xa = b.mul(b.op("Clip", b.sub(one, b.div(b.op("Log", alpha), ln_amin)), zero, one), b.sub(na, one))
    mu = b.op("Clip", n_wo, zero, one)
    ka = b.mul(kappa, alpha)
    y = b.add(b.div(b.mul(b.mul(w, mu), b.add(one, ka)), b.add(mu, ka)), b.mul(b.sub(one, w), mu))
    xm = b.mul(b.op("Clip", y, zero, one), b.sub(nm, one))
    two = b.const(2.0)
    i0 = b.min2(b.max2(b.op("Floor", xa), zero), b.sub(na, two))
    j0 = b.min2(b.max2(b.op("Floor", xm), zero), b.sub(nm, two))
    fa, fm = b.sub(xa, i0), b.sub(xm, j0)
    base = b.op("Cast", b.add(b.mul(i0, nm), j0), to=I64)  # [S,1], exact: < 2^24
    nm_i = b.op("Cast", nm, to=I64)
    one_i = b.const([1], np.int64)

    def at(idx: str) -> str:
        return b.op("Gather", table, b.op("Squeeze", idx, b.const([-1], np.int64)), axis=0)  # [S,2]

    e = b.add(b.add(b.mul(b.mul(b.sub(one, fa), b.sub(one, fm)), at(base)), b.mul(b.mul(fa, b.sub(one, fm)), at(b.add(base, nm_i)))),
              b.add(b.mul(b.mul(b.sub(one, fa), fm), at(b.add(base, one_i))), b.mul(b.mul(fa, fm), at(b.add(b.add(base, nm_i), one_i)))))
    e_spec = b.add(b.mul(r0, b.slice_last(e, 0, 1)), b.mul(b.sub(one, r0), b.slice_last(e, 1, 2)))
    return b.where(b.gt(n_wo, zero), e_spec, zero)


def build_graph() -> onnx.ModelProto:
    """Build and check the shading graph (opset 18)."""
    b = _B([], [])
    P, N, T, UV, material, words = "P", "N", "T", "UV", "material", "vis_words"
    spos, snrm, sw = "sample_pos", "sample_normal", "sample_weight"

    # Per-subsample material rows.
    rho = b.op("Gather", "mat_base_color", material, axis=0)  # [S,3]
    params = b.op("Gather", "mat_params", material, axis=0)  # [S,4]
    r, r0, shin = (b.slice_last(params, i, i + 1) for i in range(3))  # [S,1]
    has_map = b.slice_last(params, 3, 4)
    muv = b.op("Gather", "mat_uv", material, axis=0)
    mmap = b.op("Gather", "mat_map", material, axis=0)

    # §3 tangent frame.
    n_hat = b.normalize(N)
    tn = b.sub(T, b.mul(b.unsq(b.dot(n_hat, T), -1), n_hat))
    t_p = b.normalize(tn)
    bit = b.cross(n_hat, t_p)
    # §8 perturbed normal.
    mp, _ = _bilinear_normal(b, UV, muv, mmap, has_map, "texels")
    mx, my, mz = (b.slice_last(mp, i, i + 1) for i in range(3))
    comb = b.add(b.add(b.mul(mx, t_p), b.mul(my, bit)), b.mul(mz, n_hat))
    clen = b.unsq(b.norm(comb), -1)
    cok = b.and_(b.gt(clen, b.const(0.0)), b.op("Not", b.op("IsNaN", clen)))
    n = b.where(cok, b.div(comb, b.where(cok, clen, b.const(1.0))), n_hat)  # §15 item 6

    # Directions. Shapes: per subsample [S,1,3], per sample [1,K,3] -> [S,K,...].
    xlen = b.norm(P)  # [S]
    wo = b.div(b.neg(P), b.unsq(xlen, -1))  # [S,3]
    d = b.sub(b.unsq(spos, 0), b.unsq(P, 1))  # [S,K,3]
    dist2 = b.dot(d, d)  # [S,K]
    dist = b.op("Sqrt", dist2)
    wi = b.div(d, b.unsq(dist, -1))
    n3, nh3, wo3 = b.unsq(n, 1), b.unsq(n_hat, 1), b.unsq(wo, 1)
    cos_i = b.dot(n3, wi)  # [S,K]
    cos_n = b.dot(nh3, wi)
    cos_l = b.neg(b.dot(b.unsq(snrm, 0), wi))
    ylen = b.norm(spos)  # [K]
    scale = b.max2(b.unsq(xlen, -1), b.unsq(ylen, 0))  # [S,K]

    # Visibility bits: (word // 2^b) mod 2, laid out [S, W, 32] -> [S, K].
    pow2 = b.const((2 ** np.arange(32, dtype=np.int64)).reshape(1, 1, 32), np.int64)
    bits = b.op("Mod", b.div(b.unsq(words, -1), pow2), b.const(2, np.int64), fmod=0)
    shape_sk = b.op("Concat", b.op("Shape", words, end=1), b.const([-1], np.int64), axis=0)
    vis = b.op("Reshape", bits, shape_sk)
    zero = b.const(0.0)
    chi = b.and_(b.gt(b.op("Cast", vis, to=F32), b.const(0.5)), b.gt(cos_i, zero))
    chi = b.and_(chi, b.gt(cos_n, zero))
    chi = b.and_(chi, b.gt(cos_l, zero))
    chi = b.and_(chi, b.gt(dist, zero))
    chi = b.and_(chi, b.ge(dist, b.mul(b.const(DIST_EPSILON), scale)))

    # §10 BRDF in the stable form of §11.
    h = b.normalize(b.add(wi, wo3))  # [S,K,3]
    n_h = b.dot(n3, h)
    wo_h = b.dot(wo3, h)
    h_wi = b.dot(h, wi)
    n_wo = b.dot(n, wo)  # [S]
    n_wo2 = b.unsq(n_wo, -1)  # [S,1]
    one = b.const(1.0)
    t5 = b.sub(one, b.max2(zero, h_wi))
    t5sq = b.mul(t5, t5)
    F = b.add(r0, b.mul(b.sub(one, r0), b.mul(b.mul(t5sq, t5sq), t5)))  # [S,K]
    pos_nh = b.gt(n_h, zero)
    safe_nh = b.where(pos_nh, n_h, one)
    powv = b.where(pos_nh, b.op("Exp", b.mul(shin, b.op("Log", safe_nh))), zero)  # §15 item 5
    D = b.mul(b.div(b.add(shin, b.const(2.0)), b.const(2.0 * math.pi)), powv)
    pos_wo = b.gt(n_wo2, zero)
    safe_nwo = b.where(pos_wo, n_wo2, one)
    two = b.const(2.0)
    term1 = b.div(one, b.mul(b.const(4.0), safe_nwo))
    term2 = b.div(n_h, b.mul(two, wo_h))
    term3 = b.div(b.mul(n_h, cos_i), b.mul(b.mul(two, wo_h), safe_nwo))
    fspec_cos = b.where(pos_wo, b.mul(b.mul(F, D), b.min2(term1, b.min2(term2, term3))), zero)
    # f cos_i = r fspec_cos + rho/pi cos_i (1 - r F): a scalar lobe and a rho-weighted lobe.
    g = b.div(cos_l, dist2)  # [S,K]
    a_spec = b.where(chi, b.mul(b.mul(r, fspec_cos), g), zero)
    # §10.2: a compensated material weights the diffuse by 1 - r E_spec(n.wo) instead of 1 - r F
    comp = b.unsq(b.gt(b.op("Gather", "mat_energy", material, axis=0), b.const(0.5)), -1)  # [S,1]
    f_diff = b.where(comp, _specular_albedo(b, shin, r0, n_wo2, "albedo_grid", "albedo_table"), F)  # [S,K]
    a_diff = b.where(chi, b.mul(b.div(b.mul(cos_i, b.sub(one, b.mul(r, f_diff))), b.const(math.pi)), g), zero)
    L_spec = b.op("MatMul", a_spec, sw)  # [S,3]
    L_diff = b.op("MatMul", a_diff, sw)
    b.nodes.append(helper.make_node("Add", [L_spec, b.mul(rho, L_diff)], ["L_o"]))

    return finish_model(b, "relight_shade", INPUTS, OUTPUTS,
                        "Relight Bundle shading stage (spec/shading.md); interface in spec/onnx.md",
                        {"relight:features": ",".join(GRAPH_FEATURES),
                         "relight:bitDecoding": "integer Div/Mod (no BitShift/BitwiseAnd)"})


def finish_model(b: "_B", name: str, inputs_table: list, outputs_table: list, doc: str,
                 props: dict[str, str]) -> onnx.ModelProto:
    """The checked, shape-inferred model of the nodes in ``b``: graph inputs and outputs from the
    (name, type, shape, meaning) tables with their meanings as doc strings, opset OPSET, IR 8
    (onnxruntime of 2024+ reads IR 8 with opset 18), and ``props`` plus relight:specVersion."""
    inputs = [helper.make_tensor_value_info(nm, t, shape) for nm, t, shape, _ in inputs_table]
    outputs = [helper.make_tensor_value_info(nm, t, shape) for nm, t, shape, _ in outputs_table]
    graph = helper.make_graph(b.nodes, name, inputs, outputs, b.inits)
    for (_, _, _, meaning), vi in zip(inputs_table, graph.input):
        vi.doc_string = meaning
    for (_, _, _, meaning), vi in zip(outputs_table, graph.output):
        vi.doc_string = meaning
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="relight", producer_version=SPEC_VERSION, doc_string=doc)
    model.ir_version = 8
    helper.set_model_props(model, {"relight:specVersion": SPEC_VERSION, **props})
    onnx.checker.check_model(model, full_check=True)
    return onnx.shape_inference.infer_shapes(model, check_type=True, strict_mode=True)


_TYPES = {F32: "float32", I64: "int64"}


def interface_markdown(model: onnx.ModelProto | None = None) -> str:
    """The graph's inputs, outputs and operator list as Markdown tables (spec/onnx.md embeds this)."""
    model = model or build_graph()
    out = ["| name | dtype | shape | meaning |", "|---|---|---|---|"]
    for nm, t, shape, doc in INPUTS:
        out.append(f"| `{nm}` | {_TYPES[t]} | [{', '.join(map(str, shape))}] | {doc} |")
    out += ["", "| output | dtype | shape | meaning |", "|---|---|---|---|"]
    for nm, t, shape, doc in OUTPUTS:
        out.append(f"| `{nm}` | {_TYPES[t]} | [{', '.join(map(str, shape))}] | {doc} |")
    ops: dict[str, int] = {}
    for n in model.graph.node:
        ops[n.op_type] = ops.get(n.op_type, 0) + 1
    out += ["", f"Operators (opset {OPSET}, {len(model.graph.node)} nodes): "
            + ", ".join(f"`{k}` x{v}" for k, v in sorted(ops.items()))]
    return "\n".join(out) + "\n"
