"""The analytic-estimator ONNX graph (relight.onnx.analytic_graph) and its host (analytic_host,
OnnxRenderer(estimator="analytic")): against relight.ltc's float64 references, a float64 numpy
ratio estimator, the Monte Carlo graph (diffuse light, where the analytic integral is exact) and the
torch analytic renderer."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

import relight
from relight import ltc
from relight.errors import InvalidRequest
from relight.onnx.analytic_graph import (INPUTS, OUTPUTS, VIS_BITS, WEB_OPERATORS, all_nodes, build_analytic_graph,
                                         interface_markdown)
from relight.onnx.analytic_host import DISC_POLYGON_VERTICES, mip_pyramid, pair_visibility, shading_cells
from relight.onnx.graph import albedo_inputs
from relight.onnx.runtime import OnnxRenderer
from relight.synthetic import make_room

from minimal import minimal_bundle_data

ROOT = Path(__file__).resolve().parents[2]

#: Graph (float32) against relight.ltc (float64) for the same polygon and frame. Each edge term
#: theta_e g_e is rounded to ~eps = 6e-8 relative to theta_e, so a light subtending theta ~ 1e-3
#: carries ~eps / theta = 6e-5 relative (rect-small-far: measured 8e-5 in Lambert's IB1, ~4e-4 in
#: the LTC space of a sharp lobe, which stretches it); near the horizon a value is a small
#: difference of up to 35 edge terms of size ~1, absolute ~35 eps of its natural scale
#: (disc-near-plane: 3e-6 of the largest IB1). The natural scale of X1, X5 is the lobe's whole
#: integral E1 (as relight.ltc's validation, "errorOverE"), of IB1, IB3 the scene's largest IB1.
#: Bounds: 4e-4 relative plus 2e-5 of the natural scale; a wrong clip, chord, frame or lookup
#: changes values by > 1e-2 of them.
INTEGRAL_REL = 4e-4
INTEGRAL_ABS = 2e-5
#: Ratio estimator, float32 sums of <= 64 terms against float64: measured < 1e-6; 1e-5 leaves 10x.
RATIO_ABS = 1e-5
#: Diffuse only (r = 0): the analytic value is the exact Lambert integral times the ratio, the
#: Monte Carlo graph estimates the same with 512 stratified samples. Measured mean |diff| / mean
#: 2.1e-4 (rect window) and 3.5e-5 (curved room); 2e-3 leaves ~10x; a missing cosine, a wrong
#: clip or winding moves it by > 1e-2.
DIFFUSE_VS_MC = 2e-3


@pytest.fixture(scope="module")
def model() -> onnx.ModelProto:
    return build_analytic_graph()


@pytest.fixture(scope="module")
def session(model: onnx.ModelProto) -> ort.InferenceSession:
    return ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])


def test_graph_is_portable(model: onnx.ModelProto) -> None:
    onnx.checker.check_model(model, full_check=True)
    onnx.shape_inference.infer_shapes(model, check_type=True, strict_mode=True)
    ops = {n.op_type for n in all_nodes(model.graph)}
    assert "If" in ops and len(all_nodes(model.graph)) > len(model.graph.node), "subgraphs are checked too"
    assert ops <= WEB_OPERATORS, f"not in onnxruntime-web's WebGPU table: {sorted(ops - WEB_OPERATORS)}"
    assert not ops & {"BitShift", "BitwiseAnd", "And", "Or", "Mod", "Max", "Min", "IsNaN", "IsInf"}
    assert all(np.prod(i.dims) <= 64 for i in model.graph.initializer), "only small constants, never bundle data"
    types = {vi.name: vi.type.tensor_type.elem_type for vi in model.graph.input}
    assert set(types.values()) <= {onnx.TensorProto.FLOAT, onnx.TensorProto.INT32}, "no int64 inputs (WebGPU)"
    assert [vi.name for vi in model.graph.input] == [nm for nm, *_ in INPUTS]
    assert [vi.name for vi in model.graph.output] == [nm for nm, *_ in OUTPUTS]
    props = {p.key: p.value for p in model.metadata_props}
    assert props["relight:estimator"] == "analytic" and props["relight:specVersion"] == relight.SPEC_VERSION


def test_spec_documents_the_analytic_interface(model: onnx.ModelProto) -> None:
    text = (ROOT / "spec" / "onnx.md").read_text()
    block = text.split("<!-- analytic-interface:begin", 1)[1].split("-->", 1)[1].split("<!-- analytic-interface:end -->", 1)[0]
    assert block.strip() == interface_markdown(model).strip()


def test_disc_polygon_matches_the_torch_renderer() -> None:
    from relight.render.analytic import DISC_POLYGON_VERTICES as TORCH_K

    assert DISC_POLYGON_VERTICES == TORCH_K


# ----------------------------------------------------------------------------- direct graph feeds
def _table(seed: int) -> ltc.LtcTable:
    """A random but valid LTC table (det M^-1 > 0), so that every channel and the off-diagonal
    terms matter; the graph must reproduce relight.ltc's lookup and integral for any table."""
    rng = np.random.default_rng(seed)
    na, nm = 7, 9
    p = np.zeros((na, nm, len(ltc.CHANNELS)))
    col = {c: i for i, c in enumerate(ltc.CHANNELS)}
    p[..., col["m00"]] = 1 + rng.random((na, nm))
    p[..., col["m02"]] = rng.normal(size=(na, nm)) * 0.3
    p[..., col["m20"]] = rng.normal(size=(na, nm)) * 0.3
    p[..., col["m22"]] = 1 + rng.random((na, nm))
    p[..., col["E1"]] = 0.5 + 0.5 * rng.random((na, nm))
    p[..., col["E5"]] = 0.05 + 0.1 * rng.random((na, nm))
    meta = {"version": 1, "grid": {"nAlpha": na, "nMu": nm, "alphaPower": 2.5, "alphaMin": 0.0014}}
    return ltc.table_from_arrays(p.astype(np.float32), meta)


