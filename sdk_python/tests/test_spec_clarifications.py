"""The reader and the renderers follow the 1.0.1 clarifications (spec/CHANGELOG.md, issue 10 §3):
camera position from the computed local-to-world transform, RB-CAM-002 on each lens attribute,
duplicate features, non-Scope surface prims, accepted attribute value types, x = 0 subsamples."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import relight

from minimal import minimal_bundle_data
from mutate import edit_text

_LOOK = {"relightLook": "1.0"}


@pytest.fixture
def bundle(tmp_path: Path) -> Path:
    p = tmp_path / "b"
    relight.write_bundle(p, minimal_bundle_data())
    return p


def _codes(path: Path) -> list[str]:
    return [f.code for f in relight.validate(path).findings]


def test_camera_position_includes_the_bundle_prims_transform(bundle: Path) -> None:
    before = relight.open_bundle(bundle).manifest.camera.position
    edit_text(bundle, 'def Xform "Bundle"\n{\n', 'def Xform "Bundle"\n{\n    double3 xformOp:translate = (1, 2, 3)\n'
              '    uniform token[] xformOpOrder = ["xformOp:translate"]\n\n')
    m = relight.open_bundle(bundle).manifest
    np.testing.assert_array_equal(m.camera.position, np.asarray(before) + (1, 2, 3))
    assert _codes(bundle) == []


@pytest.mark.parametrize("attr,value", [("focalLength", "inf"), ("horizontalAperture", "0"),
                                        ("verticalAperture", "-1")])
def test_each_lens_attribute_must_be_finite_and_positive(bundle: Path, attr: str, value: str) -> None:
    s = (bundle / "bundle.usda").read_text()
    line = next(ln for ln in s.splitlines() if f"float {attr} = " in ln)
    edit_text(bundle, line, line.split("=")[0] + f"= {value}")
    assert "RB-CAM-002" in _codes(bundle)


def test_duplicate_feature_is_rb_man_003(bundle: Path) -> None:
    edit_text(bundle, '"light:disk", ', '"light:disk", "light:disk", ')
    rep = relight.validate(bundle)
    bad = [f for f in rep.findings if f.code == "RB-MAN-003"]
    assert bad and bad[0].location.pointer == "/customLayerData/relight/features", rep.to_text()


def test_non_scope_surface_child_is_rb_srf_001_and_not_read(bundle: Path) -> None:
    edit_text(bundle, 'def Scope "Right"', 'def Xform "Right"')
    assert "RB-SRF-001" in _codes(bundle)
    man, _, _ = relight.manifest.parse_manifest(str(bundle / "bundle.usda"))
    assert [s.name for s in man.surfaces] == ["Left"]


def test_double_int_and_half_values_are_read_as_numbers(bundle: Path) -> None:
    ref = relight.open_bundle(bundle).manifest
    edit_text(bundle, "float inputs:intensity = 10", "double inputs:intensity = 10")
    edit_text(bundle, "float inputs:radius = 0.3", "double inputs:radius = 0.3")
    edit_text(bundle, "custom float relight:shininess = 100", "custom int relight:shininess = 100")
    edit_text(bundle, "custom color3f relight:baseColor = (0.8, 0.2, 0.2)", "custom double3 relight:baseColor = (0.8, 0.2, 0.2)")
    edit_text(bundle, "custom float relight:r0 = 0.04", "custom double relight:r0 = 0.04")
    assert _codes(bundle) == []
    m = relight.open_bundle(bundle).manifest
    assert m.lights[0].intensity == 10.0 and m.lights[0].radius == 0.3  # double: exactly the authored value
    assert m.surfaces[0].material.shininess == 100.0
    assert m.surfaces[0].material.base_color == (0.8, 0.2, 0.2)
    assert ref.surfaces[0].material.base_color != (0.8, 0.2, 0.2)  # the float3 default was rounded


@pytest.mark.parametrize("old,new", [
    ("float inputs:radius = 0.3", 'string inputs:radius = "0.3"'),
    ("float inputs:intensity = 10", "bool inputs:intensity = 1"),
    ("color3f inputs:color = (1, 1, 1)", 'string inputs:color = "white"'),
    ("custom float relight:shininess = 100", 'custom token relight:shininess = "shiny"'),
    ("custom color3f relight:baseColor = (0.8, 0.2, 0.2)", "custom float[] relight:baseColor = [0.8, 0.2, 0.2]"),
])
def test_non_numeric_values_are_rb_man_003(bundle: Path, old: str, new: str) -> None:
    edit_text(bundle, old, new)
    codes = _codes(bundle)
    assert "RB-MAN-003" in codes and "RB-PKG-001" not in codes, codes


def _with_subsample_at_camera(tmp_path: Path, uncovered: bool) -> Path:
    """The minimal bundle with covered geometry subsample (3, 4) moved to x = 0 (or made uncovered)."""
    d = minimal_bundle_data()
    j, i = 4, 3
    assert d.geometry.surface_id[j, i] != 0
    if uncovered:
        d.geometry.surface_id[j, i] = 0
    else:
        d.geometry.P[j, i] = 0.0
    p = tmp_path / ("uncovered" if uncovered else "at_camera")
    relight.write_bundle(p, d)
    return p


def test_subsample_at_camera_position_contributes_zero(tmp_path: Path) -> None:
    """Each renderer draws a bundle with a covered subsample at x = 0 exactly like the same bundle
    with that subsample uncovered (shading.md §11)."""
    at_cam = _with_subsample_at_camera(tmp_path, uncovered=False)
    gone = _with_subsample_at_camera(tmp_path, uncovered=True)
    assert not [c for c in _codes(at_cam) if c.startswith("RB-GB")]
    pytest.importorskip("torch", reason="the SDK renderers (relight.render) need the torch extra")
    from relight.render import Renderer
    from relight.render.reference import reference_render

    got = reference_render(at_cam, _LOOK)
    assert np.isfinite(got).all()
    np.testing.assert_array_equal(got, reference_render(gone, _LOOK))

    img = Renderer(at_cam, device="cpu", validate=False).render(_LOOK)
    np.testing.assert_array_equal(img, Renderer(gone, device="cpu", validate=False).render(_LOOK))
    pytest.importorskip("onnxruntime", reason="the ONNX runtime needs the onnx extra")
    from relight.onnx.runtime import OnnxRenderer

    img = OnnxRenderer(at_cam, validate_bundle=False).render(_LOOK)
    assert np.isfinite(img).all()
    np.testing.assert_array_equal(img, OnnxRenderer(gone, validate_bundle=False).render(_LOOK))
