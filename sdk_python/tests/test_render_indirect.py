"""Indirect re-shading of delta mode (spec/indirect.md) in the torch renderer and the ONNX runtime:
bit-exact identity at the base look, agreement with the float64 oracle's Dind and with the numpy
evaluation (relight.reshading.dind), the switches (indirect=False, --no-indirect) and kappa := 1 for
a black base albedo."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import relight
from relight.render import Renderer
from relight.reshading import IndirectImages, coverage_fractions, dind, reshading_albedo
from relight import synthetic
from relight.synthetic import make_room

#: Terms of the test bundle: constant, first order on Floor (1) and BackWall (2), second order on
#: Floor, the Floor x BackWall cross term and a third-order mixed term.
TERMS = [{}, {1: 1}, {2: 1}, {1: 2}, {1: 1, 2: 1}, {1: 2, 2: 1}]
#: A Look changing colour and reflectivity / R0 on the two surfaces the terms name, and one more.
LOOK = {"relightLook": "1.0", "surfaces": {
    "Floor": {"baseColor": [0.2, 0.3, 0.9], "reflectivity": 0.2},
    "BackWall": {"baseColor": [0.9, 0.6, 0.1], "r0": 0.3},
    "RightWall": {"baseColor": [0.1, 0.8, 0.2]}}}
#: torch / numpy float32 Dind against the float64 oracle, relative to the pixel's scale
#: M = c/pi (|rt'| sum_t w'_t E_t + |rt| sum_t E_t) (the magnitude the two brackets cancel from):
#: each bracket is <= T + 2 = 8 float32 roundings (2^-24 = 6e-8 each) of terms bounded by M, and
#: w', rt' are rounded once from float64: |error| <= ~10 * 6e-8 M = 6e-7 M; 1e-5 leaves 16x margin
#: and still fails a wrong weight (a kappa off by 1e-3 moves a pixel by ~1e-3 M).
DIND_REL = 1e-5
#: The delta images against the oracle: the direct bracket's budget of test_render_modes (2e-4 of
#: max(|D(look)|, |D(base)|), derived there) plus DIND_REL of the Dind scale, plus a floor of the
#: float32 rounding of beauty + change (2^-24 * ~8 = 5e-7).
DELTA_REL = 2e-4
DELTA_ABS = 1e-6


def _room(storage: str = "half", terms=TERMS, black_floor: bool = False):
    d = make_room(width=12, height=16, ss_geometry=1, ss_uv=2, samples=8, page_size=4, rect_light=True)
    if black_floor:
        d.base_look["surfaces"]["Floor"]["baseColor"] = [0.0, 0.0, 0.0]
    d.indirect = synthetic.make_indirect(d, terms, storage)
    return d


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    return relight.write_bundle(tmp_path_factory.mktemp("indirect") / "room", _room())


def _numpy_dind(bundle_path: Path, look) -> tuple[np.ndarray, np.ndarray]:
    """relight.reshading.dind and the per-pixel scale M of DIND_REL."""
    b = relight.open_bundle(bundle_path)
    r = Renderer(b, indirect=False)
    rl, base = r.resolve(look), r.base_look()
    m = b.manifest
    g, u = b.geometry(), b.uv()
    ind = b.indirect()
    cov = coverage_fractions(g.surface_id, u.surface_id, ~g.P.any(axis=-1), m.width, m.height, m.ss_geometry,
                             m.ss_uv, sorted(ind.E))
    ids = {s.name: s.surface_id for s in m.surfaces}
    got = dind(IndirectImages(ind.terms, ind.E, cov), rl, base, ids)
    from relight.reshading import surface_factors

    rt_l, rt_b, w = surface_factors(ind.terms, rl, base, ids)
    scale = np.zeros_like(got, dtype=np.float64)
    for sid, E in ind.E.items():
        E64 = E.astype(np.float64)
        scale += cov[sid][..., None] / math.pi * (np.abs(rt_l[sid]) * np.einsum("tc,thwc->hwc", w, E64)
                                                   + np.abs(rt_b[sid]) * E64.sum(0))
    return got, scale


def _oracle_dind(bundle_path: Path, look: dict, look_dir: Path) -> np.ndarray:
    oracle = pytest.importorskip("relight_conformance.oracle")
    import json

    p = look_dir / "look.json"
    p.write_text(json.dumps(look))
    b = relight.open_bundle(bundle_path)
    inp = oracle.load_inputs(b)
    return oracle.indirect_image(b, inp, oracle.load_look_file(str(p), b.manifest), oracle.base_look(b))


def test_base_look_is_the_beauty_bit_for_bit(room: Path) -> None:
    """At the base look kappa = 1 exactly, both brackets are the same computation: Dind = 0 and the
    image is the beauty exactly (bound 0), also after another look and with the look as a document."""
    r = Renderer(room)
    beauty = r.bundle.beauty()
    np.testing.assert_array_equal(r.render(None, "delta"), beauty)
    assert r.stats.indirect
    assert not np.array_equal(r.render(LOOK, "delta"), beauty)
    np.testing.assert_array_equal(r.render(dict(r.bundle.base_look), "delta", base_dir=room), beauty)
    assert (r.indirect.dind(r.base_look(), r.base_look()) == 0).all()


def test_onnx_base_look_is_the_beauty_bit_for_bit(room: Path) -> None:
    pytest.importorskip("onnxruntime")
    from relight.onnx.runtime import OnnxRenderer

    ro = OnnxRenderer(room)
    assert ro.indirect is not None
    np.testing.assert_array_equal(ro.render(None, "delta"), ro.bundle.beauty())
    assert not np.array_equal(ro.render(LOOK, "delta"), ro.bundle.beauty())


def test_torch_and_numpy_dind_agree_with_the_oracle(room: Path, tmp_path: Path) -> None:
    r = Renderer(room)
    torch_dind = r.indirect.dind(r.resolve(LOOK), r.base_look()).reshape(r.manifest.height, r.manifest.width, 3)
    np_dind, scale = _numpy_dind(room, LOOK)
    ref = _oracle_dind(room, LOOK, tmp_path)
    assert np.abs(ref).max() > 0.05, "the look changes the indirect light visibly"
    for got in (torch_dind.numpy(), np_dind):
        err = np.abs(got.astype(np.float64) - ref)
        assert (err <= DIND_REL * scale + 1e-12).all(), (err / (scale + 1e-30)).max()


def test_delta_adds_dind_and_indirect_false_does_not(room: Path, tmp_path: Path) -> None:
    r = Renderer(room)
    with_ind = r.render(LOOK, "delta")
    without = r.render(LOOK, "delta", indirect=False)
    assert not r.stats.indirect
    np.testing.assert_array_equal(without, Renderer(room, indirect=False).render(LOOK, "delta"))
    ref = _oracle_dind(room, LOOK, tmp_path)
    np_dind, scale = _numpy_dind(room, LOOK)
    direct_scale = np.maximum(np.abs(r.render(LOOK, "direct")), np.abs(r.render(None, "direct")))
    tol = DELTA_ABS + DELTA_REL * direct_scale + DIND_REL * scale
    assert (np.abs((with_ind - without) - ref) <= tol).all()


def test_onnx_delta_matches_torch(room: Path) -> None:
    """Both runtimes: the same direct bracket (float32, checked elsewhere) and Dind evaluated by
    different code (torch per surface on its pixels, numpy per surface on the image)."""
    pytest.importorskip("onnxruntime")
    from relight.onnx.runtime import OnnxRenderer

    ro = OnnxRenderer(room)
    r = Renderer(room)
    a, b = ro.render(LOOK, "delta"), r.render(LOOK, "delta")
    _, scale = _numpy_dind(room, LOOK)
    direct_scale = np.maximum(np.abs(r.render(LOOK, "direct")), np.abs(r.render(None, "direct")))
    assert (np.abs(a - b) <= 2 * (DELTA_ABS + DELTA_REL * direct_scale + DIND_REL * scale)).all()
    off = ro.render(LOOK, "delta", indirect=False)
    assert not np.array_equal(off, a)
    np.testing.assert_array_equal(OnnxRenderer(room, indirect=False).render(LOOK, "delta"), off)


def test_black_base_albedo_uses_kappa_one(tmp_path: Path) -> None:
    """kappa := 1 where the base albedo is 0: the terms through the black Floor keep weight 1 and
    its own bracket is rt' sum_t w'_t E_t (nothing to subtract)."""
    b = relight.write_bundle(tmp_path / "black", _room(black_floor=True))
    look = {"relightLook": "1.0", "surfaces": {"Floor": {"baseColor": [0.5, 0.4, 0.3]}}}
    r = Renderer(b)
    got = r.indirect.dind(r.resolve(look), r.base_look()).numpy()
    assert np.isfinite(got).all()
    ind = relight.open_bundle(b).indirect()
    m = r.manifest
    g, u = r.bundle.geometry(), r.bundle.uv()
    c = coverage_fractions(g.surface_id, u.surface_id, ~g.P.any(axis=-1), m.width, m.height, m.ss_geometry,
                           m.ss_uv, [1])[1]
    fl = r.resolve(look).surfaces["Floor"].material
    fb = r.base_look().surfaces["Floor"].material
    a_new = reshading_albedo(fl.base_color, fl.reflectivity, fl.r0)
    a_old = reshading_albedo(fb.base_color, fb.reflectivity, fb.r0)  # r Fbar: the black floor's specular part
    expect = (c.reshape(-1)[:, None] / math.pi * (a_new - a_old)
              * ind.E[1].astype(np.float64).sum(0).reshape(-1, 3))  # every w' is 1: only the Floor changed
    assert np.abs(got - expect).max() <= DIND_REL * np.abs(expect).max()
    np.testing.assert_array_equal(r.render(None, "delta"), r.bundle.beauty())


def test_float_channels_are_read_as_stored(tmp_path: Path) -> None:
    """HALF and FLOAT storage: the runtime uses the stored values (half rounding differs)."""
    half = relight.write_bundle(tmp_path / "half", _room("half"))
    flt = relight.write_bundle(tmp_path / "float", _room("float"))
    eh, ef = relight.open_bundle(half).indirect().E[1], relight.open_bundle(flt).indirect().E[1]
    assert not np.array_equal(eh, ef)
    np.testing.assert_array_equal(ef, _room("float").indirect.E[1])
    for b in (half, flt):
        r = Renderer(b)
        np.testing.assert_array_equal(r.render(None, "delta"), r.bundle.beauty())
        got = r.indirect.dind(r.resolve(LOOK), r.base_look()).numpy().reshape(r.manifest.height, r.manifest.width, 3)
        np_dind, scale = _numpy_dind(b, LOOK)
        assert (np.abs(got - np_dind) <= DIND_REL * scale + 1e-12).all()


def test_indirect_true_needs_the_feature(tmp_path: Path) -> None:
    d = make_room(width=8, height=8, samples=4, page_size=4)
    b = relight.write_bundle(tmp_path / "plain", d)
    with pytest.raises(ValueError, match="composite:indirect"):
        Renderer(b, indirect=True)
    with pytest.raises(ValueError, match="no indirect data"):
        Renderer(b).render(None, "delta", indirect=True)


def test_cli_no_indirect(room: Path, tmp_path: Path) -> None:
    import json

    from relight.cli import main
    from relight.exrio import parse_header, read_channels

    def read_rgb_exr(path: Path) -> np.ndarray:
        data = path.read_bytes()
        ch = read_channels(data, parse_header(data))
        return np.stack([ch[c] for c in "RGB"], axis=-1).astype(np.float32)

    look = tmp_path / "look.json"
    look.write_text(json.dumps(LOOK))
    on, off = tmp_path / "on.exr", tmp_path / "off.exr"
    assert main(["render", str(room), "--look", str(look), "--mode", "delta", "-o", str(on), "-q"]) == 0
    assert main(["render", str(room), "--look", str(look), "--mode", "delta", "--no-indirect", "-o", str(off),
                 "-q"]) == 0
    r = Renderer(room)
    np.testing.assert_array_equal(read_rgb_exr(on), r.render(LOOK, "delta"))
    np.testing.assert_array_equal(read_rgb_exr(off), r.render(LOOK, "delta", indirect=False))
    pytest.importorskip("onnxruntime")
    from relight.onnx.runtime import OnnxRenderer

    ro = OnnxRenderer(room)
    for flag, want in (([], ro.render(LOOK, "delta")), (["--no-indirect"], ro.render(LOOK, "delta", indirect=False))):
        out = tmp_path / f"onnx{len(flag)}.exr"
        assert main(["render", str(room), "--backend", "onnx", "--look", str(look), "--mode", "delta", *flag,
                     "-o", str(out), "-q"]) == 0
        np.testing.assert_array_equal(read_rgb_exr(out), want)