def _ltc_feeds(t: ltc.LtcTable) -> dict[str, np.ndarray]:
    na, nm = t.alpha.size, t.mu.size
    cols = {"m00": t.minv[..., 0, 0], "m02": t.minv[..., 0, 2], "m20": t.minv[..., 2, 0], "m22": t.minv[..., 2, 2],
            "E1": t.e1, "E5": t.e5}
    tab = np.stack([cols[c] for c in ltc.CHANNELS], -1).reshape(na * nm, -1).astype(np.float32)
    return {"ltc_table": tab, "ltc_grid": np.array([na, nm, t.alpha_min, t.alpha_power], np.float32)}


def _polygon(center, ex, ey, disc: bool) -> tuple[np.ndarray, np.ndarray]:
    """World vertices (float64 [V,3], wound as the host winds them) and the emitting normal of a
    rect (+-ex +-ey) or a disc of radius |ex| in the plane (ex, ey)."""
    ex, ey = np.asarray(ex, float), np.asarray(ey, float)
    if disc:
        local = ltc.disc_polygon_local(1.0, DISC_POLYGON_VERTICES)
    else:
        local = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    off = local[:, :1] * ex + local[:, 1:] * ey
    n_l = np.cross(ex, ey) / np.linalg.norm(np.cross(ex, ey))
    if float(np.cross(off, np.roll(off, -1, 0)).sum(0) @ n_l) > 0:
        off = off[::-1].copy()
    return np.asarray(center, float) + off, n_l


