"""Energy compensation (spec/shading.md §10.2): the E1/E5 table against the oracle's quadrature of
the definition, the torch and ONNX lookups against the numpy one, and compensated renders of the
torch and ONNX runtimes against the float64 reference; the field through looks and manifests."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import relight
from relight.energy import albedo_terms, load_albedo_table, specular_albedo
from relight.render import Renderer
from relight.render.energy import AlbedoTensors, diffuse_keep
from relight.render.reference import reference_render
from relight.synthetic import make_room

from test_render_reference import _compare

#: shading.md §10.2: a runtime's E_spec must be within this of the integral.
EPS_E = 2e-3
#: float32 bilinear lookup (torch) against the float64 one: coordinates and weights rounded to
#: 2^-24 relative, node values to float32 (the table is stored as float32): ~1e-6; 1e-5 margin.
LOOKUP_F32_TOL = 1e-5


def test_table_within_the_spec_tolerance_of_the_definition() -> None:
    """The packaged table against the oracle's fp64 quadrature (an independent implementation of
    the integral, conformance/relight_conformance/oracle.py) at points off the grid, grazing
    included; and the error the json states is the one measured."""
    from relight_conformance.oracle import specular_albedo_terms

    t = load_albedo_table()
    stated = t.meta["interpolationError"]["maxAbs"]
    assert stated < EPS_E
    rng = np.random.default_rng(7)
    worst = 0.0
    for k in range(60):
        s = float(math.expm1(rng.uniform(0.0, math.log1p(1e6))))
        mu = float(rng.uniform(1e-4, 1.0) ** (2 if k % 2 else 1))
        e1, e5 = specular_albedo_terms(s, mu)
        g1, g5 = albedo_terms(s, mu)
        worst = max(worst, abs(float(g1) - e1), abs(float(g5) - e5))
    assert worst <= stated * 1.0001 + 1e-9
    assert specular_albedo(200.0, 0.0, 0.04) == 0.0 and specular_albedo(200.0, -0.5, 0.04) == 0.0


def test_torch_lookup_matches_numpy() -> None:
    rng = np.random.default_rng(3)
    s = np.exp(rng.uniform(0, math.log(1e6), 500)) - 1
    mu = rng.uniform(-0.1, 1.0, 500) ** 1
    e1, e5 = albedo_terms(s, mu)
    tab = AlbedoTensors.from_table(None, torch.device("cpu"))
    keep = diffuse_keep(tab, torch.tensor(s, dtype=torch.float32)[:, None],
                        torch.tensor(mu, dtype=torch.float32)[:, None]).numpy()
    np.testing.assert_allclose(keep[:, 0], np.maximum(0, 1 - e1), atol=LOOKUP_F32_TOL)
    np.testing.assert_allclose(keep[:, 1], np.maximum(0, 1 - e5), atol=LOOKUP_F32_TOL)
    assert (keep[mu <= 0] == 1).all()


def _room(ss_geometry: int = 1, ss_uv: int = 1):
    return make_room(24, 32, ss_geometry=ss_geometry, ss_uv=ss_uv, samples=24, page_size=8, curved=True)


def _look(data, on: bool = True, **extra) -> dict:
    return {"relightLook": "1.0", "surfaces": {s.name: {"energyCompensation": on, **extra} for s in data.surfaces}}


@pytest.mark.parametrize("ss", [(1, 1), (1, 2), (2, 1)])
def test_torch_compensated_matches_reference(ss) -> None:
    """Compensated looks on the curved room (every n.w_o down to grazing at the silhouettes) in the
    plain and the shared-geometry (ssUV > ssGeometry) paths, against the float64 reference with
    the same table; and the compensation really changes the image (it is not a no-op)."""
    data = _room(*ss)
    r = Renderer(data, "cpu", compile=False, share_geometry=True)
    look = _look(data, reflectivity=0.8)
    img = r.render(look)
    ref = reference_render(data, r.resolve(look))
    _compare(img, ref)
    plain = r.render(_look(data, on=False, reflectivity=0.8))
    assert np.abs(plain - img).max() > 1e-2 * np.abs(plain).max()


def test_compensation_without_a_dielectric_is_the_1_0_image() -> None:
    """r = 0: both diffuse weights are 1, and the compensated combination adds 0 * K: bit-identical."""
    data = _room()
    r = Renderer(data, "cpu", compile=False)
    a = r.render(_look(data, on=False, reflectivity=0.0))
    b = r.render(_look(data, on=True, reflectivity=0.0))
    np.testing.assert_array_equal(a, b)


def test_onnx_compensated_matches_reference() -> None:
    pytest.importorskip("onnxruntime")
    from relight.onnx.runtime import OnnxRenderer

    data = _room(1, 2)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "room"
        relight.write_bundle(path, data)
        onx = OnnxRenderer(path)
        look = _look(data, reflectivity=0.8)
        img = onx.render(look)
        ref = reference_render(relight.open_bundle(path), onx.resolve(look))
        _compare(img, ref)


def test_field_round_trips_through_manifest_and_declares_its_feature(tmp_path) -> None:
    """bundle.md §7/§11: relight:energyCompensation is written only when true, read back, and the
    writer declares material:energyCompensation; the validator infers the feature."""
    data = _room()
    data.surfaces[0].material.energy_compensation = True
    path = tmp_path / "b"
    relight.write_bundle(path, data)
    b = relight.open_bundle(path)
    assert [s.material.energy_compensation for s in b.manifest.surfaces] == [True] + [False] * (len(data.surfaces) - 1)
    assert "material:energyCompensation" in b.manifest.features
    assert relight.validate(path).ok
    text = (path / "bundle.usda").read_text()
    assert text.count("relight:energyCompensation") == 1


def test_in_memory_bundle_keeps_the_default_flag() -> None:
    """A default material's flag reaches the renderer from in-memory BundleData too (no look)."""
    data = _room()
    for s in data.surfaces:
        s.material.reflectivity = 0.8
    base = Renderer(data, "cpu", compile=False).render({"relightLook": "1.0"})
    for s in data.surfaces:
        s.material.energy_compensation = True
    r = Renderer(data, "cpu", compile=False)
    img = r.render({"relightLook": "1.0"})
    _compare(img, reference_render(data, r.resolve({"relightLook": "1.0"})))
    assert np.abs(base - img).max() > 1e-2 * np.abs(base).max()
