"""The runner: the oracle runtime passes every case; deliberately broken runtimes fail exactly the
cases that target their bug; crashes, hangs, silent or traceback refusals, refusals that name no
rule or the wrong rule, NaN, HALF and wrongly sized outputs are judged as the protocol says; the
report names the case, the error and the pixel, and for reject cases the accepted and given ids."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from relight_conformance.cli import add_commands
from relight_conformance.runner import SuiteResult, load_cases, run_suite

from broken_runtime import MISNAMED

ORACLE = [sys.executable, "-m", "relight_conformance.oracle_runtime"]
BROKEN = [sys.executable, str(Path(__file__).with_name("broken_runtime.py"))]


def _broken(bug: str) -> list[str]:
    return BROKEN + ["--bug", bug]


def _outcome(suite: SuiteResult) -> dict[str, bool]:
    return {r.case.id: r.passed for r in suite.results}


@pytest.fixture(scope="module")
def oracle_suite(tmp_path_factory) -> tuple[SuiteResult, Path]:
    report = tmp_path_factory.mktemp("report")
    return run_suite(ORACLE, report_dir=report), report


def test_oracle_runtime_passes_every_case(oracle_suite) -> None:
    suite, _ = oracle_suite
    _, cases = load_cases()
    assert len(suite.results) == len(cases)
    assert suite.failures == [], [(r.case.id, r.reason) for r in suite.failures]
    for r in suite.results:
        if r.case.expect == "image":
            assert r.comparison.error == 0.0, r.case.id  # the same float64 oracle wrote both, as float32


def test_report_has_pages_images_and_summary(oracle_suite) -> None:
    suite, report = oracle_suite
    md = (report / "report.md").read_text()
    html = (report / "index.html").read_text()
    assert "verdict: **PASS**" in md and "## Summary by feature" in md
    for g in suite.by_group():
        assert f"| {g} |" in md and f"id='{g}'" in html
    for r in suite.results:
        if r.case.expect == "image":
            stem = r.case.id.replace("/", "__")
            for kind in ("expected", "actual", "difference"):
                assert (report / "img" / f"{stem}.{kind}.png").stat().st_size > 0
                assert f"img/{stem}.{kind}.png" in html
    res = json.loads((report / "results.json").read_text())
    assert res["passed"] and len(res["cases"]) == len(suite.results)


def test_a_usdz_bundle_gives_the_image_of_its_directory_form(oracle_suite) -> None:
    """The runner passes a .usdz as BUNDLE; its expected image is its directory twin's, bit for bit."""
    from relight_conformance import cases as C
    from relight_conformance.build import DEFAULT_CASES_DIR

    results = {r.case.id: r for r in oracle_suite[0].results}
    packed = [s for s in C.CASES if C.BUNDLES[s.bundle].packed]
    assert packed, "no case runs a .usdz bundle"
    for s in packed:
        assert s.bundle.endswith(".usdz") and results[s.id].passed
        assert results[s.id].command[len(ORACLE)] == str(DEFAULT_CASES_DIR / "bundles" / s.bundle)
        twins = [t for t in C.CASES if t.bundle == C.BUNDLES[s.bundle].base and (t.look, t.mode) == (s.look, s.mode)]
        assert twins, f"{s.id}: no case runs its directory form"
        for t in twins:
            assert results[s.id].expected is not None and np.array_equal(results[s.id].expected, results[t.id].expected)


def test_report_shows_accepted_and_given_rule_ids(oracle_suite) -> None:
    suite, report = oracle_suite
    md = (report / "report.md").read_text()
    html = (report / "index.html").read_text()
    by_id = {c["id"]: c for c in json.loads((report / "results.json").read_text())["cases"]}
    rejects = [r for r in suite.results if r.case.expect == "reject"]
    assert rejects and "## Refusals" in md
    for r in rejects:
        assert r.refused_with in r.case.rules, (r.case.id, r.refused_with)
        assert f"| {r.case.id} | {', '.join(r.case.rules)} | {r.refused_with} | pass |" in md
        assert f"refused with: <b>{r.refused_with}</b>" in html
        assert by_id[r.case.id]["accepts"] == r.case.rules and by_id[r.case.id]["refusedWith"] == r.refused_with


