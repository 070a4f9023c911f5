"""The ONNX runtime (`relight render --backend onnx`, the exported graph on onnxruntime's CPU
provider) must pass every conformance case, like the torch renderer."""

from __future__ import annotations

import sys
from pathlib import Path

from relight_conformance.runner import run_suite

RENDER_ONNX = [sys.executable, "-m", "relight.cli", "render", "--backend", "onnx", "--device", "cpu", "-q"]


def test_onnx_runtime_passes_the_suite(tmp_path: Path) -> None:
    suite = run_suite(RENDER_ONNX, report_dir=tmp_path / "report")
    failures = [f"{r.case.id}: {r.reason}" for r in suite.failures]
    assert len(suite.results) >= 70
    assert not failures, f"{len(failures)} of {len(suite.results)} cases fail (report: {tmp_path}/report/index.html):\n" \
        + "\n".join(failures)


def test_onnx_runtime_passes_the_analytic_cases(tmp_path: Path) -> None:
    """spec/analytic.md requests (relight render --backend onnx --estimator analytic [--prefilter]
    [--shading-rate K]): the ONNX runtime implements every option, so every case runs and passes."""
    suite = run_suite(RENDER_ONNX, filters=["analytic/*"], report_dir=tmp_path / "report")
    assert suite.results, "no analytic/* cases in the suite"
    assert not suite.failures, "\n".join(f"{r.case.id}: {r.reason}" for r in suite.failures)
    assert not suite.skipped, [f"{r.case.id}: {r.reason}" for r in suite.skipped]
    assert any(r.case.estimator == "analytic" and r.case.prefilter for r in suite.results)
    assert any(r.case.estimator == "mc" and r.case.prefilter for r in suite.results)
    assert any(r.case.estimator == "mc" and r.case.shading_rate for r in suite.results)
