"""Regression tests of issue 11 §1, §2, §5 and issue 10 §3.7: every bad input becomes a coded
finding or RelightError (never another exception), special and oversized files are refused before
they are read, and no accepted input yields a non-finite image. One test per class of defect."""

from __future__ import annotations

import math
import os
import shutil
import signal
import struct
import zipfile
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

import relight
from relight.limits import MAX_LOOK_BYTES, MAX_LOOK_DEPTH, MAX_MAP_FILE_BYTES

from minimal import minimal_bundle_data
from mutate import edit_text

LOOK = {"relightLook": "1.0"}


@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("rb") / "b"
    relight.write_bundle(p, minimal_bundle_data())
    return p


@pytest.fixture(scope="module")
def renderer(bundle: Path):
    from relight.render import Renderer

    return Renderer(bundle)


@pytest.fixture(scope="module")
def normal_png(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("maps") / "n.png"
    px = np.full((4, 4, 3), (128, 128, 255), np.uint8)
    px[0, 0] = (200, 90, 210)
    out = oiio.ImageOutput.create(str(p))
    out.open(str(p), oiio.ImageSpec(4, 4, 3, oiio.UINT8))
    out.write_image(px)
    out.close()
    return p


def _copy(bundle: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "b"
    shutil.copytree(bundle, dst)
    return dst


def _refused(fn, code: str, pointer: str | None = None) -> relight.RelightError:
    with pytest.raises(relight.RelightError) as info:
        fn()
    assert info.value.code == code, str(info.value)
    if pointer is not None:
        assert info.value.finding.location.pointer == pointer, str(info.value)
    return info.value


# -- §1 / issue 10 §3.7: JSON text edge cases (look files and the embedded base look) ---------

JSON_CASES = [
    ("deep-nesting", '{"relightLook": "1.0", "x": ' + "[" * 100_000 + "]" * 100_000 + "}", "RB-LOOK-005", "/"),
    ("nesting-65", '{"relightLook": "1.0", "x": ' + "[" * MAX_LOOK_DEPTH + "]" * MAX_LOOK_DEPTH + "}",
     "RB-LOOK-005", "/x" + "/0" * (MAX_LOOK_DEPTH - 1)),
    ("int-400-digits", '{"relightLook": "1.0", "surfaces": {"Left": {"shininess": 1' + "0" * 400 + "}}}",
     "RB-LOOK-001", "/surfaces/Left/shininess"),
    ("float-overflow", '{"relightLook": "1.0", "surfaces": {"Left": {"r0": -1e400}}}', "RB-LOOK-001",
     "/surfaces/Left/r0"),
    ("nan-literal", '{"relightLook": "1.0", "lights": {"Disc": {"intensityMultiplier": NaN}}}', "RB-LOOK-001",
     "/lights/Disc/intensityMultiplier"),
    ("duplicate-member", '{"relightLook": "1.0", "surfaces": {"Left": {"r0": 0.1, "r0": 0.2}}}', "RB-LOOK-005",
     "/surfaces/Left/r0"),
    ("pattern-newline", '{"relightLook": "1.0\\n"}', "RB-LOOK-001", "/relightLook"),
]


@pytest.mark.parametrize("name,text,code,pointer", JSON_CASES, ids=[c[0] for c in JSON_CASES])
def test_look_json_edge_cases_are_coded(name, text, code, pointer, bundle: Path, tmp_path: Path) -> None:
    man = relight.open_bundle(bundle).manifest
    f = tmp_path / "look.json"
    f.write_text(text)
    _refused(lambda: relight.load_look(f, man), code, pointer)
    # the same text as a bundle's base look: a finding of the validator, never an exception
    b = _copy(bundle, tmp_path)
    usd_text = text.replace("\\", "\\\\")
    edit_text(b, """string baseLook = '{"relightLook": "1.0"}'""", f"string baseLook = '{usd_text}'")
    rep = relight.validate(b)
    assert code in rep.codes(), rep.to_text()
    _refused(lambda: relight.open_bundle(b), code)


def test_look_dict_with_unconvertible_numbers_is_coded(renderer) -> None:
    """A look given to the API as a dict skips the text parser: the same number and depth rules."""
    _refused(lambda: renderer.render({**LOOK, "surfaces": {"Left": {"shininess": 10 ** 400}}}), "RB-LOOK-001",
             "/surfaces/Left/shininess")
    deep: list = []
    for _ in range(5000):
        deep = [deep]
    _refused(lambda: renderer.render({**LOOK, "x": deep}), "RB-LOOK-005")


# -- §1: manifest values that overflowed integer or float conversions -------------------------

def test_negative_surface_id_is_a_finding(bundle: Path, tmp_path: Path) -> None:
    b = _copy(bundle, tmp_path)
    edit_text(b, "relight:surfaceId = 1", "relight:surfaceId = -1")
    rep = relight.validate(b)  # raised OverflowError (uint32) in the id check
    assert "RB-SRF-001" in rep.codes()
    _refused(lambda: relight.open_bundle(b), "RB-SRF-001")


@pytest.mark.parametrize("edits", [
    [("inputs:exposure = 0", "inputs:exposure = 2000")],  # 2.0 ** 2000: OverflowError at load
    [("inputs:exposure = 0", "inputs:exposure = 200")],  # rendered inf
    [("inputs:exposure = 0", "inputs:exposure = -65")],
    [("inputs:intensity = 10", "inputs:intensity = 3.4e38")],
    [("inputs:normalize = 1", "inputs:normalize = 0"), ("inputs:radius = 0.3", "inputs:radius = 3.4e38")],
], ids=["exposure-2000", "exposure-200", "exposure-minus-65", "intensity", "radius-unnormalized"])
def test_light_exposure_and_radiance_range(edits, bundle: Path, tmp_path: Path) -> None:
    from relight.render import Renderer

    b = _copy(bundle, tmp_path)
    for old, new in edits:
        edit_text(b, old, new)
    rep = relight.validate(b)
    assert "RB-LIT-007" in rep.codes(), rep.to_text()
    _refused(lambda: Renderer(b, validate=False), "RB-LIT-007")


def test_light_range_checked_for_in_memory_bundles() -> None:
    from relight.render import Renderer

    data = minimal_bundle_data()
    data.lights[0].exposure = 2000.0
    _refused(lambda: Renderer(data), "RB-LIT-007")


# -- §1: damaged .usdz archives ---------------------------------------------------------------

def _central_entry(data: bytes, name: bytes) -> int:
    eocd = data.rfind(b"PK\x05\x06")
    i = data.find(b"PK\x01\x02", struct.unpack("<I", data[eocd + 16:eocd + 20])[0])
    while i >= 0:
        n = struct.unpack("<H", data[i + 28:i + 30])[0]
        if data[i + 46:i + 46 + n] == name:
            return i
        i = data.find(b"PK\x01\x02", i + 4)
    raise ValueError(name)


def _with_method(data: bytes, name: bytes, method: int) -> bytes:
    """Declare ``method`` for a member in both headers and garble its first bytes."""
    d = bytearray(data)
    c = _central_entry(d, name)
    d[c + 10:c + 12] = struct.pack("<H", method)
    lh = struct.unpack("<I", d[c + 42:c + 46])[0]
    d[lh + 8:lh + 10] = struct.pack("<H", method)
    nlen, elen = struct.unpack("<HH", d[lh + 26:lh + 30])
    d[lh + 30 + nlen + elen:lh + 46 + nlen + elen] = b"\xff" * 16
    return bytes(d)


def _usdz_damages(z: bytes) -> dict[str, bytes]:
    geo = b"gbuffer/geometry.exr"
    eocd = z.rfind(b"PK\x05\x06")
    bad_offset = bytearray(z)
    c = _central_entry(z, b"gbuffer/uv.exr")
    bad_offset[c + 42:c + 46] = struct.pack("<I", len(z) - 2)
    return {
        "unknown-method": _with_method(z, geo, 99),  # NotImplementedError
        "broken-deflate": _with_method(z, geo, zipfile.ZIP_DEFLATED),  # zlib.error
        "broken-lzma": _with_method(z, geo, zipfile.ZIP_LZMA),
        "broken-bzip2": _with_method(z, geo, zipfile.ZIP_BZIP2),
        "eocd-offset": z[:eocd + 16] + struct.pack("<I", 0xFFFFFF00) + z[eocd + 20:],  # OSError in the validator
        "local-header-offset": bytes(bad_offset),  # ValueError in the validator
        "eocd-truncated": z[:eocd + 10],
    }


def test_damaged_usdz_members_are_findings(bundle: Path, tmp_path: Path) -> None:
    z = relight.pack(bundle, tmp_path / "ok.usdz").read_bytes()
    for name, data in _usdz_damages(z).items():
        p = tmp_path / f"{name}.usdz"
        p.write_bytes(data)
        rep = relight.validate(p)
        assert not rep.ok, name
        assert all(f.code in relight.RULES for f in rep.findings)
        try:
            b = relight.open_bundle(p)
            b.geometry(), b.uv(), b.beauty()
            for light in b.manifest.lights:
                b.visibility(light.index)
        except relight.RelightError:
            pass


# -- §1: UV transform and paths that crashed math or the OS -----------------------------------

def test_huge_rotation_is_reduced_exactly(renderer, normal_png: Path) -> None:
    def look(deg):
        return {**LOOK, "surfaces": {"Left": {"normalMap": str(normal_png), "uvTransform": {"rotationDeg": deg}}}}

    for deg in (1e308, -1e308, 10 ** 300):  # "math domain error" before
        img = renderer.render(look(deg))
        assert np.isfinite(img).all()
        np.testing.assert_array_equal(img, renderer.render(look(math.fmod(float(deg), 360.0))))
    np.testing.assert_allclose(renderer.render(look(390.0)), renderer.render(look(30.0)), rtol=1e-6, atol=1e-7)


def test_nul_bytes_in_paths_are_coded(renderer, bundle: Path, tmp_path: Path) -> None:
    _refused(lambda: renderer.render({**LOOK, "surfaces": {"Left": {"normalMap": "a\0.png"}}}), "RB-LOOK-003",
             "/surfaces/Left/normalMap")
    _refused(lambda: renderer.render(str(tmp_path / "look\0.json")), "RB-LOOK-001")
    b = _copy(bundle, tmp_path)
    edit_text(b, """string baseLook = '{"relightLook": "1.0"}'""",
              """string baseLook = '{"relightLook": "1.0", "surfaces": {"Left": {"normalMap": "m\\\\u0000.png"}}}'""")
    assert "RB-PKG-003" in relight.validate(b).codes()


# -- §2: special and oversized files are refused before they are read -------------------------

class _Hang(Exception):
    pass


def _alarm(_sig, _frame):
    raise _Hang()


def test_special_and_oversized_files_refused_before_reading(renderer, bundle: Path, tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.png"
    os.mkfifo(fifo)
    zero_link = tmp_path / "zero.png"
    zero_link.symlink_to("/dev/zero")
    sparse = tmp_path / "huge.png"
    with open(sparse, "wb") as f:  # sparse: no disk space used
        f.truncate(MAX_MAP_FILE_BYTES + 1)
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(30)  # /dev/zero read to the end, or a FIFO opened blocking, never returns
    try:
        for path in ("/dev/zero", str(zero_link), str(fifo), str(tmp_path)):
            _refused(lambda: renderer.render({**LOOK, "surfaces": {"Left": {"normalMap": path}}}), "RB-LOOK-003")
            _refused(lambda: renderer.render(path), "RB-LOOK-001")
        _refused(lambda: renderer.render({**LOOK, "surfaces": {"Left": {"normalMap": str(sparse)}}}), "RB-MEM-001")
        big_look = tmp_path / "big.json"
        with open(big_look, "wb") as f:
            f.truncate(MAX_LOOK_BYTES + 1)
        _refused(lambda: renderer.render(str(big_look)), "RB-LOOK-005")
        b = _copy(bundle, tmp_path)  # a map inside a bundle: measured by its directory entry
        (b / "maps").mkdir()
        with open(b / "maps" / "huge.png", "wb") as f:
            f.truncate(MAX_MAP_FILE_BYTES + 1)
        edit_text(b, """string baseLook = '{"relightLook": "1.0"}'""",
                  """string baseLook = '{"relightLook": "1.0", "surfaces": {"Left": {"normalMap": "maps/huge.png"}}}'""")
        assert "RB-MEM-001" in relight.validate(b).codes()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_map_texel_limit_checked_before_decoding(renderer, tmp_path: Path, monkeypatch) -> None:
    import relight.maps

    p = tmp_path / "wide.png"
    out = oiio.ImageOutput.create(str(p))
    out.open(str(p), oiio.ImageSpec(64, 64, 1, oiio.UINT8))
    out.write_image(np.zeros((64, 64, 1), np.uint8))
    out.close()
    monkeypatch.setattr(relight.maps, "MAX_MAP_TEXELS", 64 * 64 - 1)  # the header alone decides
    _refused(lambda: renderer.render({**LOOK, "surfaces": {"Left": {"heightMap": str(p)}}}), "RB-MEM-001")


# -- §5: value ranges, and no non-finite image from any renderer ------------------------------

@pytest.mark.parametrize("entry", [
    {"surfaces": {"Left": {"shininess": 1e308}}},
    {"surfaces": {"Left": {"baseColor": [1e308, 0.5, 0.5]}}},
    {"lights": {"Disc": {"intensityMultiplier": 3.5e38}}},
    {"lights": {"Disc": {"colorMultiplier": [3.5e38, 1.0, 1.0]}}},
], ids=["shininess", "baseColor", "intensityMultiplier", "colorMultiplier"])
def test_out_of_range_look_values_refused(entry: dict, renderer) -> None:
    _refused(lambda: renderer.render({**LOOK, **entry}), "RB-LOOK-001")


def _at_bounds(shininess: float = 1e6) -> dict:
    top = 2.0 ** 32
    return {**LOOK, "surfaces": {"Left": {"shininess": shininess, "baseColor": [top, 0.0, 1.0]}},
            "lights": {"Disc": {"intensityMultiplier": top, "colorMultiplier": [top, 1.0, 0.0]}}}


def test_values_at_the_bounds_render_finite(renderer, bundle: Path) -> None:
    from relight.onnx.runtime import OnnxRenderer

    for img in (renderer.render(_at_bounds()), OnnxRenderer(bundle).render(_at_bounds())):
        assert np.isfinite(img).all() and img.max() > 1e20


def test_renderers_refuse_non_finite_images(tmp_path: Path) -> None:
    """A bright but valid light (exposure 55, RB-LIT-007 holds) and every Look factor at its bound:
    the image exceeds float32. Every renderer refuses with RB-SHD-001 instead of returning it."""
    from relight.onnx.runtime import OnnxRenderer
    from relight.render import Renderer

    data = minimal_bundle_data()
    data.lights[0].exposure = 55.0
    p = tmp_path / "bright"
    relight.write_bundle(p, data)
    assert relight.validate(p).ok
    look = _at_bounds(100.0)
    look["surfaces"]["Left"]["baseColor"] = [2.0 ** 32] * 3
    look["lights"]["Disc"]["colorMultiplier"] = [2.0 ** 32] * 3
    r, o = Renderer(p), OnnxRenderer(p)
    for mode in ("direct", "delta"):
        _refused(lambda: r.render(look, mode), "RB-SHD-001")
        _refused(lambda: o.render(look, mode), "RB-SHD-001")
    oracle = pytest.importorskip("relight_conformance.oracle", reason="the fp64 oracle is part of conformance/")
    b = relight.open_bundle(p)
    _refused(lambda: oracle.render(b, oracle.resolve_look_doc(look, b.manifest, str(tmp_path), "<look>"), "direct"),
             "RB-SHD-001")