def test_a_refusal_that_names_no_rule_fails_every_negative_case() -> None:
    """The shell stub that prints "nope" and exits 3 (it passed every negative case before refusals
    had to name their rule)."""
    suite = run_suite(["sh", "-c", "echo nope >&2; exit 3", "nope"], filters=["negative/*"])
    assert suite.results and not any(_outcome(suite).values())
    assert all(r.reason.startswith("exit 3 without a refusal line") and r.reason.endswith(": nope")
               for r in suite.results), {r.reason for r in suite.results}


def test_a_wrong_rule_id_fails_exactly_the_affected_cases(oracle_suite) -> None:
    """A runtime that names RB-GB-004 where the oracle names RB-GB-005 fails the cases refused for
    RB-GB-005 that do not also accept RB-GB-004, and no other case."""
    wrong, said = MISNAMED
    affected = {r.case.id for r in oracle_suite[0].results
                if r.case.expect == "reject" and r.refused_with == wrong and said not in r.case.rules}
    assert affected, f"no negative case is refused with {wrong}: the test checks nothing"
    suite = run_suite(_broken("misnamed-rule"), filters=["negative/*"])
    out = _outcome(suite)
    assert {c for c, ok in out.items() if not ok} == affected
    for r in suite.results:
        if r.case.id in affected:
            assert r.refused_with == said and f"refused with {said}, case accepts {', '.join(r.case.rules)}" in r.reason


@pytest.mark.parametrize("stderr, passes", [
    ("RB-CAM-001: stub: no camera", True),
    ("Warning: a library's diagnostic comes first\nRB-CAM-001: stub: no camera", True),  # first *refusal* line
    ("RB-CAM-001: stub: no camera\nRB-PKG-002: stub: also this", True),
    ("RB-PKG-002: stub: some other rule\nRB-CAM-001: stub: no camera", False),  # the first refusal line counts
    ("ERROR RB-CAM-001: the id is not at the start of the line", False),
    ("RB-CAM-001 no colon after the id", False),
])
def test_the_refusal_line(tmp_path: Path, stderr: str, passes: bool) -> None:
    script = tmp_path / "refuse.py"
    script.write_text(f"import sys\nprint({stderr!r}, file=sys.stderr)\nsys.exit(1)\n")
    r = run_suite([sys.executable, str(script)], filters=["negative/no-camera"]).results[0]
    assert r.passed == passes, r.reason


def test_double_cosine_is_caught(tmp_path: Path) -> None:
    """The seed's eqs 4.2-4.4 (receiver cosine squared) fail every lit case, with the error located."""
    suite = run_suite(_broken("double-cosine"), filters=["lights/*", "materials/*", "extremes/grazing-*"],
                      report_dir=tmp_path)
    assert suite.results and not any(_outcome(suite).values())
    r = suite.results[0]
    assert r.comparison.pixel is not None and r.comparison.error > 0.1
    md = (tmp_path / "report.md").read_text()
    assert "## Failures" in md and f"**{r.case.id}**" in md and "largest error at pixel" in md


def test_seed_normal_decoding_is_caught() -> None:
    out = _outcome(run_suite(_broken("seed-normal-decode"), filters=["maps/*"]))
    assert not out["maps/flat-png8-is-noop"] and not out["maps/normal-png8-rgba"]
    assert out["maps/none"] and out["maps/normal-exr-float"]  # no 8-bit map there: unaffected


def test_two_sided_lights_are_caught() -> None:
    out = _outcome(run_suite(_broken("two-sided-lights"), filters=["extremes/lights-behind", "lights/disc"]))
    assert out == {"lights/disc": True, "extremes/lights-behind": False}


def test_world_space_half_positions_fail_far_from_the_origin() -> None:
    """Storing positions in world space (the seed) breaks the scene 1e4 units away."""
    suite = run_suite(_broken("half-world-positions"), filters=["extremes/far-from-origin"])
    assert not suite.passed and suite.results[0].comparison.error > 0.05


