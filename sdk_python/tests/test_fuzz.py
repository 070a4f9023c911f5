"""Fuzzing: random byte flips and truncations of every file of a bundle. The reader and the
validator must never crash or hang: they return a report, open fine, or raise RelightError."""

from __future__ import annotations

import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest

import relight

from minimal import minimal_bundle_data

#: Cases per file kind. CI runs a few hundred in all; RELIGHT_FUZZ_CASES raises it locally.
CASES_PER_FILE = int(os.environ.get("RELIGHT_FUZZ_CASES", "40"))
#: A case on an 8x6 bundle takes milliseconds; 20 s means a hang, not slowness.
CASE_TIMEOUT_S = 20


class _Hang(Exception):
    pass


def _alarm(_sig, _frame):
    raise _Hang()


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("fz") / "b"
    relight.write_bundle(p, minimal_bundle_data())
    return p


def _mutate(data: bytes, rng: np.random.Generator) -> bytes:
    b = bytearray(data)
    kind = rng.integers(3)
    if kind == 0 or len(b) < 4:  # truncate
        return bytes(b[: int(rng.integers(0, max(len(b), 1)))])
    n = int(rng.integers(1, 9))
    for _ in range(n):  # flip bytes, biased to the header where parsers branch most
        i = int(rng.integers(0, min(len(b), 400) if rng.random() < 0.6 else len(b)))
        if kind == 1:
            b[i] ^= 1 << int(rng.integers(8))
        else:
            b[i] = int(rng.integers(256))
    return bytes(b)


def _exercise(path: Path) -> None:
    rep = relight.validate(path)
    assert isinstance(rep, relight.Report)
    for f in rep.findings:
        assert f.code in relight.RULES and f.message
    try:
        b = relight.open_bundle(path)
        b.geometry(), b.uv(), b.beauty()
        for l in b.manifest.lights:
            b.visibility(l.index)
    except relight.RelightError as e:
        assert e.code in relight.RULES and str(e)


FILES = ["bundle.usda", "gbuffer/geometry.exr", "gbuffer/uv.exr", "visibility/page_table.exr",
         "visibility/light_000.exr", "beauty/beauty.exr"]


@pytest.mark.parametrize("rel", FILES)
def test_fuzz_file(rel: str, pristine: Path, tmp_path: Path) -> None:
    rng = np.random.default_rng(abs(hash(rel)) % 2**32)
    original = (pristine / rel).read_bytes()
    work = tmp_path / "b"
    shutil.copytree(pristine, work)
    old = signal.signal(signal.SIGALRM, _alarm)
    try:
        for case in range(CASES_PER_FILE):
            (work / rel).write_bytes(_mutate(original, rng))
            signal.alarm(CASE_TIMEOUT_S)
            try:
                _exercise(work)
            except _Hang:
                pytest.fail(f"{rel} case {case}: reader hung for more than {CASE_TIMEOUT_S} s")
            except relight.RelightError:
                raise
            except Exception as e:  # anything but RelightError escaping is a defect
                pytest.fail(f"{rel} case {case}: {type(e).__name__}: {e}")
            finally:
                signal.alarm(0)
    finally:
        signal.signal(signal.SIGALRM, old)


def test_fuzz_usdz(pristine: Path, tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    z = relight.pack(pristine, tmp_path / "b.usdz")
    original = z.read_bytes()
    for case in range(CASES_PER_FILE):
        z.write_bytes(_mutate(original, rng))
        try:
            _exercise(z)
        except Exception as e:
            pytest.fail(f"usdz case {case}: {type(e).__name__}: {e}")
