"""Regressions for the classes of defect the fuzz harnesses (fuzz/) found, one test per class.

Unpaired surrogates in paths (fuzz_look, then by hand for the base look): JSON's "\\ud800" escape
decodes to a lone surrogate, which no file name can hold; Python's os functions raise
UnicodeEncodeError (a ValueError) for it. A look's map path and a base look's map path must both
become coded findings.
"""

from __future__ import annotations

from pathlib import Path

import relight
from relight.errors import Location
from relight.look import load_look, read_map_file
from relight.manifest import asset_path_problem

from minimal import minimal_bundle_data

#: A JSON string escape that decodes to an unpaired surrogate (as written in a .json file).
SURROGATE_JSON = "\\ud800.png"


def test_look_map_path_with_unpaired_surrogate_is_a_coded_finding(tmp_path: Path) -> None:
    b = tmp_path / "b"
    relight.write_bundle(b, minimal_bundle_data())
    man = relight.open_bundle(b).manifest
    look = tmp_path / "look.json"
    look.write_text('{"relightLook": "1.0", "surfaces": {"Left": {"normalMap": "%s"}}}' % SURROGATE_JSON)
    rl = load_look(look, man)
    path = rl.surfaces["Left"].normal_map
    try:
        read_map_file(None, path, False, Location(file="look.json", pointer="/surfaces/Left/normalMap"))
    except relight.RelightError as e:
        assert e.code == "RB-LOOK-003"
        assert "surrogate" in str(e)
    else:
        raise AssertionError("a map path with an unpaired surrogate was read")


def test_base_look_map_path_with_unpaired_surrogate_is_a_coded_finding(tmp_path: Path) -> None:
    b = tmp_path / "b"
    relight.write_bundle(b, minimal_bundle_data())
    usda = b / "bundle.usda"
    text = usda.read_text()
    old = "string baseLook = '{\"relightLook\": \"1.0\"}'"
    assert old in text, "the minimal bundle's base look is written as expected"
    # In the USDA string '\\\\' is one backslash, so the JSON text holds the escape \ud800.
    new = "string baseLook = '{\"relightLook\": \"1.0\", \"surfaces\": {\"Left\": {\"normalMap\": \"%s\"}}}'" % (
        SURROGATE_JSON.replace("\\", "\\\\"))
    usda.write_text(text.replace(old, new))
    rep = relight.validate(b)  # raised UnicodeEncodeError from DirSource before the fix
    assert "RB-PKG-003" in rep.codes(), rep.to_text()
    assert asset_path_problem("\ud800.png")
