"""The short fuzz run of `make test`: every atheris harness of fuzz/ for a few hundred inputs.

Each harness runs in a subprocess under libFuzzer (fuzz/run.py), seeded from the conformance
suite; the test fails on any finding: an exception outside the SDK's error types, a hang past the
per-input limit, or a memory blow-up past the RSS limit. The long campaign is the same driver with
a time budget (README.md, "Fuzzing").
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: Inputs per harness: libFuzzer first runs every seed, then mutates; 60 seeds (an even spread over
#: the conformance bundles and parts) and 300 inputs in all keep each harness to seconds.
RUNS = int(os.environ.get("RELIGHT_FUZZ_RUNS", "300"))
MAX_SEEDS = 60
HARNESSES = ("manifest", "exr", "maps", "usdz", "look")

pytestmark = pytest.mark.skipif(importlib.util.find_spec("atheris") is None,
                                reason="atheris is not installed (pip install -e '.[fuzz]'); the fuzz harnesses need it")


@pytest.mark.parametrize("harness", HARNESSES)
def test_fuzz_harness_short_run(harness: str, tmp_path: Path) -> None:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-m", "fuzz.run", "--runs", str(RUNS), "--max-seeds", str(MAX_SEEDS), "--harness", harness,
                        "--out", str(tmp_path)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    summary = json.loads((tmp_path / "summary.json").read_text())
    (res,) = summary["harnesses"]
    assert res["inputs"] >= RUNS, p.stdout + p.stderr
    tracebacks = [f.read_text() for f in (tmp_path / "findings" / harness).rglob("traceback.txt")]
    assert not res["findings"] and not res["artifacts"], p.stdout + "\n".join(tracebacks)
    assert p.returncode == 0, p.stdout + p.stderr
