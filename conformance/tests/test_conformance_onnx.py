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
