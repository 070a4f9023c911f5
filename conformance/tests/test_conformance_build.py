"""`python -m relight_conformance.build` is deterministic: rebuilding from the recipes reproduces the
checked-in suite — expected images bit for bit, bundles and looks with identical content."""

from __future__ import annotations

import importlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from relight.exrio import parse_header, read_channels

import relight_conformance
from relight_conformance import oracle
from relight_conformance.build import DEFAULT_CASES_DIR, MANIFEST, STOP_AT_ENV, build, staging_folders


def _exr(path: Path) -> dict[str, np.ndarray]:
    data = path.read_bytes()
    return read_channels(data, parse_header(data))


def _same_file(a: Path, b: Path) -> str | None:
    """None when equal in content; otherwise why not. EXR and PNG compare decoded pixels (their
    compressed bytes may legitimately differ between library versions)."""
    if a.suffix == ".exr":
        try:
            ca, cb = _exr(a), _exr(b)
        except ValueError:  # the deliberately truncated G-buffer: compare bytes
            return None if a.read_bytes() == b.read_bytes() else "bytes differ"
        if set(ca) != set(cb):
            return f"channels {sorted(ca)} != {sorted(cb)}"
        for k in ca:
            if ca[k].dtype != cb[k].dtype or not np.array_equal(ca[k], cb[k], equal_nan=ca[k].dtype.kind == "f"):
                return f"channel {k} differs"
        return None
    if a.suffix == ".png":
        try:
            pa, pb = oracle.read_png(a.read_bytes(), a.name), oracle.read_png(b.read_bytes(), b.name)
        except ValueError:  # the deliberately corrupt map: compare bytes
            return None if a.read_bytes() == b.read_bytes() else "bytes differ"
        return None if pa.dtype == pb.dtype and np.array_equal(pa, pb) else "pixels differ"
    if a.suffix == ".usdz":
        return _same_usdz(a, b)
    return None if a.read_bytes() == b.read_bytes() else "bytes differ"


def _same_usdz(a: Path, b: Path) -> str | None:
    """A packed bundle: the same members in the same order, each equal as _same_file judges it."""
    with zipfile.ZipFile(a) as za, zipfile.ZipFile(b) as zb, tempfile.TemporaryDirectory() as tmp:
        if za.namelist() != zb.namelist():
            return f"members {za.namelist()} != {zb.namelist()}"
        for name in za.namelist():
            pa, pb = Path(za.extract(name, Path(tmp, "a"))), Path(zb.extract(name, Path(tmp, "b")))
            if why := _same_file(pa, pb):
                return f"member {name}: {why}"
    return None


def test_rebuild_reproduces_the_checked_in_suite(tmp_path: Path) -> None:
    out = tmp_path / "cases"
    build(out, progress=False)
    mine = {p.relative_to(out) for p in out.rglob("*") if p.is_file()}
    theirs = {p.relative_to(DEFAULT_CASES_DIR) for p in DEFAULT_CASES_DIR.rglob("*") if p.is_file()}
    assert mine == theirs, (sorted(mine - theirs)[:10], sorted(theirs - mine)[:10])
    diffs = {str(rel): why for rel in sorted(mine) if (why := _same_file(out / rel, DEFAULT_CASES_DIR / rel))}
    assert diffs == {}


# -- a killed build leaves the previous suite ---------------------------------------------------

