"""The torch renderer (`relight render`, spec runtime protocol) must pass every conformance case.

Runs the whole suite against ``relight render --device cpu`` and fails with the list of failing
cases, their largest error and its pixel; the HTML report is written to the test's temp folder."""

from __future__ import annotations

import sys
from pathlib import Path

from relight_conformance.runner import run_suite

RENDER = [sys.executable, "-m", "relight.cli", "render", "--device", "cpu"]


def test_relight_render_passes_the_suite(tmp_path: Path) -> None:
    suite = run_suite(RENDER, report_dir=tmp_path / "report")
    failures = [f"{r.case.id}: {r.reason}" for r in suite.failures]
    assert not failures, f"{len(failures)} of {len(suite.results)} cases fail (report: {tmp_path}/report/index.html):\n" \
        + "\n".join(failures)
