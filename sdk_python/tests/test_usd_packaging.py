"""A bundle survives USD's own packaging tools (spec 1.1, bundle.md §4.2 baseLookMaps).

``UsdUtils.CreateNewUsdzPackage`` (what ``usdzip`` does) copies every file it finds through an
``asset`` value, possibly under a new name, and rewrites those values; it cannot see the map paths
inside the base look's JSON text. Since 1.1 every such path is also an asset value
(``customLayerData`` relight.baseLookMaps), so a repacked bundle must validate and render exactly
like the original, and 1.0.0 bundles without the field must still validate and render.
"""

from __future__ import annotations

import os
import shutil
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, UsdUtils

import relight
from relight.exrio import write_exr
from relight.imageio import write_png
from relight.render import Renderer

from minimal import minimal_bundle_data

DEFAULT_NORMAL = "maps/default_normal.png"  #: Left's default material map (relight:normalMap)
LOOK_NORMAL = "maps/look_normal.png"  #: the base look's normal map on Left (replaces the default)
LOOK_HEIGHT = "maps/look_height.exr"  #: the base look's height map on Right
#: A user look: it resolves against the default materials (Left's default normal map, Right without
#: a map) while delta mode subtracts D(base look) (the base look's maps), so both sets of maps matter.
USER_LOOK = {"relightLook": "1.0", "surfaces": {"Left": {"baseColor": [0.3, 0.5, 0.9]}, "Right": {"shininess": 40}}}


def _bumps(h: int = 8, w: int = 8, phase: float = 0.0) -> np.ndarray:
    yy, xx = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    v = np.stack([0.6 * np.sin(2 * np.pi * xx / w + phase), 0.3 * np.cos(2 * np.pi * yy / h), np.ones((h, w))], -1)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return np.clip(np.rint(v * 127 + 128), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def original(tmp_path_factory) -> Path:
    """The minimal bundle with composite:delta, a default normal map on Left, and a base look that
    binds a normal map on Left and an EXR height map on Right."""
    folder = tmp_path_factory.mktemp("usdpkg")
    write_png(folder / "n0.png", _bumps())
    write_png(folder / "n1.png", _bumps(phase=1.3))
    yy, xx = np.mgrid[0:8, 0:8]
    write_exr(folder / "h.exr", {"R": (0.05 * ((xx + yy) % 4)).astype(np.float32)})
    d = minimal_bundle_data()
    d.surfaces = [replace(d.surfaces[0], normal_map=DEFAULT_NORMAL), d.surfaces[1]]
    d.maps = {DEFAULT_NORMAL: (folder / "n0.png").read_bytes(), LOOK_NORMAL: (folder / "n1.png").read_bytes(),
              LOOK_HEIGHT: (folder / "h.exr").read_bytes()}
    d.base_look = {"relightLook": "1.0", "surfaces": {
        "Left": {"normalMap": LOOK_NORMAL, "shininess": 80},
        "Right": {"heightMap": LOOK_HEIGHT, "heightScale": 3.0},
    }}
    return relight.write_bundle(folder / "b", d)


@pytest.fixture(scope="module")
def repacked(original: Path) -> Path:
    out = original.parent / "repacked.usdz"
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(original / "bundle.usda")), str(out))
    return out


def _renders(bundle: Path) -> dict[str, np.ndarray]:
    r = Renderer(bundle)
    return {"direct-base": r.render(None, "direct"), "direct-defaults": r.render({"relightLook": "1.0"}, "direct"),
            "direct-user": r.render(USER_LOOK, "direct"), "delta-user": r.render(USER_LOOK, "delta"),
            "delta-base": r.render(None, "delta")}


def _assert_same_renders(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key]), key


def _as_1_0_0(src: Path, dst: Path) -> Path:
    """A copy of ``src`` as a 1.0.0 writer wrote it: specVersion 1.0.0 and no baseLookMaps."""
    shutil.copytree(src, dst)
    layer = Sdf.Layer.FindOrOpen(str(dst / "bundle.usda"))
    data = dict(layer.customLayerData)
    rl = dict(data["relight"])
    del rl["baseLookMaps"]
    rl["specVersion"] = "1.0.0"
    data["relight"] = rl
    layer.customLayerData = data
    layer.Save()
    return dst


