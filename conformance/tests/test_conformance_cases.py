"""The checked-in suite (conformance/cases): complete, consistent with its recipes and the spec, small,
and covering every feature the issue lists — checked from the data, not from the case names."""

from __future__ import annotations

import json
import math
import re
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

import relight
from relight.codes import RULES, Severity
from relight.errors import RelightError
from relight.exrio import parse_header

from relight_conformance import cases as C
from relight_conformance import oracle
from relight_conformance.build import DEFAULT_CASES_DIR
from relight_conformance.oracle_runtime import run as oracle_run
from relight_conformance.runner import load_cases, read_rgb_exr

SPEC = Path(__file__).resolve().parents[2] / "spec"
#: The issue's budget for checked-in data is ~20 MB; the suite aims far below it.
MAX_SUITE_BYTES = 5_000_000


@lru_cache(maxsize=None)
def _manifest() -> dict:
    return json.loads((DEFAULT_CASES_DIR / "manifest.json").read_text())


def _images() -> list[dict]:
    return [c for c in _manifest()["cases"] if c["expect"] == "image"]


@lru_cache(maxsize=None)
def _bundle(rel: str) -> relight.Bundle:
    return relight.open_bundle(DEFAULT_CASES_DIR / rel)


def _slug(heading: str) -> str:
    """GitHub's heading anchor: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(doc: str) -> set[str]:
    text = (SPEC / doc).read_text()
    return {_slug(m.group(1)) for m in re.finditer(r"^#{1,6} (.+)$", text, re.M)}


def test_manifest_matches_recipes() -> None:
    """The checked-in manifest lists exactly the cases of relight_conformance.cases (rebuild if not)."""
    assert [c["id"] for c in _manifest()["cases"]] == [s.id for s in C.CASES]


def test_every_case_is_complete() -> None:
    _, cases = load_cases()
    for c in cases:
        assert c.group in C.GROUPS, c.id
        assert c.description and c.spec, c.id
        assert (c.bundle.is_dir() or c.bundle.suffix == ".usdz" and c.bundle.is_file()) and c.look.is_file(), c.id
        assert c.mode in ("direct", "delta"), c.id
        if c.expect == "image":
            assert c.expected.is_file() and c.tolerance_reason, c.id
        else:
            assert c.expect == "reject" and c.rules, c.id


def test_spec_references_exist() -> None:
    """Every reference is a registered rule id or an existing heading anchor of a spec document."""
    anchors = {d: _anchors(d) for d in ("README.md", "bundle.md", "shading.md", "look.md", "analytic.md", "indirect.md")}
    for c in _manifest()["cases"]:
        for ref in c["spec"]:
            if ref.startswith("RB-"):
                assert ref in RULES, (c["id"], ref)
            else:
                doc, _, anchor = ref.partition("#")
                assert anchor in anchors[doc], (c["id"], ref)
        for r in c.get("rules", []):
            assert r in RULES, (c["id"], r)


def test_every_shading_section_is_checked() -> None:
    """§2-§13 and §15 of shading.md (the definition of the image) each have at least one case."""
    refs = {r.split("#")[1] for c in _manifest()["cases"] for r in c["spec"] if r.startswith("shading.md#")}
    numbered = {a for a in _anchors("shading.md") if re.match(r"^\d+-", a)}
    wanted = {a for a in numbered if int(a.split("-")[0]) in set(range(3, 14)) | {15}}
    assert wanted - refs == set()


def test_suite_is_small() -> None:
    total = sum(p.stat().st_size for p in DEFAULT_CASES_DIR.rglob("*") if p.is_file())
    assert total < MAX_SUITE_BYTES, total


def test_tolerances_hold_for_float32_with_margin() -> None:
    for c in _images():
        assert c["tolerance"] == C.TOLERANCES[c["toleranceName"]][0], c["id"]
        if c["tolerance"] == 0:
            assert c["float32Error"] == 0, c["id"]
        else:
            assert c["float32Error"] * C.TOLERANCE_MARGIN <= c["tolerance"], c["id"]


def test_features_are_all_covered() -> None:
    """The valid bundles together declare every 1.0 feature, light shape and composite mode."""
    feats = set().union(*(_bundle(c["bundle"]).manifest.features for c in _images()))
    assert feats == set(relight.FEATURES)
    assert {c["mode"] for c in _images()} == {"direct", "delta"}
    assert max(len(_bundle(c["bundle"]).manifest.lights) for c in _images()) >= 3


def test_page_classes_are_all_covered() -> None:
    """All three classes occur, each also for a page with covered subsamples (a real umbra)."""
    seen = set()
    for c in _images():
        b = _bundle(c["bundle"])
        m = b.manifest
        cov = b.geometry().surface_id != 0
        p = m.page_size
        for l in m.lights:
            v = b.visibility(l.index)
            for py, px in np.ndindex(v.page_class.shape):
                if cov[py * p:(py + 1) * p, px * p:(px + 1) * p].any():
                    seen.add(int(v.page_class[py, px]))
    assert seen == {0, 1, 2}


def test_precisions_factors_and_sizes_are_covered() -> None:
    prec = {(k, v) for c in _images() for k, v in _bundle(c["bundle"]).manifest.precision.items() if k != "uv"}
    assert prec == {(k, v) for k in ("position", "normal", "tangent") for v in ("float", "half")}
    ss = {(m.ss_geometry, m.ss_uv) for m in (_bundle(c["bundle"]).manifest for c in _images())}
    assert any(a == b > 1 for a, b in ss) and any(a < b for a, b in ss) and any(a > b for a, b in ss)
    assert any(a == 16 or b == 16 for a, b in ss)
    ragged = [m for m in (_bundle(c["bundle"]).manifest for c in _images())
              if (m.width * m.ss_geometry) % m.page_size and (m.height * m.ss_geometry) % m.page_size]
    assert ragged
    assert any(m.resolution == (1, 1) for m in (_bundle(c["bundle"]).manifest for c in _images()))
    counts = {l.num_samples for c in _images() for l in _bundle(c["bundle"]).manifest.lights}
    assert 1 in counts and 4096 in counts


def _map_kinds() -> set[tuple[str, str, str]]:
    """(normal|height, png|exr, stored type) of every map an image case binds."""
    out = set()
    for c in _images():
        b = _bundle(c["bundle"])
        looks = [oracle.load_look_file(str(DEFAULT_CASES_DIR / c["look"]), b.manifest)]
        if c["mode"] == "delta":
            looks.append(oracle.base_look(b))
        for look in looks:
            for e in look.surfaces.values():
                for binding, kind in ((e.normal_map, "normal"), (e.height_map, "height")):
                    if binding is None:
                        continue
                    data = b.read_file(binding.path) if binding.in_bundle else Path(binding.path).read_bytes()
                    if binding.path.endswith(".exr"):
                        out.add((kind, "exr", sorted(set(parse_header(data).channels.values()))[0]))
                    else:
                        px = oracle.read_png(data, binding.path)
                        out.add((kind, "png", f"{px.dtype}x{px.shape[2]}"))
    return out


def test_map_encodings_are_covered() -> None:
    kinds = _map_kinds()
    for want in [("normal", "png", "uint8x3"), ("normal", "png", "uint8x4"), ("normal", "png", "uint16x3"),
                 ("normal", "exr", "float"), ("normal", "exr", "half"), ("height", "png", "uint8x1"),
                 ("height", "png", "uint16x3"), ("height", "exr", "float")]:
        assert want in kinds, (want, kinds)


def _case(case_id: str) -> dict:
    return next(c for c in _manifest()["cases"] if c["id"] == case_id)


def test_extreme_cases_are_what_they_claim() -> None:
    def lights(cid: str):
        return _bundle(_case(cid)["bundle"]).manifest.lights

    assert lights("extremes/tiny-light")[0].radius == pytest.approx(1e-5)
    assert lights("extremes/huge-light")[0].radius == pytest.approx(1e4)
    for cid in ("extremes/light-touching-parallel", "extremes/light-touching-edge"):
        b = _bundle(_case(cid)["bundle"])
        m = b.manifest
        ys = oracle.light_setup(m.lights[0], (1, 1, 1), 1, m.camera.position).y
        # the light's lowest point is 2e-4 above the floor y = 0 (1e-4 of the scene size ~2)
        low = min(float((m.lights[0].transform @ np.array([*s, 0, 1]))[1]) for s in m.lights[0].samples)
        assert 2e-4 <= low < 0.02 and np.isfinite(ys).all()
    b = _bundle(_case("extremes/tangent-near-normal")["bundle"])
    g = b.geometry()
    cov = g.surface_id != 0
    ndt = np.abs((g.N * g.T).sum(-1))[cov]
    assert 0.998 < ndt.max() <= 0.999
    far = _bundle(_case("extremes/far-from-origin")["bundle"]).manifest
    assert np.linalg.norm(far.camera.position) > 9000 and far.precision["position"] == "half"
    assert _bundle(_case("extremes/samples-4096")["bundle"]).visibility(0).pool.shape[-1] == 128


def test_far_scene_renders_like_the_near_scene() -> None:
    """Camera-relative storage makes the scene 1e4 units away store the same half-precision numbers
    and give the same image as the scene at the origin (world positions in half would be quantised
    to steps of 8 units there)."""
    near = read_rgb_exr(DEFAULT_CASES_DIR / _case("precision/all-half")["expected"])
    far = read_rgb_exr(DEFAULT_CASES_DIR / _case("extremes/far-from-origin")["expected"])
    assert np.abs(far - near).max() <= 1e-6 * np.abs(near).max()
    pn = _bundle(_case("precision/all-half")["bundle"]).geometry().P
    pf = _bundle(_case("extremes/far-from-origin")["bundle"]).geometry().P
    assert np.array_equal(pn, pf)
    assert float(np.spacing(np.float16(10000.0))) == 8.0


def test_flat_map_is_a_no_op() -> None:
    """The flat 8-bit map gives the image of no map at all (to float64 rounding)."""
    c = _case("maps/flat-png8-is-noop")
    b = _bundle(c["bundle"])
    none = oracle.render(b, oracle.load_look_file(str(DEFAULT_CASES_DIR / "looks/flat8-none.json"), b.manifest),
                         "direct")
    flat = read_rgb_exr(DEFAULT_CASES_DIR / c["expected"])
    assert np.abs(flat - none).max() <= 1e-6 * np.abs(none).max()


def test_delta_identity_is_the_beauty() -> None:
    c = _case("composite/delta-identity")
    beauty = _bundle(c["bundle"]).beauty()
    assert np.array_equal(read_rgb_exr(DEFAULT_CASES_DIR / c["expected"]), beauty.astype(np.float64))


def test_indirect_identity_is_the_beauty() -> None:
    c = _case("composite/indirect-identity")
    beauty = _bundle(c["bundle"]).beauty()
    assert "composite:indirect" in _bundle(c["bundle"]).manifest.features
    assert np.array_equal(read_rgb_exr(DEFAULT_CASES_DIR / c["expected"]), beauty.astype(np.float64))


def test_indirect_cases_need_the_indirect_term() -> None:
    """Each composite/indirect case with a changed look: Dind moves the image by far more than the
    tolerance, so a runtime that leaves it out (spec 1.0's delta) fails the case."""
    ids = [c for c in _images() if c["id"].startswith("composite/indirect-") and c["id"] != "composite/indirect-identity"]
    assert len(ids) >= 5
    for c in ids:
        b = _bundle(c["bundle"])
        look = oracle.load_look_file(str(DEFAULT_CASES_DIR / c["look"]), b.manifest)
        dind = oracle.indirect_image(b, oracle.load_inputs(b), look, oracle.base_look(b))
        moved = np.abs(dind).max() / max(c["peak"], C.REFERENCE_FLOOR)
        assert moved > 100 * c["tolerance"], (c["id"], moved)


@lru_cache(maxsize=None)
def _refusals() -> dict[str, tuple[frozenset[str], str | None]]:
    """Reject case id -> (error codes the validator finds in its bundle, the code the oracle
    runtime refuses it with; None for a refusal without a code)."""
    out = {}
    for c in _manifest()["cases"]:
        if c["expect"] != "reject":
            continue
        codes = frozenset(f.code for f in relight.validate(DEFAULT_CASES_DIR / c["bundle"]).errors)
        try:
            oracle_run(str(DEFAULT_CASES_DIR / c["bundle"]), str(DEFAULT_CASES_DIR / c["look"]), c["mode"])
        except RelightError as e:
            out[c["id"]] = (codes, e.code)
        except ValueError:
            out[c["id"]] = (codes, None)
        else:
            raise AssertionError(f"{c['id']}: the oracle runtime accepted it")
    return out


def test_negative_bundles_break_the_stated_rule() -> None:
    """Every error the validator finds in a reject case's bundle is one of the case's rules (the
    list is complete); a case on a valid bundle has its defect in the look or the mode. The oracle
    runtime refuses every reject case naming one of its rules."""
    for c in _manifest()["cases"]:
        if c["expect"] != "reject":
            continue
        codes, oracle_code = _refusals()[c["id"]]
        assert codes <= set(c["rules"]), (c["id"], sorted(codes), c["rules"])
        if not codes:  # a valid bundle: the defect is in the look or the mode
            assert c["look"] != "looks/empty.json" or c["mode"] == "delta", c["id"]
        assert oracle_code in c["rules"], (c["id"], oracle_code, c["rules"])


def test_coverage_lists_every_rule() -> None:
    text = (DEFAULT_CASES_DIR / "coverage.md").read_text()
    rows = {m.group(1) for m in re.finditer(r"^\| `(RB-[A-Z]+-\d{3})` \|", text, re.M)}
    assert rows == set(RULES)


def test_every_error_rule_has_a_reject_case() -> None:
    """Each error rule of the registry is broken by a reject case that lists it and in which the
    validator finds it or the oracle runtime refuses with it — except the rules of
    cases.NO_REJECT_CASE, each with its reason, which no case may break (or the exemption is stale)."""
    shown: dict[str, list[str]] = {}
    for c in _manifest()["cases"]:
        if c["expect"] == "reject":
            codes, oracle_code = _refusals()[c["id"]]
            for r in set(c["rules"]) & (codes | {oracle_code}):
                shown.setdefault(r, []).append(c["id"])
    errors = {code for code, r in RULES.items() if r.severity == Severity.ERROR}
    assert sorted(errors - set(shown) - set(C.NO_REJECT_CASE)) == []
    for code, why in C.NO_REJECT_CASE.items():
        assert code in errors and len(why) > 40, code
        assert code not in shown, (code, shown.get(code))


def test_half_rounding_of_case_data_is_as_declared() -> None:
    """Sanity of the writer path the cases rely on: a half-declared channel holds half values."""
    b = _bundle(_case("precision/all-half")["bundle"])
    P = b.geometry().P
    assert np.array_equal(P, P.astype(np.float16).astype(np.float32))
    assert math.isfinite(float(np.abs(P).max()))
