"""composite:indirect (spec/indirect.md): the writer, the reader's Bundle.indirect() and every
RB-IND rule of the validator, one defect at a time on the minimal bundle."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from indirect_cases import TERMS, TERMS_LINE, indirect_of as _indirect, write_indirect_bundle
from minimal import minimal_bundle_data
from mutate import edit_exr, edit_text, read_exr
from relight import open_bundle
from relight.errors import RelightError
from relight.format import FEATURES, INDIRECT_FILE, indirect_channel
from relight.manifest import indirect_terms_text, parse_indirect_terms
from relight.model import IndirectIrradiance
from relight.reader import declared_bytes
from relight.validate import validate
from relight.writer import write_bundle


@pytest.fixture
def bundle(tmp_path: Path) -> Path:
    return write_indirect_bundle(tmp_path / "b")


def _codes(path: Path) -> list[str]:
    return [f.code for f in validate(path).findings]


def test_feature_is_known() -> None:
    assert "composite:indirect" in FEATURES


def test_round_trip_half_and_float(tmp_path: Path) -> None:
    for storage in ("half", "float"):
        data = minimal_bundle_data()
        data.indirect = _indirect(data, storage)
        p = write_bundle(tmp_path / storage, data)
        rep = validate(p)
        assert rep.ok and not rep.warnings, rep.to_text()
        b = open_bundle(p)
        m = b.manifest
        assert "composite:indirect" in m.features and "composite:delta" in m.features
        assert m.files["indirect"] == INDIRECT_FILE
        assert m.indirect_terms == TERMS
        ind = b.indirect()
        assert ind.terms == TERMS and ind.storage == storage and sorted(ind.E) == [1, 2]
        for sid, want in data.indirect.E.items():
            got = ind.E[sid]
            assert got.dtype == np.float32 and got.shape == want.shape and got.flags.c_contiguous
            # half storage: exactly the float16 rounding of what was written; float: bit for bit
            np.testing.assert_array_equal(got, want.astype(np.float16).astype(np.float32) if storage == "half" else want)
        assert declared_bytes(m)["indirect"] == 8 * 6 * 3 * 4 * 2 * 3


def test_manifest_text_and_channels(bundle: Path) -> None:
    text = (bundle / "bundle.usda").read_text()
    assert TERMS_LINE in text
    assert "@indirect/indirect.exr@" in text
    names = set(read_exr(bundle, INDIRECT_FILE))
    assert names == {indirect_channel(s, t, c) for s in (1, 2) for t in range(3) for c in "RGB"}


def test_no_indirect_means_none(tmp_path: Path) -> None:
    p = write_bundle(tmp_path / "b", minimal_bundle_data())
    b = open_bundle(p)
    assert b.indirect() is None and b.manifest.indirect_terms is None
    assert "composite:indirect" not in b.manifest.features


@pytest.mark.parametrize("text, why", [
    ("'[{}, {\"3\": 1}]'", "not a declared surface id"),
    ("'[{}, {\"1\": 0}]'", "expected an integer in 1..255"),
    ("'[{}, {\"1\": 1.5}]'", "expected an integer"),
    ("'[{}, {\"1\": true}]'", "expected an integer"),
    ("'[{}, {\"01\": 1}]'", "not a declared surface id"),
    ("'[{}, {\"1\": 1}, {\"1\": 1}]'", "repeats term 1"),
    ("'[{}, {\"1\": 1, \"1\": 2}]'", "repeats the surface id"),
    ("'{\"1\": 1}'", "expected an array"),
    ("'[[1]]'", "expected an object"),
    ("'[{}, '", "not JSON"),
    ("42", "expected a string"),
])
def test_terms_malformed(bundle: Path, text: str, why: str) -> None:
    edit_text(bundle, TERMS_LINE,
              ("int" if text == "42" else "string") + f" indirectTerms = {text}")
    rep = validate(bundle)
    f = [f for f in rep.findings if f.code == "RB-IND-002"]
    assert f and why in f[0].message, rep.to_text()
    assert f[0].location.pointer == "/customLayerData/relight/indirectTerms"


def test_terms_parser_accepts_exactly_the_writer_form() -> None:
    terms = [{}, {2: 1}, {1: 2, 2: 1}]
    assert parse_indirect_terms(indirect_terms_text(terms), {1, 2}) == (terms, None)


def test_feature_without_delta(bundle: Path) -> None:
    edit_text(bundle, '"composite:delta", ', "")
    rep = validate(bundle)
    f = [f for f in rep.findings if f.code == "RB-IND-001"]
    assert f and "composite:delta is not declared" in f[0].message, rep.to_text()


def test_feature_without_file_or_terms(bundle: Path) -> None:
    edit_text(bundle, "asset indirect = @indirect/indirect.exr@", "")
    edit_text(bundle, TERMS_LINE, "")
    rep = validate(bundle)
    f = [f for f in rep.findings if f.code == "RB-IND-001"]
    assert f and "files.indirect is missing" in f[0].message and "indirectTerms is missing" in f[0].message


def test_file_without_terms(bundle: Path) -> None:
    edit_text(bundle, TERMS_LINE, "")
    assert "RB-IND-001" in _codes(bundle)
    with pytest.raises(RelightError) as e:
        open_bundle(bundle).indirect()
    assert e.value.code == "RB-IND-001"


def test_undeclared_feature(bundle: Path) -> None:
    edit_text(bundle, '"composite:indirect", ', "")
    rep = validate(bundle)
    assert any(f.code == "RB-FEA-003" and "composite:indirect" in f.message for f in rep.findings), rep.to_text()


def test_missing_and_unreadable_file(bundle: Path) -> None:
    (bundle / INDIRECT_FILE).write_bytes(b"not an exr")
    assert "RB-PKG-005" in _codes(bundle)
    (bundle / INDIRECT_FILE).unlink()
    codes = _codes(bundle)
    assert "RB-PKG-002" in codes
    with pytest.raises(RelightError) as e:
        open_bundle(bundle).indirect()
    assert e.value.code == "RB-PKG-002"


def test_wrong_size(bundle: Path) -> None:
    edit_exr(bundle, INDIRECT_FILE, lambda ch: {k: np.ascontiguousarray(v[:-1]) for k, v in ch.items()})
    rep = validate(bundle)
    f = [f for f in rep.findings if f.code == "RB-IND-003"]
    assert f and "8x5" in f[0].message and "8x6" in f[0].message, rep.to_text()


@pytest.mark.parametrize("edit, what", [
    (lambda ch: {k: v for k, v in ch.items() if k != "E.2.1.G"}, "E.2.1.G is missing"),
    (lambda ch: {**ch, "E.1.3.R": ch["E.1.0.R"]}, "E.1.3.R is not a (surface, term)"),
    (lambda ch: {**ch, "E.7.0.R": ch["E.1.0.R"]}, "E.7.0.R is not a (surface, term)"),
    (lambda ch: {**ch, "E.1.0.B": ch["E.1.0.B"].astype(np.float32).view(np.uint32)}, "E.1.0.B is not HALF or FLOAT"),
])
def test_channels(bundle: Path, edit, what: str) -> None:
    edit_exr(bundle, INDIRECT_FILE, edit)
    rep = validate(bundle)
    f = [f for f in rep.findings if f.code == "RB-IND-004"]
    assert f and what in f[0].message, rep.to_text()


def test_other_channels_are_ignored(bundle: Path) -> None:
    edit_exr(bundle, INDIRECT_FILE, lambda ch: {**ch, "note.R": ch["E.1.0.R"]})
    assert validate(bundle).ok


@pytest.mark.parametrize("value", [-0.5, np.inf, np.nan])
def test_values_negative_or_not_finite(bundle: Path, value: float) -> None:
    def poke(ch):
        a = ch["E.1.2.G"].copy()
        a[3, 1] = value
        ch["E.1.2.G"] = a

    edit_exr(bundle, INDIRECT_FILE, poke)
    rep = validate(bundle)
    f = [f for f in rep.findings if f.code == "RB-IND-005"]
    assert f and f[0].location.channel == "E.1.2.G" and f[0].location.pixel == (1, 3), rep.to_text()
    with pytest.raises(RelightError) as e:
        open_bundle(bundle).indirect()
    assert e.value.code == "RB-IND-005"


def test_uncovered_pixels_should_be_zero(bundle: Path) -> None:
    # pixel (7, 0) lies in the minimal bundle's uncovered corner: no surface covers it
    def poke(ch):
        a = ch["E.2.0.R"].copy()
        assert a[0, 7] == 0
        a[0, 7] = 1.0
        ch["E.2.0.R"] = a

    edit_exr(bundle, INDIRECT_FILE, poke)
    rep = validate(bundle)
    f = [f for f in rep.findings if f.code == "RB-IND-006"]
    assert rep.ok and f and f[0].location.pixel == (7, 0), rep.to_text()


def test_writer_refuses_inconsistent_data(tmp_path: Path) -> None:
    data = minimal_bundle_data()
    ind = _indirect(data)
    data.indirect = IndirectIrradiance(ind.terms, {1: ind.E[1]})
    with pytest.raises(ValueError, match="expected the declared"):
        write_bundle(tmp_path / "a", data)
    data.indirect = IndirectIrradiance([{}, {3: 1}], ind.E)
    with pytest.raises(ValueError, match="not a declared surface id"):
        write_bundle(tmp_path / "b", data)
    data = minimal_bundle_data(with_beauty=False)
    data.indirect = _indirect(data)
    with pytest.raises(ValueError, match="composite:delta"):
        write_bundle(tmp_path / "c", data)


def test_terms_json_keys_are_strings(bundle: Path) -> None:
    text = (bundle / "bundle.usda").read_text()
    line = next(l for l in text.splitlines() if "indirectTerms" in l)
    assert json.loads(line.split("=", 1)[1].strip().strip("'")) == [{}, {"1": 1}, {"2": 1}]


@pytest.mark.parametrize("text", ["[" * 100_000, '{"a":', "[{}][{}]", "\ud800", '[{"1": 1e400}]',
                                  '[{"1": 99999999999999999999}]', '[{"-1": 1}]', '[{"1 ": 1}]', "", "null"])
def test_terms_parser_reports_and_never_raises(text: str) -> None:
    """Untrusted manifest text: every malformed list is a RB-IND-002 message, never an exception."""
    terms, problem = parse_indirect_terms(text, {1})
    assert terms is None and isinstance(problem, str) and problem
