"""``relight maps``: flat texels decode exactly, normal maps are the spec's height-map normals, maps
tile, masks match the heights. Decoding goes through relight.maps (the SDK's spec decoder)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scene_util import run_cli

from relight.exrio import read_channels
from relight.maps import load_height_map, load_normal_map
from relight_tools.mapgen import KINDS, encode_normals16, make_map, normals_from_height64

SIZE = 128
#: 16-bit normal codes round each component by <= 0.5 / 32767 = 1.5e-5; 16-bit heights by
#: 0.5 / 65535 each, whose central difference times k (<= 6.4 here) tilts the normal by
#: <= k * 1.5e-5 / 2 ~ 5e-5. Together < 1e-4.
PNG_NORMAL_TOL = 1e-4
#: EXR holds float32: the decoded vectors differ from the float64 ones by ~1e-7.
EXR_NORMAL_TOL = 1e-6


@pytest.fixture(scope="module")
def maps_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("maps")
    assert run_cli(["maps", "-o", str(d), "--size", str(SIZE)]) == 0
    return d


@pytest.mark.parametrize("kind", list(KINDS))
def test_flat_texels_decode_exactly(maps_dir, kind):
    raw = (maps_dir / f"{kind}_normal.png").read_bytes()
    n = load_normal_map(raw, f"{kind}_normal.png")
    m = make_map(kind, SIZE)
    z = m.height
    # the spec's central differences vanish exactly where the two neighbours along each axis are equal
    flat = (np.roll(z, 1, 0) == np.roll(z, -1, 0)) & (np.roll(z, 1, 1) == np.roll(z, -1, 1))
    if kind.startswith("tiles") or kind in ("subway", "hexagon"):
        assert flat.mean() > 0.2
    elif kind != "wood":
        assert flat.any()
    assert (n[flat] == np.array([0, 0, 1], np.float32)).all()
    assert (encode_normals16(np.array([[0.0, 0.0, 1.0]])) == [32768, 32768, 65535]).all()


@pytest.mark.parametrize("kind", list(KINDS))
def test_normal_map_is_the_height_maps_normal(maps_dir, kind):
    index = json.loads((maps_dir / "maps.json").read_text())
    k = index["maps"][kind]["heightScale"]
    n_png = load_normal_map((maps_dir / f"{kind}_normal.png").read_bytes(), "n.png").astype(np.float64)
    h_png = load_height_map((maps_dir / f"{kind}_height.png").read_bytes(), "h.png", k).astype(np.float64)
    assert np.abs(n_png - h_png).max() < PNG_NORMAL_TOL
    n_exr = load_normal_map((maps_dir / f"{kind}_normal.exr").read_bytes(), "n.exr").astype(np.float64)
    h_exr = load_height_map((maps_dir / f"{kind}_height.exr").read_bytes(), "h.exr", k).astype(np.float64)
    assert np.abs(n_exr - h_exr).max() < EXR_NORMAL_TOL
    assert np.abs(n_exr - normals_from_height64(make_map(kind, SIZE).height, k)).max() < EXR_NORMAL_TOL
    assert np.abs(n_exr[..., 2] - 1).max() > 0.01, "the pattern must have relief (tilts > 8 degrees)"


@pytest.mark.parametrize("kind", list(KINDS))
def test_maps_tile_and_masks_match(maps_dir, kind):
    m = make_map(kind, SIZE)
    z = m.height
    # seamless: the jump across the wrap is no larger than the largest jump inside the map
    inner = max(np.abs(np.diff(z, axis=0)).max(), np.abs(np.diff(z, axis=1)).max())
    assert np.abs(z[0] - z[-1]).max() <= inner + 1e-12 and np.abs(z[:, 0] - z[:, -1]).max() <= inner + 1e-12
    assert z.min() >= 0 and z.max() <= 1
    assert (z[m.mask] == 0).all() and m.mask.any()
    assert (0 <= m.albedo).all() and (m.albedo <= 1).all()
    for suffix in ("albedo.png", "mask.png", "height.exr", "normal.exr", "height.png", "normal.png"):
        assert (maps_dir / f"{kind}_{suffix}").stat().st_size > 0
    exr = read_channels((maps_dir / f"{kind}_height.exr").read_bytes())
    assert np.allclose(exr["Y"], z, atol=1e-7)


def test_bad_kind():
    with pytest.raises(ValueError, match="unknown map kind"):
        make_map("marble")
    assert run_cli(["maps", "-o", "/tmp/never", "--kind", "marble"]) == 1
