"""The ONNX shading graph and its onnxruntime runtime (spec/onnx.md)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

import relight
from relight.onnx.graph import GRAPH_FEATURES, OPSET, albedo_inputs, build_graph, interface_markdown
from relight.onnx.runtime import OnnxRenderer
from relight.synthetic import make_room

from minimal import minimal_bundle_data

ROOT = Path(__file__).resolve().parents[2]
#: The synthetic room's beauty is computed by an independent float64 numpy implementation of the
#: spec (relight.synthetic). Float32 evaluation of the same sums differs from it by ~1e-6 relative
#: (measured 3.9e-6 on the 24x32 room); 1e-4 leaves 25x margin and still catches any modelling
#: difference (a missing cosine or a wrong Fresnel changes pixels by > 1e-2).
PARITY_REL = 1e-4
#: ... and an absolute floor for dark pixels, where relative error is meaningless: 1e-5 of the
#: brightest direct pixel (~2) is 2e-5.
PARITY_ABS = 2e-5


@pytest.fixture(scope="module")
def model() -> onnx.ModelProto:
    return build_graph()


def test_graph_passes_checker_and_shape_inference(model: onnx.ModelProto) -> None:
    onnx.checker.check_model(model, full_check=True)
    inferred = onnx.shape_inference.infer_shapes(model, check_type=True, strict_mode=True)
    assert inferred.opset_import[0].version == OPSET >= 18
    props = {p.key: p.value for p in model.metadata_props}
    assert props["relight:specVersion"] == relight.SPEC_VERSION
    assert set(props["relight:features"].split(",")) == set(GRAPH_FEATURES) == set(relight.FEATURES)
    ops = {n.op_type for n in model.graph.node}
    assert not ops & {"BitShift", "BitwiseAnd", "BitwiseOr"}, "WebGPU backends lack these"
    assert len(model.graph.initializer) > 0 and all(i.dims == [] or np.prod(i.dims) <= 32 for i in model.graph.initializer), \
        "only small constants may be baked in, never bundle data"


def test_spec_documents_the_current_interface(model: onnx.ModelProto) -> None:
    text = (ROOT / "spec" / "onnx.md").read_text()
    block = text.split("<!-- interface:begin", 1)[1].split("-->", 1)[1].split("<!-- interface:end -->", 1)[0]
    assert block.strip() == interface_markdown(model).strip()


def test_dynamic_axes(model: onnx.ModelProto) -> None:
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    for S, W, M, X in ((1, 1, 1, 1), (7, 3, 4, 20)):
        K = 32 * W
        feeds = {
            "P": (rng.normal(size=(S, 3)) - [0, 0, 5]).astype(np.float32),
            "N": np.tile([0, 0, 1], (S, 1)).astype(np.float32),
            "T": np.tile([1, 0, 0], (S, 1)).astype(np.float32),
            "UV": rng.random((S, 2)).astype(np.float32),
            "material": rng.integers(0, M, S).astype(np.int64),
            "vis_words": rng.integers(0, 2**32, (S, W)).astype(np.int64),
            "sample_pos": (rng.normal(size=(K, 3)) * 0.1 + [0.0, 0.0, 2.0]).astype(np.float32),
            "sample_normal": np.tile([0, 0, -1], (K, 1)).astype(np.float32),
            "sample_weight": rng.random((K, 3)).astype(np.float32),
            "mat_base_color": rng.random((M, 3)).astype(np.float32),
            "mat_params": np.tile([0.5, 0.04, 50.0, 1.0], (M, 1)).astype(np.float32),
            "mat_uv": np.tile([1, 1, 1, 0, 0, 0], (M, 1)).astype(np.float32),
            "mat_map": np.tile([0, X, 1], (M, 1)).astype(np.int64),
            "texels": np.tile([0, 0, 1], (X, 1)).astype(np.float32),
            "mat_energy": rng.integers(0, 2, M).astype(np.float32),
            **albedo_inputs(),
        }
        out = sess.run(["L_o"], feeds)[0]
        assert out.shape == (S, 3) and np.isfinite(out).all()


@pytest.mark.parametrize("kw", [
    dict(ss_geometry=1, ss_uv=2, rect_light=True),
    dict(ss_geometry=2, ss_uv=2, curved=True),
])
def test_matches_the_independent_synthetic_shading(kw: dict, tmp_path: Path) -> None:
    """relight.synthetic shades its beauty with its own float64 code: direct + 0.03 rho ambient
    on re-shadable subsamples. On fully covered pixels, beauty - ambient must equal our direct."""
    d = make_room(width=24, height=32, samples=40, page_size=8, **kw)
    # Float normals and tangents: the synthetic beauty was shaded from the unrounded float64 frame,
    # and half rounding (5e-4) visibly moves shininess-300 highlights on the curved wall.
    d.precision.update(normal="float", tangent="float")
    relight.write_bundle(tmp_path / "b", d)
    r = OnnxRenderer(tmp_path / "b")
    img = r.render(None, "direct")
    m = r.bundle.manifest
    S = r.rate
    cov_sub = np.zeros(r.shape[0] * r.shape[1], bool)
    cov_sub[r.flat_index] = True
    cov = cov_sub.reshape(m.height, S, m.width, S).all(axis=(1, 3))
    # Ambient per shading subsample (a covered pixel may straddle two surfaces), then resolved.
    rows, cols = np.meshgrid(np.arange(m.height * S), np.arange(m.width * S), indexing="ij")
    ids = r.bundle.geometry().surface_id[rows * m.ss_geometry // S, cols * m.ss_geometry // S]
    amb_sub = np.zeros(ids.shape + (3,))
    for s in m.surfaces:
        amb_sub[ids == s.surface_id] = 0.03 * np.array(s.material.base_color)
    amb = amb_sub.reshape(m.height, S, m.width, S, 3).mean(axis=(1, 3))
    ref = r.bundle.beauty() - amb
    assert cov.sum() > 0.6 * cov.size
    err = np.abs(img - ref)[cov]
    tol = PARITY_ABS + PARITY_REL * np.abs(ref[cov])
    assert (err <= tol).all(), f"max abs err {err.max():.3e}"


def test_delta_with_base_look_returns_beauty_exactly(tmp_path: Path) -> None:
    relight.write_bundle(tmp_path / "b", make_room(width=16, height=20, samples=16, page_size=8))
    r = OnnxRenderer(tmp_path / "b")
    out = r.render(r.base_look(), "delta")
    np.testing.assert_array_equal(out, r.bundle.beauty())


def test_look_changes_and_errors(tmp_path: Path) -> None:
    relight.write_bundle(tmp_path / "b", minimal_bundle_data())
    r = OnnxRenderer(tmp_path / "b")
    base = r.render(None)
    red = r.render({"relightLook": "1.0", "surfaces": {"Right": {"baseColor": [1, 0, 0], "reflectivity": 0}}})
    left = slice(0, 4)
    np.testing.assert_array_equal(red[:, left], base[:, left])  # untouched surface: same pixels
    assert red[:, 5:, 1].max() == 0 and red[:, 5:, 0].max() > 0
    brighter = r.render({"relightLook": "1.0", "lights": {"Disc": {"intensityMultiplier": 2}}})
    np.testing.assert_allclose(brighter, 2 * base, rtol=1e-6, atol=1e-7)
    with pytest.raises(relight.RelightError) as e:
        r.render({"relightLook": "1.0", "surfaces": {"Ceiling": {}}})
    assert e.value.code == "RB-LOOK-002"
    with pytest.raises(relight.RelightError) as e:
        r.render({"relightLook": "1.0", "surfaces": {"Left": {"normalMap": str(tmp_path / "none.png")}}})
    assert e.value.code == "RB-LOOK-003"  # a look's own map, not a bundle file (look.md §8), as the torch renderer
    (tmp_path / "bad.png").write_bytes(b"\x89PNG not a png")
    with pytest.raises(relight.RelightError) as e:
        r.render({"relightLook": "1.0", "surfaces": {"Left": {"normalMap": str(tmp_path / "bad.png")}}})
    assert e.value.code == "RB-LOOK-003"
    with pytest.raises(ValueError):
        OnnxRenderer(tmp_path / "b", providers=["NoSuchExecutionProvider"])


def test_extremes_stay_finite(tmp_path: Path) -> None:
    d = minimal_bundle_data()
    d.lights[0].transform[2, 3] = 1e-4  # the light almost touches the plane z = 0
    relight.write_bundle(tmp_path / "b", d)
    r = OnnxRenderer(tmp_path / "b")
    for shin in (0.0, 1e5):
        img = r.render({"relightLook": "1.0", "surfaces": {"Left": {"shininess": shin, "reflectivity": 1.0}}})
        assert np.isfinite(img).all() and img.min() >= 0


def test_export_cli(tmp_path: Path) -> None:
    out = tmp_path / "shade.onnx"
    r = subprocess.run([sys.executable, "-m", "relight.cli", "export-onnx", "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    onnx.checker.check_model(onnx.load(str(out)), full_check=True)
    r2 = OnnxRenderer(_bundle(tmp_path), model=out)
    assert np.isfinite(r2.render(None)).all()


def _bundle(tmp_path: Path) -> Path:
    p = tmp_path / "mb"
    relight.write_bundle(p, minimal_bundle_data())
    return p


def test_delta_needs_the_feature(tmp_path: Path) -> None:
    relight.write_bundle(tmp_path / "b", minimal_bundle_data(with_beauty=False))
    r = OnnxRenderer(tmp_path / "b")
    with pytest.raises(relight.RelightError) as e:
        r.render(None, "delta")
    assert e.value.code == "RB-BTY-003"


#: Torch (float32, its own summation order) against the ONNX graph (float32): both round the same
#: float64 definition; measured max difference 3.7e-5 of a peak of 1.2-2.1 on the synthetic rooms
#: (relight bench-onnx). 1e-4 of the peak leaves ~3x margin.
TORCH_PARITY_OF_PEAK = 1e-4


@pytest.mark.parametrize("kw", [dict(ss_geometry=1, ss_uv=2, rect_light=True), dict(ss_geometry=2, ss_uv=2, curved=True)])
def test_parity_with_the_torch_renderer(kw: dict, tmp_path: Path) -> None:
    from relight.render import Renderer

    relight.write_bundle(tmp_path / "b", make_room(width=24, height=32, samples=40, page_size=8, **kw))
    look = {"relightLook": "1.0", "surfaces": {"BackWall": {"baseColor": [0.2, 0.4, 0.8], "shininess": 800.0,
                                                            "uvTransform": {"scale": [2, 1.5], "rotationDeg": 30}}}}
    for mode in ("direct", "delta"):
        a = np.asarray(Renderer(tmp_path / "b", device="cpu").render(look, mode))
        b = OnnxRenderer(tmp_path / "b").render(look, mode)
        peak = float(np.abs(a).max())
        assert np.abs(a - b).max() <= TORCH_PARITY_OF_PEAK * peak, (mode, float(np.abs(a - b).max()), peak)