def test_the_writer_makes_every_base_look_map_an_asset_value(original: Path) -> None:
    b = relight.open_bundle(original)
    assert b.manifest.spec_version == relight.SPEC_VERSION
    assert b.manifest.base_look_maps == {LOOK_NORMAL: LOOK_NORMAL, LOOK_HEIGHT: LOOK_HEIGHT}
    value = Sdf.Layer.FindOrOpen(str(original / "bundle.usda")).customLayerData["relight"]["baseLookMaps"]
    assert all(isinstance(v, Sdf.AssetPath) for v in value.values())
    rep = relight.validate(original)
    assert rep.findings == [], rep.to_text()


def test_compute_all_dependencies_lists_every_referenced_file(original: Path) -> None:
    _layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(original / "bundle.usda")))
    found = {Path(a).resolve().relative_to(original.resolve()).as_posix() for a in assets}
    on_disk = {p.relative_to(original).as_posix() for p in original.rglob("*") if p.is_file()} - {"bundle.usda"}
    assert not unresolved
    # every file of the bundle is referenced (the validator reports no RB-PKG-004), so all must be listed
    assert found == on_disk
    assert {DEFAULT_NORMAL, LOOK_NORMAL, LOOK_HEIGHT, "visibility/light_000.exr", "beauty/beauty.exr"} <= found


def test_usdz_package_relocates_files_and_stays_valid(original: Path, repacked: Path) -> None:
    names = [i.filename for i in zipfile.ZipFile(repacked).infolist()]
    assert names[0] == "bundle.usda"
    b = relight.open_bundle(repacked)
    # the packager renamed the members and rewrote every asset value: the base look's strings are
    # now only keys, and they resolve through baseLookMaps to the relocated members
    assert set(b.manifest.base_look_maps) == {LOOK_NORMAL, LOOK_HEIGHT}
    assert set(b.manifest.base_look_maps.values()) <= set(names)
    assert b.base_look == relight.open_bundle(original).base_look
    rep = relight.validate(repacked)
    assert rep.ok, rep.to_text()
    assert not rep.findings, rep.to_text()


def test_usdz_package_renders_bit_identically(original: Path, repacked: Path) -> None:
    a, b = _renders(original), _renders(repacked)
    _assert_same_renders(a, b)
    # not vacuous: the maps and the base look change the image
    assert not np.array_equal(a["direct-base"], a["direct-defaults"])
    assert not np.array_equal(a["delta-user"], a["delta-base"])


def test_modify_asset_paths_moves_base_look_maps(original: Path, tmp_path: Path) -> None:
    """UsdUtils.ModifyAssetPaths rewrites baseLookMaps values like every other asset value: after
    moving the files accordingly, the bundle validates and renders as before."""
    moved = tmp_path / "moved"
    shutil.copytree(original, moved)
    layer = Sdf.Layer.FindOrOpen(str(moved / "bundle.usda"))
    seen: list[str] = []

    def move(path: str) -> str:
        seen.append(path)
        return "relocated/" + path.replace("/", "_")

    UsdUtils.ModifyAssetPaths(layer, move)
    layer.Save()
    for rel in seen:
        dst = moved / ("relocated/" + rel.replace("/", "_"))
        dst.parent.mkdir(exist_ok=True)
        if (moved / rel).exists():
            os.replace(moved / rel, dst)
    assert {LOOK_NORMAL, LOOK_HEIGHT, DEFAULT_NORMAL} <= set(seen)
    rep = relight.validate(moved)
    assert rep.ok and not rep.findings, rep.to_text()
    _assert_same_renders(_renders(original), _renders(moved))


