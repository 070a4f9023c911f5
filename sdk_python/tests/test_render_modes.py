"""Composite modes (spec/shading.md §13), the Look cache (incremental == from scratch) and the
independent synthetic shading of relight.synthetic."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import relight
from relight.render import Renderer
from relight.render.reference import reference_render
from relight.synthetic import make_room

from minimal import minimal_bundle_data

#: relight.synthetic shades its beauty with its own float64 code (direct + 0.03 rho ambient). On
#: fully covered pixels beauty - ambient is our direct image up to float32 arithmetic: measured
#: worst relative difference 4.4e-6 (24x32 room, disc + rect, pixels > 1e-3); 1e-4 leaves ~20x
#: margin and still catches any modelling difference (> 1e-2).
SYNTHETIC_REL = 1e-4
#: ... with an absolute floor for dark pixels: 1e-5 of the brightest direct pixel (~2).
SYNTHETIC_ABS = 2e-5
#: Delta vs the float64 reference: beauty (~0.1..2) + a difference of two direct images. The error
#: scales with the direct terms, not with their difference: measured worst 2.3e-6 of
#: max(|D(look)|, |D(base)|); the bound is the per-pixel budget of the direct comparison
#: (test_render_reference.REL_TOL = 2e-4, derived there) on that scale, plus a floor above the
#: float32 rounding of beauty + bracket (2^-24 * ~4 = 2.4e-7).
DELTA_REL = 2e-4
DELTA_ABS = 1e-6


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    d = make_room(width=24, height=32, ss_geometry=1, ss_uv=2, samples=24, page_size=4, rect_light=True)
    return relight.write_bundle(tmp_path_factory.mktemp("modes") / "room", d)


def test_delta_with_the_base_look_is_the_beauty_exactly(room: Path) -> None:
    """§13: for the base look the bracket is the same computation on the same inputs, so it is
    exactly 0 and I equals the beauty bit for bit (bound 0, not a float tolerance)."""
    r = Renderer(room)
    out = r.render(None, "delta")
    np.testing.assert_array_equal(out, r.bundle.beauty())
    # also when the base look arrives as a document, after other looks, and via a fresh cache
    r.render({"relightLook": "1.0", "surfaces": {"Floor": {"shininess": 5}}}, "delta")
    np.testing.assert_array_equal(r.render(dict(r.bundle.base_look), "delta", base_dir=room), r.bundle.beauty())


def test_delta_matches_reference(room: Path) -> None:
    look = {"relightLook": "1.0", "surfaces": {"Floor": {"baseColor": [0.9, 0.1, 0.1], "shininess": 10},
                                                "BackWall": {"normalMap": None, "reflectivity": 0.1}},
            "lights": {"Window": {"intensityMultiplier": 3.0}}}
    img = Renderer(room).render(look, "delta")
    d_look = reference_render(room, look, "direct")
    d_base = reference_render(room, None, "direct")
    ref = reference_render(room, look, "delta")
    np.testing.assert_allclose(ref, relight.open_bundle(room).beauty() + (d_look - d_base), rtol=0, atol=1e-12)
    tol = DELTA_ABS + DELTA_REL * np.maximum(np.abs(d_look), np.abs(d_base))
    assert (np.abs(img - ref) <= tol).all(), np.abs(img - ref).max()
    assert (img < relight.open_bundle(room).beauty() - 1e-3).any(), "the look darkens some pixels"


def test_direct_matches_the_synthetic_shading(tmp_path: Path) -> None:
    d = make_room(width=24, height=32, samples=40, page_size=8, ss_geometry=1, ss_uv=2, rect_light=True)
    # float frame: the synthetic beauty was shaded from the unrounded float64 normals
    d.precision.update(normal="float", tangent="float")
    b = relight.write_bundle(tmp_path / "b", d)
    r = Renderer(b)
    img = r.render(None, "direct")
    m = r.manifest
    S = r.scene.rate
    full = np.zeros(m.width * m.height * S * S, bool)
    amb = np.zeros((m.height * m.width, 3))
    for sd, s in zip(r.scene.surfaces, m.surfaces):
        full[sd.subs.numpy()] = True
        np.add.at(amb, sd.pix.numpy()[sd.slot.numpy()], 0.03 * np.array(s.material.base_color) / S**2)
    cov = full.reshape(m.height, S, m.width, S).all(axis=(1, 3))
    assert cov.mean() > 0.6
    ref = r.bundle.beauty() - amb.reshape(m.height, m.width, 3)
    err = np.abs(img - ref)[cov]
    assert (err <= SYNTHETIC_ABS + SYNTHETIC_REL * np.abs(ref[cov])).all(), err.max()


def test_incremental_renders_equal_renders_from_scratch(room: Path, tmp_path: Path) -> None:
    """A sequence of looks on one renderer (cache in use) gives bit-identical images to a fresh
    renderer per look, in both modes, and recomputes only surfaces whose shading key changed."""
    from test_render_reference import _maps

    _maps(tmp_path / "maps")
    seq = [
        (None, set()),  # first render: everything (checked separately)
        ({"surfaces": {"Floor": {"baseColor": [0.1, 0.2, 0.9], "reflectivity": 0.9, "r0": 0.3}}}, set()),
        ({"lights": {"CeilingLight": {"colorMultiplier": [2, 1, 0.5]}}}, set()),
        ({"surfaces": {"LeftWall": {"shininess": 20}}}, {"LeftWall"}),
        ({"surfaces": {"LeftWall": {"shininess": 20},
                       "BackWall": {"uvTransform": {"rotationDeg": 15}}}}, {"BackWall"}),
        ({"surfaces": {"Floor": {"uvTransform": {"scale": [3, 3]}}}}, set()),  # Floor has no map: no effect
        ({"surfaces": {"RightWall": {"normalMap": str(tmp_path / "maps/bumps8.png")}}}, {"RightWall"}),
        ({"surfaces": {"Floor": {"heightMap": str(tmp_path / "maps/height8.png"), "heightScale": 2}}}, {"Floor"}),
        ({"surfaces": {"Floor": {"heightMap": str(tmp_path / "maps/height8.png"), "heightScale": 4}}}, {"Floor"}),
        (None, set()),  # back to the base look: every surface's base entry is still cached
    ]
    inc = Renderer(room)
    first = True
    for doc, expect in seq:
        look = None if doc is None else {"relightLook": "1.0", **doc}
        for mode in ("direct", "delta"):
            got = inc.render(look, mode, base_dir=tmp_path)
            recomputed = set(inc.stats.recomputed)
            if first:
                assert recomputed == {s.name for s in inc.manifest.surfaces}
                first = False
            elif mode == "direct":
                assert recomputed == expect, (doc, recomputed)
            else:
                assert recomputed == set(), "delta reuses D(base) and the direct render's sums"
            fresh = Renderer(room).render(look, mode, base_dir=tmp_path)
            np.testing.assert_array_equal(got, fresh)


def test_light_multipliers_are_linear_and_untouched_surfaces_keep_their_pixels(tmp_path: Path) -> None:
    b = relight.write_bundle(tmp_path / "b", minimal_bundle_data())
    r = Renderer(b)
    base = r.render()
    red = r.render({"relightLook": "1.0", "surfaces": {"Right": {"baseColor": [1, 0, 0], "reflectivity": 0}}})
    assert r.stats.recomputed == [] and r.stats.pairs == 0
    np.testing.assert_array_equal(red[:, :4], base[:, :4])  # Left's pixels: the same floats
    assert red[:, 5:, 1].max() == 0 and red[:, 5:, 0].max() > 0
    brighter = r.render({"relightLook": "1.0", "lights": {"Disc": {"intensityMultiplier": 2}}})
    np.testing.assert_allclose(brighter, 2 * base, rtol=1e-6, atol=0)
    off = r.render({"relightLook": "1.0", "lights": {"Disc": {"intensityMultiplier": 0}}})
    assert (off == 0).all()


def test_mode_errors(tmp_path: Path) -> None:
    b = relight.write_bundle(tmp_path / "b", minimal_bundle_data(with_beauty=False))
    r = Renderer(b)
    with pytest.raises(relight.RelightError) as e:
        r.render(None, "delta")
    assert e.value.code == "RB-BTY-003" and "composite:delta" in str(e.value)
    with pytest.raises(ValueError, match="mode"):
        r.render(None, "beauty")  # type: ignore[arg-type]


def test_work_is_chunked(room: Path) -> None:
    """Memory is bounded: no kernel call sees more than chunk_pairs (subsample, sample) pairs, and
    small chunks give the same image as large ones up to float32 summation order."""
    small = Renderer(room, chunk_pairs=1000, sample_chunk=7, tile_subsamples=300)
    img_small = small.render()
    big = Renderer(room)
    img_big = big.render()
    assert small.stats.pairs == big.stats.pairs > 100 * 1000
    assert 0 < small.stats.max_chunk_pairs <= 1000 < big.stats.max_chunk_pairs
    # Summation order only: float32 sums of ~24 samples x 4 subsamples differ by a few ulps.
    np.testing.assert_allclose(img_small, img_big, rtol=1e-5, atol=1e-7)
