"""Ground truth: Mitsuba's direct-light reference with the relight BSDF against a bake of the same
scene shaded by the test's own float64 evaluator of shading.md (spec_direct.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scene_util import run_cli
from spec_direct import direct_image

from relight import open_bundle
from relight_tools.bake import BakeOptions, bake
from relight_tools.compare import read_rgb_exr
from relight_tools.reference import ReferenceOptions, render_reference
from relight_tools.scenes import SCENES

#: Block z-score bound. Under agreement each 8x8-pixel block's mean difference is ~Gaussian with the
#: standard error measured below; with <= 300 blocks, P(max |z| > 5) ~ 300 * 5.7e-7 < 2e-4.
Z_MAX = 5.0
BLOCK = 8
#: A block is tested only if it holds this many fully covered pixels (its SE is then estimated
#: from >= 24 pixel pairs, within ~30%).
MIN_BLOCK_PIXELS = 24


def _flat_look(sc) -> dict:
    """The default materials without normal maps: a normal map varies within a pixel, and the
    reference averages it over the pixel's area while a bake samples S x S points, so the two differ
    by aliasing (deterministic, not noise). The map path is compared pointwise in test_tools_bsdf."""
    return {"relightLook": "1.0", "surfaces": {s: {"normalMap": None} for s in sc.surfaces}}


def _interior(b) -> np.ndarray:
    """Pixels whose every shading subsample (and every neighbour pixel's) is covered by one surface."""
    m = b.manifest
    g = b.geometry()
    W, H = m.resolution
    sg = m.ss_geometry
    sid = g.surface_id.reshape(H, sg, W, sg)
    one = (sid == sid[:, :1, :, :1]).all(axis=(1, 3)) & (sid[:, 0, :, 0] != 0)
    pad = np.pad(one, 1)
    same = np.pad(sid[:, 0, :, 0], 1)
    keep = one.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            keep &= pad[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] & (same[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] == sid[:, 0, :, 0])
    return keep


@pytest.mark.parametrize("name,ss,samples,spp", [
    ("bathroom-small-tiny", 2, 256, 128),
    ("bathroom-big-tiny", 1, 64, 96),
    ("curved-tiny", 2, 256, 128),
])
def test_reference_direct_agrees_with_bake(tmp_path, name, ss, samples, spp, record_property):
    sc = SCENES[name]
    look = _flat_look(sc)
    D = []
    for seed in (1, 2):
        r = bake(sc.xml, list(sc.surfaces), tmp_path / f"b{seed}",
                 BakeOptions(ss_geometry=ss, ss_uv=ss, samples={"*": samples}, beauty_spp=0, seed=seed, progress=False))
        b = open_bundle(r.path)
        D.append(direct_image(b, look, str(tmp_path)).mean(-1))
    R = [render_reference(sc.xml, look, ReferenceOptions(spp=spp, direct_only=True, seed=s, progress=False),
                          look_dir=str(tmp_path)).mean(-1) for s in (1, 2)]
    mask = _interior(b)
    H, W = mask.shape
    d_bake, d_ref = (D[0] + D[1]) / 2, (R[0] + R[1]) / 2
    z, rel, blocks_b = [], [], []
    for y0 in range(0, H - BLOCK + 1, BLOCK):
        for x0 in range(0, W - BLOCK + 1, BLOCK):
            sl = (slice(y0, y0 + BLOCK), slice(x0, x0 + BLOCK))
            mk = mask[sl]
            if mk.sum() < MIN_BLOCK_PIXELS:
                continue
            n = mk.sum()
            diff = (d_bake[sl] - d_ref[sl])[mk].mean()
            var_ref = ((R[0][sl] - R[1][sl])[mk] ** 2).sum() / 4 / n**2
            blocks_b.append((D[0][sl] - D[1][sl])[mk].mean())
            z.append((diff, var_ref))
            rel.append(diff / max(d_ref[sl][mk].mean(), 1e-12))
    assert len(z) >= 20
    # the bake's light samples are shared by all pixels: its block error is correlated within a block,
    # so its variance comes from the spread of block differences between the two sample seeds
    var_bake = float(np.mean(np.square(blocks_b))) / 4
    zs = np.array([d / np.sqrt(v + var_bake) for d, v in z])
    total = (d_bake - d_ref)[mask].mean() / d_ref[mask].mean()
    record_property("max_block_z", float(np.abs(zs).max()))
    print(f"\n{name}: {len(zs)} blocks, max |z| {np.abs(zs).max():.2f}, std z {zs.std():.2f}, mean z {zs.mean():+.2f}, mean relative difference {total:+.4%}, "
          f"block relative differences within {np.abs(rel).max():.2%}")
    assert np.abs(zs).max() < Z_MAX


def test_light_multipliers_scale_the_reference(tmp_path):
    sc = SCENES["curved-tiny"]
    o = ReferenceOptions(spp=4, direct_only=True, seed=3, progress=False)
    base = render_reference(sc.xml, None, o)
    look = {"relightLook": "1.0", "lights": {"CeilingLight": {"colorMultiplier": [1.0, 0.5, 2.0],
                                                              "intensityMultiplier": 3.0}}}
    scaled = render_reference(sc.xml, look, o)
    mask = base.mean(-1) > 1e-3
    assert mask.mean() > 0.5
    # identical samples (same seed, one light), so the image scales exactly up to float32 rounding
    assert np.allclose(scaled[mask], base[mask] * np.array([3.0, 1.5, 6.0]), rtol=1e-5)


def test_reference_rejects_unknown_names(tmp_path):
    sc = SCENES["curved-tiny"]
    with pytest.raises(ValueError, match="Ceiling"):
        render_reference(sc.xml, {"relightLook": "1.0", "surfaces": {"Ceiling2": {"r0": 0.1}}},
                         ReferenceOptions(spp=1, progress=False))
    with pytest.raises(ValueError, match="lights the scene does not have"):
        render_reference(sc.xml, {"relightLook": "1.0", "lights": {"Sun": {"intensityMultiplier": 2}}},
                         ReferenceOptions(spp=1, progress=False))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"relightLook": "1.0", "surfaces": {"Floor": {"shinyness": 3}}}))
    with pytest.raises(ValueError, match="RB-LOOK-001"):
        render_reference(sc.xml, bad, ReferenceOptions(spp=1, progress=False))


def test_reference_cli_writes_an_exr(tmp_path):
    sc = SCENES["curved-tiny"]
    look = tmp_path / "look.json"
    look.write_text(json.dumps({"relightLook": "1.0", "surfaces": {"Floor": {"baseColor": [0.9, 0.1, 0.1]}}}))
    out = tmp_path / "gt.exr"
    assert run_cli(["reference", str(sc.xml), "--look", str(look), "--spp", "4", "-o", str(out), "--quiet"]) == 0
    img = read_rgb_exr(out)
    assert img.shape == (sc.height, sc.width, 3) and np.isfinite(img).all() and img.mean() > 0


def test_reference_accepts_large_seeds():
    """Mitsuba's sampler seed is a uint32; a user seed whose pass seeds pass 2^32 must still render."""
    sc = SCENES["curved-tiny"]
    a = render_reference(sc.xml, None, ReferenceOptions(spp=1, direct_only=True, seed=10**7, progress=False))
    b = render_reference(sc.xml, None, ReferenceOptions(spp=1, direct_only=True, seed=10**7 + 1, progress=False))
    assert np.isfinite(a).all() and a.max() > 0
    assert not np.array_equal(a, b)
