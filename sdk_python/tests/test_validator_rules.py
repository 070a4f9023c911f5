"""One test per validator rule: a good bundle broken in exactly that one way is flagged with that
rule id (and a good bundle is flagged with nothing)."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

import relight
from relight.codes import RULES, Severity
from relight.format import WORD_CHANNEL
from relight.imageio import write_png
from relight.model import NO_PAGE

from indirect_cases import rule_cases as indirect_rule_cases
from minimal import minimal_bundle_data
from mutate import edit_exr, edit_text

GEO = "gbuffer/geometry.exr"
UVF = "gbuffer/uv.exr"
TABLE = "visibility/page_table.exr"
POOL = "visibility/light_000.exr"
BEAUTY = "beauty/beauty.exr"


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("good") / "b"
    relight.write_bundle(p, minimal_bundle_data())
    return p


@pytest.fixture
def bundle(good: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "b"
    shutil.copytree(good, dst)
    return dst


def test_good_bundle_has_no_findings(good: Path) -> None:
    rep = relight.validate(good)
    assert rep.findings == [], rep.to_text()


def _set(ch: dict, name: str, fn: Callable[[np.ndarray], np.ndarray]) -> None:
    ch[name] = fn(ch[name].copy())


def _nan_p(ch):
    _set(ch, "P.X", lambda a: np.where(np.arange(a.size).reshape(a.shape) == 5, np.float32(np.nan), a).astype(a.dtype))


def _scale_n(ch):
    for c in ("N.X", "N.Y", "N.Z"):
        _set(ch, c, lambda a: (a * 1.2).astype(a.dtype))


def _scale_t(ch):
    for c in ("T.X", "T.Y", "T.Z"):
        _set(ch, c, lambda a: (a * 0.5).astype(a.dtype))


def _t_is_n(ch):
    for t, n in (("T.X", "N.X"), ("T.Y", "N.Y"), ("T.Z", "N.Z")):
        ch[t] = ch[n].copy()


def _undeclared_id(ch):
    _set(ch, "surface_id", lambda a: np.where(np.arange(a.size).reshape(a.shape) == 3, np.uint32(7), a))


def _drop(name):
    def f(ch):
        del ch[name]
    return f


def _shrink(ch):
    return {k: v[:-1] for k, v in ch.items()}


def _p_as_half(ch):
    for c in ("P.X", "P.Y", "P.Z"):
        ch[c] = ch[c].astype(np.float16)


def _uv_half(ch):
    for c in ("UV.U", "UV.V"):
        ch[c] = ch[c].astype(np.float16)


def _class5(ch):
    ch["L000.class"] = ch["L000.class"].copy()
    ch["L000.class"][0, 0] = 5


def _index_beyond(ch):
    ch["L000.page"] = ch["L000.page"].copy()
    ch["L000.page"][0, 0] = 99


def _unref_page(ch):
    c, p = ch["L000.class"].copy(), ch["L000.page"].copy()
    c[0, 0], p[0, 0] = 0, NO_PAGE
    ch["L000.class"], ch["L000.page"] = c, p


def _extra_word(ch):
    ch[WORD_CHANNEL(2)] = np.zeros_like(ch[WORD_CHANNEL(0)])


def _uniform_page(ch):
    # Page 0 occupies rows 0..3 of the pool: make all its bits 1 (40 samples: word 1 has 8 bits).
    w0, w1 = ch["w000"].copy(), ch["w001"].copy()
    w0[:4], w1[:4] = 0xFFFFFFFF, 0xFF
    ch["w000"], ch["w001"] = w0, w1


def _padding(ch):
    w1 = ch["w001"].copy()
    w1[5] |= np.uint32(1 << 20)
    ch["w001"] = w1


def _beauty_nan(ch):
    _set(ch, "R", lambda a: np.full_like(a, np.nan))


def _wrong_pool_height(ch):
    return {k: v[:-4] for k, v in ch.items()}


# (rule, kind, argument...) — kind "text": edit bundle.usda; "exr": rewrite one EXR; "fn": custom.
TEXT_CASES = {
    "RB-VER-001": (f'string specVersion = "{relight.SPEC_VERSION}"', 'string specVersion = "one"'),
    "RB-VER-002": (f'string specVersion = "{relight.SPEC_VERSION}"', 'string specVersion = "2.0.0"'),
    "RB-VER-003": (f'string specVersion = "{relight.SPEC_VERSION}"', 'string specVersion = "1.7.0"'),
    "RB-VER-004": ('int ssUV = 2', 'int ssUV = 2\n            string futureField = "x"'),
    "RB-PKG-003": ("@gbuffer/geometry.exr@", "@../geometry.exr@"),
    "RB-MAN-001": ('defaultPrim = "Bundle"', 'defaultPrim = "Nope"'),
    "RB-MAN-002": ("metersPerUnit = 1", "metersPerUnit = 0"),
    "RB-MAN-003": ("int ssUV = 2", "string ssUV = \"two\""),
    "RB-CAM-001": ('def Camera "Camera"', 'def Camera "Cam"'),
    "RB-CAM-002": ("float focalLength = 50", "float focalLength = 0"),
    "RB-CAM-003": ("int2 resolution = (8, 6)", "int2 resolution = (0, 6)"),
    "RB-LIT-002": ("float inputs:radius = 0.3", "float inputs:radius = -0.3"),
    "RB-LIT-003": ("float inputs:intensity = 10", "float inputs:intensity = -10"),
    "RB-LIT-007": ("float inputs:exposure = 0", "float inputs:exposure = 65"),
    "RB-LIT-004": ("bool inputs:normalize = 1", "bool inputs:normalize = 1\n            bool inputs:enableColorTemperature = 1"),
    "RB-LIT-005": ("( (1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0.2, 0, 2, 1) )", "( (2, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0.2, 0, 2, 1) )"),
    "RB-LIT-006": ("int relight:lightIndex = 0", "int relight:lightIndex = 3"),
    "RB-SRF-001": ("int relight:surfaceId = 2", "int relight:surfaceId = 1"),
    "RB-SRF-004": ("float relight:reflectivity = 0.5", "float relight:reflectivity = 1.5"),
    "RB-GB-003": ("int ssUV = 2", "int ssUV = 3"),
    "RB-GB-008": ('string position = "float"', 'string position = "half"'),
    "RB-VIS-005": ("int relight:mixedPages = 6", "int relight:mixedPages = 7"),
    "RB-VIS-008": ("int pageSize = 4", "int pageSize = 0"),
    "RB-LOOK-001": ("""'{"relightLook": "1.0"}'""", """'{"relightLook": "1.0", "surfaces": {"Left": {"shininess": -1}}}'"""),
    "RB-LOOK-002": ("""'{"relightLook": "1.0"}'""", """'{"relightLook": "1.0", "surfaces": {"Ceiling": {}}}'"""),
    "RB-LOOK-005": ("""'{"relightLook": "1.0"}'""", """'{"relightLook": "1.0", "relightLook": "1.0"}'"""),
    "RB-LOOK-004": ("""'{"relightLook": "1.0"}'""", """'{"relightLook": "1.0", "surfaces": {"Left": {"normalMap": "maps/a.png", "heightMap": "maps/b.png"}}}'"""),
    "RB-FEA-001": ('"visibility:paged"]', '"visibility:paged", "light:sphere"]'),
    "RB-FEA-003": ('"light:disk", ', ''),
}

EXR_CASES = {
    "RB-PKG-005": None,  # custom below
    "RB-GB-001": (GEO, _drop("T.Z")),
    "RB-GB-002": (GEO, _shrink),
    "RB-GB-004": (GEO, _nan_p),
    "RB-GB-005": (GEO, _scale_n),
    "RB-GB-006": (GEO, _scale_t),
    "RB-GB-007": (GEO, _t_is_n),
    "RB-GB-010": (UVF, _uv_half),
    "RB-SRF-002": (GEO, _undeclared_id),
    "RB-VIS-001": (TABLE, _drop("L000.page")),
    "RB-VIS-002": (TABLE, _class5),
    "RB-VIS-003": (TABLE, _index_beyond),
    "RB-VIS-004": (POOL, _extra_word),
    "RB-VIS-006": (TABLE, _unref_page),
    "RB-VIS-007": (POOL, _uniform_page),
    "RB-VIS-009": (POOL, _padding),
    "RB-BTY-001": (BEAUTY, _beauty_nan),
}
del EXR_CASES["RB-PKG-005"]


def _custom_cases() -> dict[str, Callable[[Path], Path]]:
    def pkg001(b: Path) -> Path:
        (b / "bundle.usda").unlink()
        return b

    def pkg002(b: Path) -> Path:
        (b / POOL).unlink()
        return b

    def pkg004(b: Path) -> Path:
        (b / "notes.txt").write_text("stray")
        return b

    def pkg005(b: Path) -> Path:
        data = (b / GEO).read_bytes()
        (b / GEO).write_bytes(data[: len(data) // 2])
        return b

    def pkg006(b: Path) -> Path:
        out = b.parent / "deflated.usdz"
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
            files = sorted(p.relative_to(b).as_posix() for p in b.rglob("*") if p.is_file())
            for rel in sorted(files, key=lambda r: r != "bundle.usda"):
                z.write(b / rel, rel)
        return out

    def lit001(b: Path) -> Path:
        s = (b / "bundle.usda").read_text()
        start = s.index('        def DiskLight "Disc"')
        end = s.index('    def Scope "Surfaces"')
        (b / "bundle.usda").write_text(s[:start] + "    }\n\n" + s[end:])
        return b

    def smp001(b: Path) -> Path:
        s = (b / "bundle.usda").read_text()
        i = s.index("custom double2[] relight:samples = [")
        j = s.index("]", i + 40)
        (b / "bundle.usda").write_text(s[:i] + "custom double2[] relight:samples = []" + s[j + 1:])
        return b

    def smp002(b: Path) -> Path:
        edit_text(b, "custom double2[] relight:samples = [(", "custom double2[] relight:samples = [(5, 5), (")
        return b

    def smp003(b: Path) -> Path:
        edit_text(b, "custom double2[] relight:samples = [(", "custom double2[] relight:samples = [(nan, 0), (")
        return b

    def srf003(b: Path) -> Path:
        edit_text(b, '    def Scope "Surfaces"\n    {\n',
                  '    def Scope "Surfaces"\n    {\n        def Scope "Unused"\n        {\n            custom int relight:surfaceId = 9\n            custom color3f relight:baseColor = (1, 1, 1)\n            custom float relight:reflectivity = 0\n            custom float relight:r0 = 0\n            custom float relight:shininess = 1\n        }\n\n')
        return b

    def gb009(b: Path) -> Path:
        d = minimal_bundle_data()
        d.camera.transform[2, 3] = 1.0e4  # far camera: |P| ~ 1e4 while the light is 2 units from the plane
        d.geometry.P[...] = d.geometry.P - np.float32([0, 0, 1.0e4 - 5])
        d.precision["position"] = "half"
        relight.write_bundle(b, d, overwrite=True)
        return b

    def bty002(b: Path) -> Path:
        (b / BEAUTY).unlink()
        edit_text(b, "asset beauty = @beauty/beauty.exr@\n", "")
        return b

    def look003(b: Path) -> Path:
        (b / "maps").mkdir()
        (b / "maps" / "tiles.png").write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
        edit_text(b, """'{"relightLook": "1.0"}'""", """'{"relightLook": "1.0", "surfaces": {"Left": {"normalMap": "maps/tiles.png"}}}'""")
        edit_text(b, '"light:disk", ', '"light:disk", "maps:normal", ')
        return b

    def _base_look_binds_a_map(b: Path) -> None:
        (b / "maps").mkdir()
        write_png(b / "maps" / "tiles.png", np.full((4, 4, 3), (128, 128, 255), np.uint8))
        edit_text(b, """'{"relightLook": "1.0"}'""", """'{"relightLook": "1.0", "surfaces": {"Left": {"normalMap": "maps/tiles.png"}}}'""")
        edit_text(b, '"light:disk", ', '"light:disk", "maps:normal", ')

    def pkg007(b: Path) -> Path:
        _base_look_binds_a_map(b)
        edit_text(b, "dictionary files = {", 'dictionary baseLookMaps = {\n                asset "maps/other.png" = @maps/tiles.png@\n            }\n            dictionary files = {')
        return b

    def pkg008(b: Path) -> Path:
        _base_look_binds_a_map(b)  # as a 1.1 bundle without baseLookMaps
        return b

    def vis005b(b: Path) -> Path:
        edit_exr(b, POOL, _wrong_pool_height)
        return b

    def mem001(b: Path) -> Path:
        edit_text(b, "int2 resolution = (8, 6)", "int2 resolution = (2000000, 1000000)")
        return b

    return {
        "RB-PKG-001": pkg001, "RB-PKG-002": pkg002, "RB-PKG-004": pkg004, "RB-PKG-005": pkg005,
        "RB-PKG-006": pkg006, "RB-PKG-007": pkg007, "RB-PKG-008": pkg008, "RB-LIT-001": lit001, "RB-SMP-001": smp001, "RB-SMP-002": smp002,
        "RB-SMP-003": smp003, "RB-SRF-003": srf003, "RB-GB-009": gb009, "RB-BTY-002": bty002,
        "RB-LOOK-003": look003, "RB-VIS-005": vis005b, "RB-MEM-001": mem001,
    }


CUSTOM = _custom_cases() | indirect_rule_cases()
RUNTIME_ONLY = {"RB-FEA-002", "RB-BTY-003",  # runtime refusals, not bundle defects: test_format.py, test_onnx.py
                "RB-SHD-001"}  # an image beyond float32: test_robustness.py


def test_every_rule_has_a_case() -> None:
    covered = set(TEXT_CASES) | set(EXR_CASES) | set(CUSTOM) | RUNTIME_ONLY
    assert covered == set(RULES), f"rules without a test case: {sorted(set(RULES) - covered)}"


@pytest.mark.parametrize("code", sorted(set(TEXT_CASES) | set(EXR_CASES) | set(CUSTOM)))
def test_rule_is_flagged(code: str, bundle: Path) -> None:
    target: Path = bundle
    if code in CUSTOM:
        target = CUSTOM[code](bundle)
    elif code in TEXT_CASES:
        edit_text(bundle, *TEXT_CASES[code])
    else:
        rel, fn = EXR_CASES[code]
        edit_exr(bundle, rel, fn)
    rep = relight.validate(target)
    assert code in rep.codes(), f"{code} not reported; got:\n{rep.to_text()}"
    f = next(f for f in rep.findings if f.code == code)
    assert f.severity == RULES[code].severity
    assert f.message and str(f.location)
    if RULES[code].severity == Severity.ERROR:
        assert not rep.ok
        # The reader refuses what the validator calls an error, with a coded error, never a crash.
        with pytest.raises(relight.RelightError):
            b = relight.open_bundle(target)
            b.geometry(), b.uv(), b.beauty(), b.indirect()
            for l in b.manifest.lights:
                b.visibility(l.index)
            # Deep checks (finiteness, unit vectors, ids, looks) belong to the validator only; the
            # reader still opens such bundles, so make those cases explicit here.
            if code in _VALIDATOR_ONLY:
                raise relight.RelightError(code)
    else:
        assert rep.ok, rep.to_text()


# Errors found by the validator's whole-array checks; the lazy reader does not scan for them.
_VALIDATOR_ONLY = {
    "RB-GB-004", "RB-GB-005", "RB-GB-006", "RB-GB-007", "RB-SRF-002", "RB-BTY-001", "RB-BTY-002",
    "RB-LOOK-003", "RB-FEA-003", "RB-IND-001",
}


def test_json_report(bundle: Path) -> None:
    edit_text(bundle, "float inputs:radius = 0.3", "float inputs:radius = 0")
    rep = relight.validate(bundle)
    d = json.loads(rep.to_json())
    assert d["ok"] is False
    f = next(x for x in d["findings"] if x["code"] == "RB-LIT-002")
    assert f["location"]["prim"] == "/Bundle/Lights/Disc" and f["severity"] == "error"
