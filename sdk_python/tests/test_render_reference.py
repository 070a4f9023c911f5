"""The fast renderer (relight.render, float32 torch) against the slow float64 reference
(relight.render.reference) on tiny bundles: every feature of spec/shading.md at least once.

Coverage: disc and rect lights; split SS both ways (ss_uv > ss_geometry and the reverse); 16-bit
and 8-bit normal maps, float EXR normal maps with degenerate texels, 8- and 16-bit height maps;
UV transforms (scale, rotation, offset); several surfaces with different materials; all three page
classes; half-precision normals and tangents (and half positions); light multipliers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

import relight
from relight.imageio import write_exr_rgb, write_png
from relight.model import PAGE_LIT, PAGE_MIXED, PAGE_OCCLUDED
from relight.render import Renderer
from relight.render.reference import reference_render
from relight.synthetic import make_room

from minimal import minimal_bundle_data

#: Per-pixel tolerance of the float32 fast path against the float64 reference, relative to the
#: pixel's value. Derived from measurement over every case below (pixels > 1e-3): the largest
#: relative difference was 3.3e-5, for the all-features look on the curved room (a shininess-1000
#: highlight: (n.h)^s turns the ~6e-8 float32 error of n.h into up to s * 6e-8 = 6e-5 relative);
#: the base looks stay below 3.6e-6. 2e-4 leaves a margin of ~6x over the worst measurement and
#: still fails any modelling error (a missing cosine, a wrong Fresnel weight or a texel off by one
#: change pixels by more than 1e-2).
REL_TOL = 2e-4
#: ... plus an absolute floor for pixels near 0, where relative error is meaningless: the measured
#: difference on pixels <= 1e-3 was exactly 0 (uncovered and unlit pixels are exact zeros in both);
#: 2e-6 is ~1e-6 of the brightest pixels (~1..3).
ABS_TOL = 2e-6


def _compare(img: np.ndarray, ref: np.ndarray) -> float:
    assert img.dtype == np.float32 and img.shape == ref.shape
    assert np.isfinite(img).all()
    err = np.abs(img.astype(np.float64) - ref)
    bad = err > ABS_TOL + REL_TOL * np.abs(ref)
    assert not bad.any(), f"{bad.sum()} pixels off, worst abs {err.max():.3e} at {np.unravel_index(err.argmax(), err.shape)}"
    return float((err / np.maximum(np.abs(ref), 1e-6)).max())


def _png16(path: Path, img: np.ndarray) -> None:
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2] if img.ndim == 3 else 1, oiio.UINT16)
    assert out.open(str(path), spec) and out.write_image(np.ascontiguousarray(img))
    out.close()


def _maps(folder: Path) -> dict[str, str]:
    """A set of small map files: 8-bit normal map, 16-bit and 8-bit height maps, float EXR normal
    map with a zero and a NaN texel (both decode to (0, 0, 1), spec §6)."""
    folder.mkdir(parents=True, exist_ok=True)
    h, w = 12, 10
    yy, xx = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    v = np.stack([0.5 * np.sin(2 * np.pi * xx / w), 0.4 * np.cos(2 * np.pi * yy / h), np.ones((h, w))], -1)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    write_png(folder / "bumps8.png", np.clip(np.rint(v * 127 + 128), 0, 255).astype(np.uint8))
    z = 0.5 + 0.5 * np.sin(2 * np.pi * xx / w * 2) * np.cos(2 * np.pi * yy / h)
    _png16(folder / "height16.png", np.rint(z * 65535).astype(np.uint16)[..., None])
    write_png(folder / "height8.png", np.rint(z[::-1] * 255).astype(np.uint8)[..., None])
    e = v.astype(np.float32).copy()
    e[3, 4] = 0.0
    e[7, 2] = np.nan
    e[5, 5] = (0.3, -0.2, 0.5)  # not unit: decoding normalises
    write_exr_rgb(folder / "normals.exr", e)
    return {"bumps8": "bumps8.png", "height16": "height16.png", "height8": "height8.png", "exr": "normals.exr"}


@pytest.fixture(scope="module")
def room_split(tmp_path_factory) -> Path:
    """24x32, ssUV 2 > ssGeometry 1, disc + rect light, page size 2 (all three page classes with
    covered subsamples), half normals and tangents, 16-bit tile normal map on the walls."""
    d = make_room(width=24, height=32, ss_geometry=1, ss_uv=2, samples=24, page_size=2, rect_light=True)
    assert d.precision["normal"] == d.precision["tangent"] == "half"
    classes = set()
    for v in d.visibility:
        classes |= set(np.unique(v.page_class).tolist())
    assert classes == {PAGE_OCCLUDED, PAGE_LIT, PAGE_MIXED}
    return relight.write_bundle(tmp_path_factory.mktemp("render") / "room_split", d)


@pytest.fixture(scope="module")
def room_curved(tmp_path_factory) -> Path:
    """16x20, ssGeometry 2 > ssUV 1, curved back wall, half positions too."""
    d = make_room(width=16, height=20, ss_geometry=2, ss_uv=1, samples=20, page_size=4, rect_light=True, curved=True,
                  position_precision="half")
    return relight.write_bundle(tmp_path_factory.mktemp("render") / "room_curved", d)


@pytest.fixture(scope="module")
def maps(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("looks")
    _maps(folder / "maps")
    return folder


def _look_all_features(folder: Path) -> dict:
    return {
        "relightLook": "1.0",
        "surfaces": {
            "Floor": {"baseColor": [0.2, 0.5, 0.7], "reflectivity": 0.8, "r0": 0.1, "shininess": 120,
                      "heightMap": str(folder / "maps/height16.png"), "heightScale": 6.0,
                      "uvTransform": {"scale": [3, 2], "rotationDeg": 30, "offset": [0.25, -0.1]}},
            "BackWall": {"shininess": 1000, "normalMap": str(folder / "maps/bumps8.png"),
                         "uvTransform": {"scale": [2, 2], "rotationDeg": 90}},
            "LeftWall": {"normalMap": str(folder / "maps/normals.exr"), "r0": 0.5, "reflectivity": 1.0,
                         "uvTransform": {"rotationDeg": -45, "offset": [0.5, 0.5]}},
            "RightWall": {"heightMap": str(folder / "maps/height8.png"), "heightScale": -3.0, "normalMap": None,
                          "shininess": 0, "reflectivity": 0.0},
        },
        "lights": {"CeilingLight": {"colorMultiplier": [1.0, 0.5, 0.25], "intensityMultiplier": 1.5},
                   "Window": {"intensityMultiplier": 0.5}},
    }


def test_base_look_matches_reference(room_split: Path) -> None:
    r = Renderer(room_split)
    img = r.render()
    assert r.stats.skipped_subsample_lights > 0 and r.stats.vis_pairs > 0 and r.stats.pairs > r.stats.vis_pairs
    _compare(img, reference_render(room_split))


def test_every_map_kind_and_uv_transform_matches_reference(room_split: Path, maps: Path) -> None:
    look = _look_all_features(maps)
    img = Renderer(room_split).render(look)
    _compare(img, reference_render(room_split, look))


@pytest.mark.parametrize("share,compile_", [(True, False), (False, False), (True, True)])
def test_shared_geometry_work_matches_reference(room_split: Path, maps: Path, share: bool, compile_: bool) -> None:
    """ssUV > ssGeometry: the grouped kernel (geometry work once per geometry subsample) and the
    per-shading-subsample kernel, eager and compiled, all against the float64 reference."""
    look = _look_all_features(maps)
    r = Renderer(room_split, compile=compile_, share_geometry=share)
    assert r.scene.surfaces[0].groups is not None and r._shares() == share
    for lk in (None, look):
        _compare(r.render(lk), reference_render(room_split, lk))
    assert r.stats.pairs > r.stats.vis_pairs > 0


def test_geometry_groups_partition_the_subsamples() -> None:
    from relight.render.scene import geometry_groups

    rng = np.random.default_rng(3)
    gi = np.repeat(rng.permutation(50), 4)[rng.permutation(200)][:170]  # 4 per index, some dropped
    g = geometry_groups(gi, 4)
    members = g[g >= 0]
    assert sorted(members.tolist()) == list(range(gi.size))  # every subsample exactly once
    assert (g[:, 0] >= 0).all()
    for row in g:
        assert len(set(gi[row[row >= 0]].tolist())) == 1  # one geometry subsample per group
    firsts = g[:, 0]
    assert (np.diff(firsts) > 0).all()  # groups in order of first appearance
    with pytest.raises(ValueError, match="more than 2"):
        geometry_groups(np.zeros(3, np.int64), 2)


def test_geometry_supersampled_above_uv_matches_reference(room_curved: Path, maps: Path) -> None:
    look = _look_all_features(maps)
    r = Renderer(room_curved)
    for lk in (None, look):
        _compare(r.render(lk), reference_render(room_curved, lk))


@pytest.mark.parametrize("sg,su", [(2, 2), (1, 2), (2, 1)])
def test_minimal_plane_matches_reference(sg: int, su: int, tmp_path: Path) -> None:
    """The format tests' 8x6 plane (two surfaces with different materials, a corner with no
    surface, a sample-dependent shadow edge) in all supersampling layouts."""
    b = relight.write_bundle(tmp_path / "b", minimal_bundle_data(sg=sg, su=su))
    _maps(tmp_path / "maps")
    look = {"relightLook": "1.0", "surfaces": {
        "Left": {"normalMap": str(tmp_path / "maps/bumps8.png"), "uvTransform": {"scale": [1.5, 0.5], "rotationDeg": 10}},
        "Right": {"heightMap": str(tmp_path / "maps/height16.png"), "heightScale": 2.0, "shininess": 3000}}}
    r = Renderer(b)
    for lk in (None, look):
        _compare(r.render(lk), reference_render(b, lk))


def test_in_memory_data_renders_like_the_written_bundle(tmp_path: Path) -> None:
    """Renderer(BundleData) rounds half channels exactly as writing and reading would."""
    d = make_room(width=12, height=16, ss_geometry=1, ss_uv=2, samples=12, page_size=4, rect_light=True,
                  position_precision="half")
    b = relight.write_bundle(tmp_path / "b", d)
    np.testing.assert_array_equal(Renderer(d).render(), Renderer(b).render())