def _feeds(P, N, texel, shin: float, center, verts, n_l, t: ltc.LtcTable) -> dict[str, np.ndarray]:
    """One light, one material; ``texel``: None (no map) or the one texel of a 1x1 map (so n != N^)."""
    S = len(P)
    T = np.cross(N, [0.3, 0.5, 0.8])
    off = verts - center
    nxt = np.roll(off, -1, 0)
    f = lambda a: np.ascontiguousarray(a, dtype=np.float32)
    tex = [[0.0, 0.0, 1.0, 0.0]] + ([] if texel is None else [list(texel) + [0.0]])
    return {"P": f(P), "N": f(N), "T": f(T), "UV": f(np.full((S, 2), 0.5)), "uv_diff": np.zeros((S, 4, 2), np.float32),
            "uv_diff_ok": np.zeros((S, 4), np.float32), "material": np.zeros(S, np.int32),
            "ratio_index": np.zeros((S, 1), np.int32), "light_center": f([center]), "light_offsets": f([off]),
            "light_edges": f([nxt - off]), "light_cross": f([np.cross(off, nxt)]), "light_normal": f([n_l]),
            "light_radiance": np.ones((1, 3), np.float32), "pair_subsample": np.zeros(0, np.int32),
            "pair_light": np.zeros(0, np.int32), "pair_vis": np.zeros((0, 2), np.float32),
            "sample_pos": np.zeros((1, 32, 3), np.float32), "sample_mask": np.zeros((1, 32), np.float32),
            "mat_base_color": np.ones((1, 3), np.float32),
            "mat_params": np.array([[0.5, 0.04, shin, 0.0 if texel is None else 1.0]], np.float32),
            "mat_energy": np.zeros(1, np.float32), **albedo_inputs(),
            "mat_uv": np.array([[1, 1, 1, 0, 0, 0]], np.float32),
            "mat_mip": np.array([[0 if texel is None else 1, 0]], np.int32),
            "mip_levels": np.array([[0, 1, 1], [1, 1, 1]], np.int32), "texels": f(tex),
            "prefilter": np.zeros(1, np.float32), "estimator": np.zeros(1, np.float32),
            "mc_weight": np.ones(1, np.float32), **_ltc_feeds(t)}


def _perturbed(N: np.ndarray, texel) -> np.ndarray:
    """§3, §8 for a constant map texel, float64 (the frame's tangent as in :func:`_feeds`)."""
    if texel is None:
        return N
    T = np.cross(N, [0.3, 0.5, 0.8])
    Tp = T - np.sum(N * T, -1, keepdims=True) * N
    Tp /= np.linalg.norm(Tp, axis=-1, keepdims=True)
    B = np.cross(N, Tp)
    m = np.asarray(texel, float) / np.linalg.norm(texel)
    n = m[0] * Tp + m[1] * B + m[2] * N
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


MEASURED: dict[str, np.ndarray] = {}  # largest error relative to max(|ref|, 1e-3 of the scene's max), per scene
SCENES = {
    # name: (light centre, ex, ey, disc, shading points' z offset, point spread)
    "rect-above": ((0.3, 2.0, -4.0), (0.8, 0, 0.1), (0, 0.2, 0.7), False, 0.0, 1.0),
    "disc-above": ((0.0, 2.5, -5.0), (0.6, 0, 0), (0, 0, 0.6), True, 0.0, 1.0),
    "rect-grazing": ((0.0, 0.05, -5.0), (2.0, 0, 0), (0, 0.04, 0.5), False, 0.0, 1.0),
    "disc-near-plane": ((0.0, 1e-4, -5.0), (0.5, 0, 0), (0, 0, 0.5), True, 0.0, 0.4),
    "rect-small-far": ((0.0, 9.0, -9.0), (0.01, 0, 0), (0, 0.007, 0.007), False, 0.0, 0.5),
    "rect-huge": ((0.0, 0.5, -5.0), (50.0, 0, 0), (0, 0, 50.0), False, 0.0, 1.0),
}


