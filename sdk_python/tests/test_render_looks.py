"""Looks and maps as the renderer reads them: member-by-member map merging (look.md §5), RFC 8259
look files, PNG alpha ignored (shading.md §6), and refusal of invalid bundles (a runtime is a
reader)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

import relight
from relight.imageio import write_png
from relight.render import Renderer
from relight.render.reference import reference_render
from relight.synthetic import make_room


def _rgba_png(path: Path, rgb: np.ndarray, alpha: int) -> None:
    """An 8-bit RGBA PNG storing exactly ``rgb`` and a constant alpha (checked with Pillow, which
    reads stored codes). OpenImageIO must be told the data is unassociated, or it divides by alpha."""
    from PIL import Image

    img = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), alpha, np.uint8)], axis=-1)
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], 4, oiio.UINT8)
    spec.attribute("oiio:UnassociatedAlpha", 1)
    assert out.open(str(path), spec) and out.write_image(np.ascontiguousarray(img))
    out.close()
    stored = np.asarray(Image.open(path))
    assert stored.shape[-1] == 4 and np.array_equal(stored[..., :3], rgb) and (stored[..., 3] == alpha).all()


def _bumps(h: int = 8, w: int = 8) -> np.ndarray:
    yy, xx = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    v = np.stack([0.6 * np.sin(2 * np.pi * xx / w), 0.3 * np.cos(2 * np.pi * yy / h), np.ones((h, w))], -1)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return np.clip(np.rint(v * 127 + 128), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    """The room without beauty (base look = defaults), Floor with a default *height* map."""
    d = make_room(width=12, height=16, ss_geometry=1, ss_uv=2, samples=16, page_size=4, with_beauty=False)
    folder = tmp_path_factory.mktemp("looks")
    z = (np.add.outer(np.arange(8), np.arange(8)) % 4 * 60).astype(np.uint8)[..., None]
    write_png(folder / "h.png", z)
    d.maps["maps/floor_height.png"] = (folder / "h.png").read_bytes()
    d.surfaces = [replace(s, height_map="maps/floor_height.png", height_scale=2.0) if s.name == "Floor" else s
                  for s in d.surfaces]
    return relight.write_bundle(folder / "room", d)


def test_png_alpha_is_ignored(room: Path, tmp_path: Path) -> None:
    rgb = _bumps()
    write_png(tmp_path / "rgb.png", rgb)
    _rgba_png(tmp_path / "rgba.png", rgb, alpha=77)
    r = Renderer(room)
    looks = [{"relightLook": "1.0", "surfaces": {"BackWall": {"normalMap": str(tmp_path / n)}}}
             for n in ("rgb.png", "rgba.png")]
    a, b = (r.render(lk) for lk in looks)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, r.render())
    np.testing.assert_allclose(b, reference_render(room, looks[1]), rtol=2e-4, atol=2e-6)


def test_map_bindings_merge_member_by_member(room: Path, tmp_path: Path) -> None:
    write_png(tmp_path / "n.png", _bumps())
    r = Renderer(room)
    # "normalMap" alone keeps the default height map: the surface binds both
    with pytest.raises(relight.RelightError) as e:
        r.render({"relightLook": "1.0", "surfaces": {"Floor": {"normalMap": str(tmp_path / "n.png")}}})
    assert e.value.code == "RB-LOOK-004"
    # replacing it needs "heightMap": null, and then the look's normal map is used
    swapped = r.render({"relightLook": "1.0", "surfaces": {"Floor": {"normalMap": str(tmp_path / "n.png"), "heightMap": None}}})
    assert not np.array_equal(swapped, r.render())
    # "heightMap": null alone on a wall removes nothing else: its default normal map stays
    np.testing.assert_array_equal(r.render({"relightLook": "1.0", "surfaces": {"BackWall": {"heightMap": None}}}), r.render())
    # "normalMap": null alone on the Floor keeps its default height map
    np.testing.assert_array_equal(r.render({"relightLook": "1.0", "surfaces": {"Floor": {"normalMap": None}}}), r.render())
    flat = r.render({"relightLook": "1.0", "surfaces": {"Floor": {"heightMap": None}}})
    assert not np.array_equal(flat, r.render())


def test_look_files_are_rfc8259_json(room: Path, tmp_path: Path) -> None:
    p = tmp_path / "nan.json"
    p.write_text('{"relightLook": "1.0", "lights": {"CeilingLight": {"intensityMultiplier": NaN}}}')
    with pytest.raises(relight.RelightError) as e:
        Renderer(room).render(str(p))
    assert e.value.code == "RB-LOOK-001"
    p.write_text(json.dumps({"relightLook": "1.0", "lights": {"CeilingLight": {"intensityMultiplier": 2}}}))
    assert Renderer(room).render(str(p)).max() > 0


def test_invalid_bundles_are_refused_with_the_validators_code(tmp_path: Path) -> None:
    d = make_room(width=8, height=10, samples=8, page_size=4, with_beauty=False)
    d.precision.update(normal="float")
    d.geometry.N[3:5, 2:6] *= 1.5  # not unit (RB-GB-005), but nothing the shading would trip over
    b = relight.write_bundle(tmp_path / "b", d)
    with pytest.raises(relight.RelightError) as e:
        Renderer(b)
    assert e.value.code == "RB-GB-005"
    assert np.isfinite(Renderer(b, validate=False).render()).all()  # opting out renders it anyway