def test_a_1_0_0_bundle_without_the_field_validates_and_renders_identically(original: Path, tmp_path: Path) -> None:
    old = _as_1_0_0(original, tmp_path / "old")
    b = relight.open_bundle(old)
    assert b.manifest.spec_version == "1.0.0" and b.manifest.base_look_maps is None
    rep = relight.validate(old)
    assert rep.ok and not rep.findings, rep.to_text()
    _assert_same_renders(_renders(original), _renders(old))


def test_a_1_1_bundle_without_the_field_is_warned(original: Path, tmp_path: Path) -> None:
    b = _as_1_0_0(original, tmp_path / "b")
    layer = Sdf.Layer.FindOrOpen(str(b / "bundle.usda"))
    data = dict(layer.customLayerData)
    data["relight"] = dict(data["relight"], specVersion=relight.SPEC_VERSION)
    layer.customLayerData = data
    layer.Save()
    rep = relight.validate(b)
    assert rep.ok and rep.codes() == {"RB-PKG-008"}, rep.to_text()


def _set_maps(bundle: Path, maps: dict[str, object]) -> None:
    layer = Sdf.Layer.FindOrOpen(str(bundle / "bundle.usda"))
    data = dict(layer.customLayerData)
    data["relight"] = dict(data["relight"], baseLookMaps=maps)
    layer.customLayerData = data
    layer.Save()


@pytest.mark.parametrize("maps,code", [
    ({LOOK_NORMAL: Sdf.AssetPath(LOOK_NORMAL)}, "RB-PKG-007"),  # no entry for the height map
    ({LOOK_NORMAL: Sdf.AssetPath(LOOK_NORMAL), LOOK_HEIGHT: Sdf.AssetPath(LOOK_HEIGHT),
      "maps/spare.png": Sdf.AssetPath(DEFAULT_NORMAL)}, "RB-PKG-007"),  # an entry the base look does not use
    ({LOOK_NORMAL: LOOK_NORMAL, LOOK_HEIGHT: Sdf.AssetPath(LOOK_HEIGHT)}, "RB-MAN-003"),  # a string, not an asset
    ({LOOK_NORMAL: Sdf.AssetPath("../look_normal.png"), LOOK_HEIGHT: Sdf.AssetPath(LOOK_HEIGHT)}, "RB-PKG-003"),
    ({LOOK_NORMAL: Sdf.AssetPath("maps/gone.png"), LOOK_HEIGHT: Sdf.AssetPath(LOOK_HEIGHT)}, "RB-PKG-002"),
])
def test_bad_base_look_maps_are_refused(original: Path, tmp_path: Path, maps: dict, code: str) -> None:
    b = tmp_path / "b"
    shutil.copytree(original, b)
    _set_maps(b, maps)
    rep = relight.validate(b)
    assert not rep.ok and code in {f.code for f in rep.errors}, rep.to_text()
    with pytest.raises(relight.RelightError) as e:
        Renderer(b).render(None, "delta")
    assert e.value.code == rep.errors[0].code


def test_an_unreadable_base_look_is_not_also_a_base_look_maps_mismatch(original: Path, tmp_path: Path) -> None:
    b = tmp_path / "b"
    shutil.copytree(original, b)
    layer = Sdf.Layer.FindOrOpen(str(b / "bundle.usda"))
    data = dict(layer.customLayerData)
    data["relight"] = dict(data["relight"], baseLook="{not json")
    layer.customLayerData = data
    layer.Save()
    codes = relight.validate(b).codes()
    assert "RB-PKG-005" in codes and "RB-PKG-007" not in codes and "RB-PKG-004" not in codes, codes


def test_usdz_package_renders_bit_identically_on_onnx(original: Path, repacked: Path) -> None:
    pytest.importorskip("onnxruntime", reason="the ONNX runtime is optional (extra 'onnx')")
    from relight.onnx.runtime import OnnxRenderer

    a, b = OnnxRenderer(original), OnnxRenderer(repacked)
    for look, mode in ((None, "direct"), (USER_LOOK, "direct"), (USER_LOOK, "delta")):
        assert np.array_equal(a.render(look, mode), b.render(look, mode)), (look, mode)