def test_premultiplying_png_loader_is_caught() -> None:
    """A loader that premultiplies RGBA colour by alpha (relight.maps did, until fixed); the spec ignores alpha."""
    out = _outcome(run_suite(_broken("sdk-png-loader"), filters=["maps/normal-png8-rgba", "maps/normal-png16"]))
    assert out == {"maps/normal-png8-rgba": False, "maps/normal-png16": True}


def test_accepting_invalid_bundles_is_caught() -> None:
    suite = run_suite(_broken("no-validation"), filters=["negative/nan-position", "negative/normals-not-unit",
                                                          "negative/undeclared-feature", "negative/look-not-json"])
    out = _outcome(suite)
    assert out == {"negative/look-not-json": True, "negative/undeclared-feature": False,
                   "negative/nan-position": False, "negative/normals-not-unit": False}
    reasons = {r.case.id: r.reason for r in suite.results}
    assert "accepted an invalid case" in reasons["negative/normals-not-unit"]
    assert "accepted an invalid case" in reasons["negative/nan-position"]


@pytest.mark.parametrize("bug, case, why", [
    ("nan-pixel", "lights/disc", "non-finite values"),
    ("half-output", "lights/disc", "> tolerance"),
    ("wrong-size", "lights/disc", "output is 15x12, expected 16x12"),
    ("traceback", "negative/look-unknown-surface", "unhandled exception"),
    ("silent-refusal", "negative/look-unknown-surface", "without a message"),
])
def test_protocol_violations_fail(bug: str, case: str, why: str) -> None:
    r = run_suite(_broken(bug), filters=[case]).results[0]
    assert not r.passed and why in r.reason, r.reason


def test_crash_is_a_failure_even_for_a_reject_case() -> None:
    crash = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"]
    suite = run_suite(crash, filters=["lights/disc", "negative/no-camera"])
    assert [r.reason for r in suite.results] == ["crashed: killed by signal SIGSEGV"] * 2


def test_hang_times_out() -> None:
    hang = [sys.executable, "-c", "import time; time.sleep(60)"]
    r = run_suite(hang, filters=["negative/no-camera"], timeout=1.0).results[0]
    assert not r.passed and r.reason == "timed out after 1 s" and r.seconds < 30


def test_image_for_an_invalid_case_is_a_failure(tmp_path: Path) -> None:
    """A runtime that writes an output and exits non-zero on an invalid case still fails it."""
    script = tmp_path / "writes_then_fails.py"
    script.write_text("import sys\nout = sys.argv[sys.argv.index('-o') + 1]\nopen(out, 'wb').write(b'x')\n"
                      "print('refused', file=sys.stderr)\nsys.exit(1)\n")
    r = run_suite([sys.executable, str(script)], filters=["negative/no-camera"]).results[0]
    assert not r.passed and "wrote" in r.reason


def test_cli_run_and_list(tmp_path: Path, capsys) -> None:
    import argparse

    p = argparse.ArgumentParser()
    add_commands(p.add_subparsers(dest="cmd"))
    a = p.parse_args(["conformance", "list", "--filter", "extremes/*"])
    assert a.fn(a) == 0
    listed = capsys.readouterr().out.splitlines()
    assert listed and all(l.startswith("extremes/") for l in listed)
    runtime = " ".join(_broken("double-cosine"))
    a = p.parse_args(["conformance", "run", "--runtime", runtime, "--filter", "lights/disc", "--report", str(tmp_path)])
    assert a.fn(a) == 1  # a failing case makes the exit status non-zero
    out = capsys.readouterr().out
    assert "FAILED lights/disc: error" in out and "largest error at pixel" in out
    a = p.parse_args(["conformance", "run", "--runtime", " ".join(ORACLE), "--filter", "lights/disc"])
    assert a.fn(a) == 0


def test_no_matching_case_is_an_error() -> None:
    with pytest.raises(ValueError, match="no case matches"):
        run_suite(ORACLE, filters=["no/such/case"])