@pytest.mark.parametrize("texel", [None, (0.3, -0.2, 0.9)], ids=["no-map", "tilted-map"])
@pytest.mark.parametrize("name", sorted(SCENES))
@pytest.mark.parametrize("shin", [0.0, 40.0, 1e5])
def test_integrals_match_the_ltc_references(session, name: str, texel, shin: float) -> None:
    """X1, X5 (LTC), IB1 (Lambert) and IB3 of the graph against relight.ltc on the points of a floor
    (N^ = +y, and a bumpy stand-in: N^ tilted per point), for a random and the packaged table."""
    c, ex, ey, disc, _, spread = SCENES[name]
    c = np.asarray(c) - [0.0, 1.0, 0.0]  # the floor y = -1 lies 1 below the camera: n.w_o > 0
    verts, n_l = _polygon(c, ex, ey, disc)
    rng = np.random.default_rng(len(name))
    S = 40
    P = np.c_[rng.uniform(-spread, spread, S), np.full(S, -1.0), -5.0 + rng.uniform(-spread, spread, S)]
    N = np.tile([0.0, 1.0, 0.0], (S, 1))
    N[S // 2:] += rng.normal(size=(S - S // 2, 3)) * 0.2
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    tables = [_table(3)]
    try:
        tables.append(ltc.load_ltc_table())
    except FileNotFoundError:  # the packaged table is written by `relight ltc-fit`
        pytest.fail("relight/data/ltc_relight_1.{json,f32} missing: run `relight ltc-fit`")
    for t in tables:
        out = session.run(["integrals"], _feeds(P, N, texel, shin, np.asarray(c), verts, n_l, t))[0][:, 0]
        x32 = P.astype(np.float32).astype(np.float64)
        N32 = N.astype(np.float32).astype(np.float64)
        N32 /= np.linalg.norm(N32, axis=1, keepdims=True)
        n = _perturbed(N32, texel)
        ref = np.zeros((S, 4))
        natural = np.zeros((S, 4))  # the columns' natural scales: E1 (the whole lobe), and the scene's max IB1
        for i in range(S):
            wo = -x32[i] / np.linalg.norm(x32[i])
            natural[i, :2] = ltc.lookup(shin, max(float(n[i] @ wo), 0.0), t).e1
            if n_l @ (x32[i] - c) <= 0:
                continue
            poly = verts - x32[i]
            ref[i, :2] = ltc.ltc_polygon_integral(poly, n[i], wo, shin, N32[i], t)
            ref[i, 2] = ltc.lambert_polygon_integral(poly, n[i], N32[i])
            ref[i, 3] = ltc.ib3_approximation(poly, n[i], wo, N32[i])
        scale = np.abs(ref).max(axis=0)
        assert (scale > 0).all(), "the scene must light its points and show them a highlight"
        natural[:, 2:] = scale[2:]
        err = np.abs(out - ref)
        tol = INTEGRAL_REL * np.abs(ref) + INTEGRAL_ABS * natural
        assert (err <= tol).all(), f"{name}: max err / tolerance per column {(err / tol).max(0)}"
        MEASURED[name] = np.maximum(MEASURED.get(name, 0.0), (err / tol).max(0))


def test_ratio_estimator_matches_numpy(session) -> None:
    """Mixed pairs: R_s, R_d against a float64 numpy evaluation of the sums with and without V
    (relight.ltc.specular_lobe is the spec's lobe; its constant (s+2)/2pi cancels in the ratio);
    and with estimator 1 the Monte Carlo radiance of the same pairs (float32 sums of <= 64 terms:
    1e-5 relative leaves > 10x over their rounding)."""
    rng = np.random.default_rng(7)
    S, K, shin = 24, 64, 60.0
    c = np.array([0.0, 2.0, -5.0])
    verts, n_l = _polygon(c, (0.7, 0, 0), (0, 0, 0.7), False)
    y = c + np.c_[rng.uniform(-0.7, 0.7, (K, 1)), np.zeros((K, 1)), rng.uniform(-0.7, 0.7, (K, 1))]
    P = np.c_[rng.uniform(-2, 2, S), np.zeros(S), -5.0 + rng.uniform(-2, 2, S)]
    N = np.tile([0.0, 1.0, 0.0], (S, 1))
    feeds = _feeds(P, N, None, shin, c, verts, n_l, _table(1))
    nK = 50  # stored samples; the rest of the 64 is padding
    bits = rng.random((S, K)) < 0.5
    bits[0] = False  # no sample visible: R = 0 by both definitions
    bits[1, :nK] = True  # all visible
    words = np.zeros((S, 2), np.int64)
    for w in range(2):
        words[:, w] = (bits[:, 32 * w:32 * w + 32].astype(np.int64) << np.arange(32)).sum(1)
    halves = np.zeros((S, 4), np.float32)
    halves[:, 0::2], halves[:, 1::2] = words & 0xFFFF, words >> 16
    mask = (np.arange(K) < nK).astype(np.float32)
    feeds.update(pair_subsample=np.arange(S, dtype=np.int32), pair_light=np.zeros(S, np.int32), pair_vis=halves,
                 sample_pos=y[None].astype(np.float32), sample_mask=mask[None], ratio_index=np.arange(S, dtype=np.int32)[:, None])
    ratio = session.run(["ratio"], feeds)[0][:, 0]
    r, r0, rho, weight = 0.5, 0.04, 1.0, 0.37  # _feeds' material (rho = 1, L_e = 1), a weight A/N
    want_mc = np.zeros(S)
    x = P.astype(np.float32).astype(np.float64)
    y32 = y.astype(np.float32).astype(np.float64)
    for i in range(S):
        d = y32[:nK] - x[i]
        dist = np.linalg.norm(d, axis=1)
        wi = d / dist[:, None]
        wo = -x[i] / np.linalg.norm(x[i])
        cos_l = -(wi @ n_l)
        chi = (wi @ N[i] > 0) & (cos_l > 0)
        ws = np.where(chi, ltc.specular_lobe(wi, N[i], wo, shin) * cos_l / dist ** 2, 0.0)
        wd = np.where(chi, (wi @ N[i]) * cos_l / dist ** 2, 0.0)
        v = bits[i, :nK]
        frac = v.mean()
        rs = (ws * v).sum() / ws.sum() if ws.sum() > 0 else frac
        rd = (wd * v).sum() / wd.sum() if wd.sum() > 0 else frac
        np.testing.assert_allclose(ratio[i], [rs, rd], atol=RATIO_ABS, err_msg=f"pair {i}")
        # estimator 1: shading.md §11's sum over the same samples, (A/N) L_e sum chi V f cos_i cos_l / d^2
        h = wi + wo
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        F = r0 + (1 - r0) * (1 - np.sum(h * wi, 1)) ** 5
        fcos = r * F * ltc.specular_lobe(wi, N[i], wo, shin) + rho / math.pi * (1 - r * F) * (wi @ N[i])
        want_mc[i] = weight * np.sum(np.where(chi & v, fcos * cos_l / dist ** 2, 0.0))
    assert (ratio[0] == 0).all() and (ratio[1] == 1).all()
    feeds.update(estimator=np.ones(1, np.float32), mc_weight=np.array([weight], np.float32))
    L_mc = session.run(["L_o"], feeds)[0]
    np.testing.assert_allclose(L_mc[:, 0], want_mc, rtol=1e-5, atol=1e-7 * want_mc.max())


def test_lit_and_occluded_rows(session) -> None:
    """ratio_index Q selects R = 1 (lit page), Q + 1 selects R = 0 (occluded): L_o is the
    unshadowed analytic value, or 0."""
    c = np.array([0.0, 2.0, -5.0])
    verts, n_l = _polygon(c, (0.7, 0, 0), (0, 0, 0.7), False)
    P = np.array([[0.1, 0.0, -5.2], [0.1, 0.0, -5.2]])
    feeds = _feeds(P, np.tile([0.0, 1.0, 0.0], (2, 1)), None, 30.0, c, verts, n_l, _table(2))
    feeds["ratio_index"] = np.array([[0], [1]], np.int32)  # Q = 0: row 0 lit, row 1 occluded
    L, integ, ratio = session.run(["L_o", "integrals", "ratio"], feeds)
    assert (ratio[0] == 1).all() and (ratio[1] == 0).all()
    assert (L[0] > 0).all() and (L[1] == 0).all()
    x1, x5, ib1, ib3 = integ[0, 0].astype(np.float64)
    r, r0 = 0.5, 0.04
    want = r * (r0 * x1 + (1 - r0) * x5) + ((1 - r) * ib1 + r * (1 - r0) * ib3) / math.pi  # rho = 1, L_e = 1
    np.testing.assert_allclose(L[0], want, rtol=1e-6)


# ------------------------------------------------------------------------------------ host parts
def test_mip_pyramid_by_hand() -> None:
    """A 3 x 2 map: level 1 is 2 x 1, level 2 is 1 x 1, means with wrap (analytic design)."""
    t = np.zeros((2, 3, 3))
    t[..., 2] = 1.0
    t[0, 0] = [0.6, 0.0, 0.8]
    t[1, 2] = [0.0, -0.6, 0.8]
    lv = mip_pyramid(t)
    assert [a.shape for a in lv] == [(2, 3, 3), (1, 2, 3), (1, 1, 3)]
    # level 1 texel (0, 0): level-0 texels (0,0), (1,0), (0,1), (1,1); texel (1, 0): (2,0), (3 mod 3 = 0, 0), (2,1), (0,1)
    np.testing.assert_allclose(lv[1][0, 0], (t[0, 0] + t[0, 1] + t[1, 0] + t[1, 1]) / 4)
    np.testing.assert_allclose(lv[1][0, 1], (t[0, 2] + t[0, 0] + t[1, 2] + t[1, 0]) / 4)
    np.testing.assert_allclose(lv[2][0, 0], (lv[1][0, 0] + lv[1][0, 1] + lv[1][0, 0] + lv[1][0, 1]) / 4)


def test_mip_pyramid_matches_the_torch_renderer() -> None:
    import torch

    from relight.render.prefilter import mip_pyramid as torch_pyramid

    from relight.synthetic import make_tile_normal_map

    t = (make_tile_normal_map(size=37).astype(np.float64) - 32768.0) / 32767.0  # a 37 x 37 map: odd sizes wrap
    t = (t / np.linalg.norm(t, axis=-1, keepdims=True)).astype(np.float32)
    ours = mip_pyramid(t)
    theirs = torch_pyramid(torch.tensor(t))
    assert len(ours) == theirs.top + 1
    for li, lv in enumerate(ours):
        np.testing.assert_allclose(lv, theirs.level(li).numpy(), rtol=0, atol=1e-15)


def test_shading_cells_by_hand_and_against_torch() -> None:
    from relight.render.prefilter import shading_cells as torch_cells

    # one pixel of S = 4, k = 2 (c = 2): surface 1 left half, surface 2 right half, one hole
    surf = np.array([[1, 1, 2, 2], [1, 1, 2, 2], [1, 1, 2, 2], [1, 1, 2, 0]])
    cov = surf != 0
    cov[0, 0] = False
    reps, counts = shading_cells(cov, surf, 4, 2)
    # cells (row-major): TL: surface 1 from (0,1) [3 covered]; TR: surface 2 (0,2) [4]; BL: 1 (2,0) [4]; BR: 2 (2,2) [3]
    assert reps.tolist() == [1, 2, 8, 10] and counts.tolist() == [3, 4, 4, 3]
    rng = np.random.default_rng(0)
    S, k, W, H = 4, 2, 5, 3
    surf = rng.integers(0, 3, (H * S, W * S))
    cov = surf != 0
    reps, counts = shading_cells(cov, surf, S, k)
    for sid in (1, 2):
        subs = np.flatnonzero(cov & (surf == sid))
        r, cnt = torch_cells(subs, W, S, k)
        mine = np.isin(reps, subs)
        assert reps[mine].tolist() == subs[r].tolist() and counts[mine].tolist() == cnt.tolist()


def test_pair_visibility_classes() -> None:
    full = 0xFFFFFFFF
    # light 0: 40 samples (2 words, 8 bits in the last), light 1: 20 samples (1 word)
    words = np.array([[full, 0xFF, (1 << 20) - 1], [0, 0, 0], [full, 0x0F, 5], [full, 0xFF, 0]], np.int64)
    cls, pairs, halves = pair_visibility(words, [0, 2], [2, 1], [40, 20])
    assert cls.tolist() == [[1, 1], [0, 0], [2, 2], [1, 0]]
    assert pairs.tolist() == [[2, 0], [2, 1]]
    assert halves.tolist() == [[0xFFFF, 0xFFFF, 0x0F, 0], [5, 0, 0, 0]]
    assert VIS_BITS == 16


# ----------------------------------------------------------------------------- whole renders
def _room(tmp_path: Path, **kw) -> Path:
    p = tmp_path / "b"
    relight.write_bundle(p, make_room(width=24, height=32, page_size=8, **kw))
    return p


@pytest.mark.parametrize("kw", [dict(ss_geometry=1, ss_uv=2, rect_light=True), dict(ss_geometry=2, ss_uv=2, curved=True)])
def test_diffuse_light_matches_the_monte_carlo_graph(tmp_path: Path, kw: dict) -> None:
    """With r = 0 the analytic estimator is the exact Lambert integral (rect and disc polygons,
    clipped), shadowed by the ratio; the Monte Carlo graph estimates the same with 512 samples."""
    p = _room(tmp_path, samples=512, **kw)
    m = relight.open_bundle(p).manifest
    look = {"relightLook": "1.0", "surfaces": {s.name: {"reflectivity": 0.0} for s in m.surfaces}}
    mc = OnnxRenderer(p).render(look)
    an = OnnxRenderer(p, estimator="analytic").render(look)
    assert mc.mean() > 0.05
    assert np.abs(an - mc).mean() / mc.mean() <= DIFFUSE_VS_MC


#: ONNX (float32) against the torch analytic renderer (float32, its own summation order, float64
#: pyramids and UV transform): both evaluate the same definition. Measured max 1.7e-5 of the peak
#: (shading rate 1 without prefiltering: the float32 UV transform moves a shininess-800 highlight's
#: texel lookup), 2e-7 to 5e-6 otherwise; 1e-4 leaves 6x margin.
TORCH_PARITY_OF_PEAK = 1e-4


@pytest.mark.parametrize("opts", [dict(), dict(prefilter=True), dict(shading_rate=1), dict(prefilter=True, shading_rate=1)],
                         ids=["plain", "prefilter", "rate1", "prefilter-rate1"])
def test_parity_with_the_torch_analytic_renderer(tmp_path: Path, opts: dict) -> None:
    from relight.render import Renderer

    p = _room(tmp_path, samples=40, ss_geometry=1, ss_uv=2, rect_light=True)
    look = {"relightLook": "1.0", "surfaces": {"BackWall": {"baseColor": [0.2, 0.4, 0.8], "shininess": 800.0,
                                                            "uvTransform": {"scale": [2, 1.5], "rotationDeg": 30}},
                                               "Floor": {"energyCompensation": True, "reflectivity": 0.8}}}
    for mode in ("direct", "delta"):
        a = np.asarray(Renderer(p, device="cpu", estimator="analytic", **opts).render(look, mode))
        b = OnnxRenderer(p, estimator="analytic", **opts).render(look, mode)
        peak = float(np.abs(a).max())
        assert np.abs(a - b).max() <= TORCH_PARITY_OF_PEAK * peak, (mode, float(np.abs(a - b).max()), peak)
    r = OnnxRenderer(p, estimator="analytic", **opts)
    plain = r.render({**look, "surfaces": {**look["surfaces"], "Floor": {"reflectivity": 0.8}}}, "direct")
    assert np.abs(plain - r.render(look, "direct")).max() > 1e-4 * peak, "energy compensation changes the floor"


@pytest.mark.parametrize("opts", [dict(shading_rate=1), dict(prefilter=True), dict(prefilter=True, shading_rate=1)],
                         ids=["rate1", "prefilter", "prefilter-rate1"])
def test_monte_carlo_requests_match_the_torch_renderer(tmp_path: Path, opts: dict) -> None:
    """estimator "mc" with a shading rate (the Monte Carlo graph, representatives weighted by the
    host) and with prefiltering (the analytic graph's Monte Carlo sums and prefiltered lookup)."""
    from relight.render import Renderer

    p = _room(tmp_path, samples=40, ss_geometry=2, ss_uv=2, curved=True)
    look = {"relightLook": "1.0", "surfaces": {"BackWall": {"shininess": 800.0, "uvTransform": {"scale": [3, 2]}},
                                               "Floor": {"energyCompensation": True, "reflectivity": 0.8}}}
    a = np.asarray(Renderer(p, device="cpu", **opts).render(look))
    b = OnnxRenderer(p, **opts).render(look)
    full = OnnxRenderer(p).render(look)
    assert np.abs(a - b).max() <= TORCH_PARITY_OF_PEAK * float(np.abs(a).max())
    assert np.abs(b - full).max() > 1e-3 * float(np.abs(a).max()), "the request changes the image"


def test_delta_with_the_base_look_is_the_beauty(tmp_path: Path) -> None:
    p = _room(tmp_path, samples=16, ss_geometry=1, ss_uv=2)
    r = OnnxRenderer(p, estimator="analytic", prefilter=True, shading_rate=1)
    np.testing.assert_array_equal(r.render(r.base_look(), "delta"), r.bundle.beauty())


def test_extremes_stay_finite(tmp_path: Path) -> None:
    d = minimal_bundle_data()
    d.lights[0].transform[2, 3] = 1e-4  # the light almost touches the plane z = 0
    relight.write_bundle(tmp_path / "b", d)
    for opts in (dict(), dict(prefilter=True, shading_rate=1)):
        r = OnnxRenderer(tmp_path / "b", estimator="analytic", **opts)
        for shin in (0.0, 1e5):
            img = r.render({"relightLook": "1.0", "surfaces": {"Left": {"shininess": shin, "reflectivity": 1.0}}})
            assert np.isfinite(img).all() and img.min() >= 0 and img.max() > 0


def test_request_errors(tmp_path: Path) -> None:
    relight.write_bundle(tmp_path / "b", minimal_bundle_data())
    for kw, word in ((dict(estimator="exact"), "estimator"), (dict(estimator="analytic", shading_rate=3), "shading_rate"),
                     (dict(estimator="analytic", shading_rate=0), "shading_rate")):
        with pytest.raises(ValueError, match=word) as e:
            OnnxRenderer(tmp_path / "b", **kw)
        assert isinstance(e.value, InvalidRequest) == (word == "shading_rate")


def test_render_and_export_cli(tmp_path: Path) -> None:
    relight.write_bundle(tmp_path / "b", minimal_bundle_data())
    r = subprocess.run([sys.executable, "-m", "relight.cli", "render", str(tmp_path / "b"), "-o", str(tmp_path / "x.exr"),
                        "--backend", "onnx", "--estimator", "analytic", "--shading-rate", "3"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("relight render: --shading-rate 3"), r.stderr  # S = 2
    assert not (tmp_path / "x.exr").exists()
    out = tmp_path / "a.exr"
    r = subprocess.run([sys.executable, "-m", "relight.cli", "render", str(tmp_path / "b"), "-o", str(out), "--backend",
                        "onnx", "--estimator", "analytic", "--prefilter", "--shading-rate", "1"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    from relight_conformance.runner import read_rgb_exr

    img = read_rgb_exr(out)
    want = OnnxRenderer(tmp_path / "b", estimator="analytic", prefilter=True, shading_rate=1).render(None)
    np.testing.assert_array_equal(img, want)
    g = tmp_path / "analytic.onnx"
    r = subprocess.run([sys.executable, "-m", "relight.cli", "export-onnx", "--estimator", "analytic", "-o", str(g)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    model = onnx.load(str(g))
    assert {p.key: p.value for p in model.metadata_props}["relight:estimator"] == "analytic"
    np.testing.assert_array_equal(OnnxRenderer(tmp_path / "b", estimator="analytic", model=g).render(None),
                                  OnnxRenderer(tmp_path / "b", estimator="analytic").render(None))


def test_skipped_clips_change_nothing(session) -> None:
    """Each clip runs in an If only when some segment of the call starts below its plane; where no
    segment does, running it would change nothing but append an empty chord (a zero term in the
    sums). Rows shaded alone (clips skipped) and beside a row that needs the clips (clips run) must
    agree to float32 summation order (1e-6)."""
    c = np.array([0.0, 2.0, -5.0])
    verts, n_l = _polygon(c, (0.5, 0, 0), (0, 0, 0.5), False)
    P = np.array([[0.1, 0.0, -5.2], [-0.3, 0.0, -4.6], [0.2, 0.0, -5.1]])
    N = np.tile([0.0, 1.0, 0.0], (3, 1))
    feeds = _feeds(P[:2], N[:2], None, 50.0, c, verts, n_l, _table(4))
    alone = session.run(["integrals"], feeds)[0]
    N[2] = [0.9, 0.1, 0.0]  # a normal that puts the light half below its horizon
    N[2] /= np.linalg.norm(N[2])
    both = session.run(["integrals"], _feeds(P, N, None, 50.0, c, verts, n_l, _table(4)))[0]
    assert both[2, 0, 2] > 0 and both[2, 0, 2] < 0.9 * both[0, 0, 2], "row 2 is clipped"
    np.testing.assert_allclose(both[:2], alone, rtol=1e-6, atol=0)