#: The suite before the killed build: a reject case and a 1x1 image (cheap to build); the killed
#: build adds a third case, so its suite differs from the previous one.
_BEFORE = ["negative/no-camera", "extremes/one-pixel"]
_AFTER = _BEFORE + ["negative/version-too-new"]
#: Seconds a build of _AFTER may take to reach a checkpoint on a loaded 2-core machine (it takes ~5).
_CHECKPOINT_TIMEOUT = 300
_NOT_OWNED = "NOTES.txt"
#: the builder module (the package's lazy ``build`` attribute is the function)
B = importlib.import_module("relight_conformance.build")


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _kill_build_at(cases: Path, checkpoint: str, fallback: bool = False) -> None:
    """Build _AFTER into ``cases`` in a subprocess that stops itself at ``checkpoint``, then SIGKILL it.
    ``fallback``: the build swaps with two renames (as where renameat2 is missing)."""
    code = ("import importlib, sys\nB = importlib.import_module('relight_conformance.build')\n"
            + ("B._exchange = lambda a, b: False\n" if fallback else "")
            + "B.build(sys.argv[1], progress=False, only=sys.argv[2:])\n")
    env = {**os.environ, STOP_AT_ENV: checkpoint, "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(Path(relight_conformance.__file__).parents[1]),
                                          os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", code, str(cases), *_AFTER], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + _CHECKPOINT_TIMEOUT
    while True:
        pid, status = os.waitpid(proc.pid, os.WUNTRACED | os.WNOHANG)
        if pid:
            break
        if time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            raise AssertionError(f"the build did not reach checkpoint {checkpoint!r} in {_CHECKPOINT_TIMEOUT} s")
        time.sleep(0.05)
    if not os.WIFSTOPPED(status):
        raise AssertionError(f"the build ended (wait status {status}) before checkpoint {checkpoint!r}: "
                             f"{proc.stderr.read().decode(errors='replace')[-2000:]}")
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL
    proc.stderr.close()


def _previous_suite(tmp_path: Path) -> tuple[Path, dict[str, bytes]]:
    cases = tmp_path / "cases"
    build(cases, progress=False, only=_BEFORE)
    (cases / _NOT_OWNED).write_text("not the builder's: carried over by every build\n")
    return cases, _tree(cases)


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs POSIX job-control signals")
@pytest.mark.parametrize("checkpoint", ["bundles", "cases", "swap"])
def test_a_killed_build_leaves_the_previous_suite(tmp_path: Path, checkpoint: str) -> None:
    cases, before = _previous_suite(tmp_path)
    _kill_build_at(cases, checkpoint)
    assert _tree(cases) == before
    assert staging_folders(cases), "the kill should have left the staging folder behind"
    m = build(cases, progress=False, only=_AFTER)  # the next run cleans up and completes
    assert sorted(c["id"] for c in m["cases"]) == sorted(_AFTER)
    assert staging_folders(cases) == []
    assert (cases / _NOT_OWNED).read_bytes() == before[_NOT_OWNED]


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs POSIX job-control signals")
def test_a_build_killed_after_the_swap_leaves_the_new_suite(tmp_path: Path) -> None:
    cases, before = _previous_suite(tmp_path)
    _kill_build_at(cases, "cleanup")
    after = _tree(cases)
    assert sorted(c["id"] for c in json.loads(after[MANIFEST])["cases"]) == sorted(_AFTER)
    assert set(before) < set(after) and after[_NOT_OWNED] == before[_NOT_OWNED]
    build(cases, progress=False, only=_BEFORE)
    assert staging_folders(cases) == [] and _tree(cases) == before


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs POSIX job-control signals")
def test_a_build_killed_between_the_fallback_renames_is_undone_by_the_next_run(tmp_path: Path) -> None:
    """Without renameat2 the swap is two renames; killed between them, the suite is set aside
    (complete) and the next run puts it back before it builds."""
    cases, before = _previous_suite(tmp_path)
    _kill_build_at(cases, "between-renames", fallback=True)
    assert not cases.exists() and len(staging_folders(cases)) == 2
    B._recover(cases)
    assert _tree(cases) == before and staging_folders(cases) == []


def test_the_fallback_swap_builds_the_same_suite(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cases, before = _previous_suite(tmp_path)
    monkeypatch.setattr(B, "_exchange", lambda a, b: False)
    build(cases, progress=False, only=_BEFORE)
    assert _tree(cases) == before and staging_folders(cases) == []


def test_staging_folders_of_live_builds_are_left_alone(tmp_path: Path) -> None:
    cases, _ = _previous_suite(tmp_path)
    live = tmp_path / f".cases.new-{os.getpid()}-x"
    dead = tmp_path / ".cases.new-999999999-x"  # above any pid_max (2^22 on Linux)
    live.mkdir()
    dead.mkdir()
    B._recover(cases)
    assert staging_folders(cases) == [live]
