"""Run the conformance suite against a runtime command (the protocol is in conformance/README.md).

For each selected case the runner executes

    RUNTIME... BUNDLE --look LOOK.json --mode direct|delta -o OUT.exr [REQUEST...]

(the runtime command split like a shell would, then these arguments appended; REQUEST are the
options of a spec/analytic.md case that differ from the defaults, ``--estimator analytic``,
``--prefilter``, ``--shading-rate K``), with a per-case timeout, and judges the outcome:

- an image case passes when the command exits 0 and writes a readable EXR with channels R, G, B
  (HALF or FLOAT) of the bundle's resolution, every value finite, and the metric
  (:mod:`relight_conformance.metric`) within the case's tolerance;
- a reject case passes when the command exits non-zero by itself (not killed by a signal, not
  timed out), writes no output file, prints no Python traceback, and its **refusal line** (the first
  stderr line matching :data:`REFUSAL_LINE`, ``RB-XXX-NNN: ...``) names one of the rule ids the case
  accepts (the error rules its input breaks);
- a case with a REQUEST is *skipped (unsupported)*, neither passed nor failed, when the command
  exits with status 2 by itself, writes no output file and prints a stderr line
  ``RELIGHT-UNSUPPORTED: WHAT`` (:data:`UNSUPPORTED_LINE`): the runtime does not implement that
  option. The same answer to a case without a REQUEST fails it.

BUNDLE is the case's bundle directory or ``.usdz`` file, as its manifest entry names it.

Cases run in parallel (``jobs`` processes at a time).
"""

from __future__ import annotations

import fnmatch
import json
import os
import re
import shlex
import signal
import subprocess
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from relight.exrio import ExrFormatError, parse_header, read_channels

from .build import DEFAULT_CASES_DIR, MANIFEST
from .metric import Comparison, compare

__all__ = [
    "Case", "CaseResult", "SuiteResult", "load_cases", "select", "run_case", "run_suite", "read_rgb_exr",
    "refused_with", "unsupported", "REFUSAL_LINE", "UNSUPPORTED_LINE", "UNSUPPORTED_STATUS", "DEFAULT_TIMEOUT_S",
    "DEFAULT_JOBS",
]

#: Per-case limit. Measured on this project's 2-core machine: the oracle runtime takes ~1 s per case
#: and `relight render --device cpu` ~3 s (up to ~5 s with two cases in parallel), mostly interpreter
#: and torch start-up; 120 s flags a hang, not a slow runtime.
DEFAULT_TIMEOUT_S = 120.0
DEFAULT_JOBS = 2
#: Exit statuses a POSIX shell reports for a child killed by these signals (128 + signal number):
#: a runtime wrapped in a shell script that crashes looks like this rather than a negative status.
_CRASH_SIGNALS = (signal.SIGSEGV, signal.SIGBUS, signal.SIGILL, signal.SIGFPE, signal.SIGABRT, signal.SIGKILL)
_TRACEBACK = "Traceback (most recent call last)"
#: The protocol's refusal line (conformance/README.md): a stderr line that starts with a rule id and
#: a colon. The first such line names the rule the runtime refused with; other lines (library
#: diagnostics, more detail) are ignored.
REFUSAL_LINE = re.compile(r"^(RB-[A-Z]+-[0-9]{3}):", re.M)
#: The protocol's answer of a runtime that lacks an option a case requests (conformance/README.md):
#: exit status UNSUPPORTED_STATUS and a stderr line ``RELIGHT-UNSUPPORTED: WHAT`` (group 1: WHAT).
UNSUPPORTED_LINE = re.compile(r"^RELIGHT-UNSUPPORTED: *(\S.*?)\s*$", re.M)
UNSUPPORTED_STATUS = 2


@dataclass
class Case:
    """One manifest entry with absolute paths."""

    id: str
    group: str
    description: str
    expect: str  # "image" or "reject"
    bundle: Path
    look: Path
    mode: str
    spec: list[str]
    rules: list[str] = field(default_factory=list)
    expected: Path | None = None
    tolerance: float = 0.0
    tolerance_reason: str = ""
    resolution: tuple[int, int] | None = None
    estimator: str = "mc"  # spec/analytic.md §1: the runtime request (absent in the manifest = defaults)
    prefilter: bool = False
    shading_rate: int | None = None

    def request(self) -> list[str]:
        """The REQUEST arguments of the protocol: the options that differ from the defaults."""
        out = [] if self.estimator == "mc" else ["--estimator", self.estimator]
        if self.prefilter:
            out.append("--prefilter")
        if self.shading_rate is not None:
            out += ["--shading-rate", str(self.shading_rate)]
        return out


@dataclass
class CaseResult:
    case: Case
    passed: bool
    reason: str
    seconds: float
    command: list[str]
    returncode: int | None = None
    stderr: str = ""
    comparison: Comparison | None = None
    expected: np.ndarray | None = None
    actual: np.ndarray | None = None
    refused_with: str | None = None  # the rule id of the refusal line, if stderr has one
    skipped: bool = False  # the runtime answered RELIGHT-UNSUPPORTED to a case with a request
    unsupported: str | None = None  # WHAT of its RELIGHT-UNSUPPORTED line


@dataclass
class SuiteResult:
    runtime: str
    cases_dir: Path
    results: list[CaseResult]
    seconds: float
    floor: float

    @property
    def passed(self) -> bool:
        """No case failed (skipped-unsupported cases are not failures)."""
        return all(r.passed or r.skipped for r in self.results)

    @property
    def failures(self) -> list[CaseResult]:
        return [r for r in self.results if not r.passed and not r.skipped]

    @property
    def skipped(self) -> list[CaseResult]:
        return [r for r in self.results if r.skipped]

    def counts_by_group(self) -> dict[str, tuple[int, int, int]]:
        """group -> (passed, skipped, total), groups in manifest order."""
        out: dict[str, list[int]] = {}
        for r in self.results:
            g = out.setdefault(r.case.group, [0, 0, 0])
            g[0] += int(r.passed)
            g[1] += int(r.skipped)
            g[2] += 1
        return {k: (v[0], v[1], v[2]) for k, v in out.items()}

    def by_group(self) -> dict[str, tuple[int, int]]:
        """group -> (passed, total), groups in manifest order."""
        out: dict[str, list[int]] = {}
        for r in self.results:
            g = out.setdefault(r.case.group, [0, 0])
            g[0] += int(r.passed)
            g[1] += 1
        return {k: (v[0], v[1]) for k, v in out.items()}


def load_cases(cases_dir: str | os.PathLike = DEFAULT_CASES_DIR) -> tuple[dict, list[Case]]:
    """The manifest dict and its cases, paths made absolute."""
    root = Path(cases_dir).resolve()
    path = root / MANIFEST
    if not path.is_file():
        raise ValueError(f"{path} not found: regenerate the suite with `python -m relight_conformance.build`")
    man = json.loads(path.read_text())
    out = []
    for e in man["cases"]:
        out.append(Case(
            id=e["id"], group=e["group"], description=e["description"], expect=e["expect"],
            bundle=root / e["bundle"], look=root / e["look"], mode=e["mode"], spec=list(e["spec"]),
            rules=list(e.get("rules", [])), expected=root / e["expected"] if "expected" in e else None,
            tolerance=float(e.get("tolerance", 0.0)), tolerance_reason=e.get("toleranceReason", ""),
            resolution=tuple(e["resolution"]) if "resolution" in e else None,
            estimator=e.get("estimator", "mc"), prefilter=bool(e.get("prefilter", False)),
            shading_rate=int(e["shadingRate"]) if "shadingRate" in e else None,
        ))
    return man, out


def select(cases: list[Case], filters: list[str] | None) -> list[Case]:
    """Cases whose id (or group) matches any of the glob patterns; all cases without filters."""
    if not filters:
        return list(cases)
    return [c for c in cases if any(fnmatch.fnmatchcase(c.id, f) or fnmatch.fnmatchcase(c.group, f) for f in filters)]


def read_rgb_exr(path: Path, resolution: tuple[int, int] | None = None) -> np.ndarray:
    """An EXR's R, G, B channels as float64 [H, W, 3]; ValueError says what is wrong with it."""
    data = path.read_bytes()
    try:
        hdr = parse_header(data)
    except ExrFormatError as e:
        raise ValueError(f"output is not a readable EXR: {e}") from e
    bad = [c for c in "RGB" if hdr.channels.get(c) not in ("half", "float")]
    if bad:
        raise ValueError(f"output EXR lacks HALF/FLOAT channel(s) {bad}; it has {sorted(hdr.channels)}")
    if resolution is not None and (hdr.width, hdr.height) != tuple(resolution):
        raise ValueError(f"output is {hdr.width}x{hdr.height}, expected {resolution[0]}x{resolution[1]}")
    try:
        ch = read_channels(data, hdr)
    except ExrFormatError as e:
        raise ValueError(f"output EXR pixels unreadable: {e}") from e
    return np.stack([ch[c].astype(np.float64) for c in "RGB"], axis=-1)


def _crash(rc: int) -> str | None:
    if rc < 0:
        try:
            return f"killed by signal {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    if rc - 128 in [int(s) for s in _CRASH_SIGNALS]:
        return f"exit status {rc} (a shell reporting {signal.Signals(rc - 128).name})"
    return None


def _last_line(text: str) -> str:
    lines = [l for l in text.strip().splitlines() if l.strip()]
    return lines[-1][:300] if lines else ""


def unsupported(stderr: str) -> str | None:
    """WHAT of the first ``RELIGHT-UNSUPPORTED: WHAT`` line of ``stderr``; None when there is none."""
    m = UNSUPPORTED_LINE.search(stderr)
    return None if m is None else m.group(1)[:300]


def refused_with(stderr: str) -> tuple[str, str] | None:
    """(rule id, the whole line) of the first refusal line in ``stderr``; None when there is none."""
    m = REFUSAL_LINE.search(stderr)
    if m is None:
        return None
    end = stderr.find("\n", m.start())
    return m.group(1), stderr[m.start():end if end >= 0 else None].strip()[:300]


def _execute(argv: list[str], timeout: float) -> tuple[int | None, str, bool]:
    """(returncode or None on timeout, stderr, timed_out). The runtime runs in its own session so a
    timeout kills everything it started."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        _, err = proc.communicate(timeout=timeout)
        return proc.returncode, err.decode("utf-8", "replace"), False
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        _, err = proc.communicate()
        return None, err.decode("utf-8", "replace"), True


def run_case(case: Case, runtime: list[str], work_dir: Path, timeout: float = DEFAULT_TIMEOUT_S,
             floor: float = 1e-3) -> CaseResult:
    out = work_dir / (case.id.replace("/", "__") + ".exr")
    if out.exists():
        out.unlink()
    argv = list(runtime) + [str(case.bundle), "--look", str(case.look), "--mode", case.mode, "-o", str(out)] \
        + case.request()
    t0 = time.monotonic()
    try:
        rc, err, timed_out = _execute(argv, timeout)
    except OSError as e:
        return CaseResult(case, False, f"cannot start the runtime: {e}", time.monotonic() - t0, argv)
    dt = time.monotonic() - t0
    res = CaseResult(case, False, "", dt, argv, rc, err)
    refusal = refused_with(err)
    res.refused_with = refusal[0] if refusal else None
    crash = None if rc is None else _crash(rc)
    res.unsupported = unsupported(err) if rc == UNSUPPORTED_STATUS else None
    if timed_out:
        res.reason = f"timed out after {timeout:g} s"
    elif crash:
        res.reason = f"crashed: {crash}"
    elif res.unsupported is not None and out.exists():
        res.reason = f"exit {rc} (RELIGHT-UNSUPPORTED: {res.unsupported}) but wrote {out.name} anyway"
    elif res.unsupported is not None and not case.request():
        res.reason = (f"RELIGHT-UNSUPPORTED: {res.unsupported} for a case that requests no option "
                      "(only --estimator, --prefilter and --shading-rate may be unsupported)")
    elif res.unsupported is not None:
        res.skipped = True
        res.reason = f"skipped (unsupported: {res.unsupported})"
    elif case.expect == "reject":
        if rc == 0:
            res.reason = "accepted an invalid case (exit 0)" + (" and wrote an image" if out.exists() else "")
        elif out.exists():
            res.reason = f"exit {rc} but wrote {out.name} anyway (a refusal must leave no output file)"
        elif not err.strip():
            res.reason = f"exit {rc} without a message on stderr"
        elif _TRACEBACK in err:
            res.reason = f"exit {rc} with an unhandled exception (Python traceback): {_last_line(err)}"
        elif refusal is None:
            res.reason = (f"exit {rc} without a refusal line (no stderr line starts with a rule id, "
                          f"'RB-XXX-NNN: ...'): {_last_line(err)}")
        elif refusal[0] not in case.rules:
            res.reason = f"refused with {refusal[0]}, case accepts {', '.join(case.rules)}: {refusal[1]}"
        else:
            res.passed = True
            res.reason = f"refused with {refusal[0]} (exit {rc}): {refusal[1]}"
    elif rc != 0:
        res.reason = f"exit {rc}: {(refusal[1] if refusal else _last_line(err)) or '(no message)'}"
    elif not out.exists():
        res.reason = "exit 0 but no output file"
    else:
        try:
            res.actual = read_rgb_exr(out, case.resolution)
        except (ValueError, OSError) as e:
            res.reason = str(e)
            return res
        res.expected = read_rgb_exr(case.expected)
        res.comparison = compare(res.expected, res.actual, case.tolerance, floor)
        res.passed = res.comparison.passed
        res.reason = res.comparison.reason
    return res


def run_suite(runtime: str | list[str], cases_dir: str | os.PathLike = DEFAULT_CASES_DIR,
              filters: list[str] | None = None, report_dir: str | os.PathLike | None = None,
              jobs: int = DEFAULT_JOBS, timeout: float = DEFAULT_TIMEOUT_S, progress: bool = False) -> SuiteResult:
    """Run the selected cases against ``runtime`` (a command string, split like a shell does, or an
    argv list); write the report to ``report_dir`` when given. Raises ValueError when no case matches."""
    argv = shlex.split(runtime) if isinstance(runtime, str) else list(runtime)
    if not argv:
        raise ValueError("--runtime is empty; give the command that runs the runtime under test")
    man, cases = load_cases(cases_dir)
    chosen = select(cases, filters)
    if not chosen:
        raise ValueError(f"no case matches {filters}; `relight conformance list` shows the case ids")
    floor = float(man["metric"]["referenceFloor"])
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="relight-conformance-") as tmp:
        work = Path(tmp)

        def one(c: Case) -> CaseResult:
            r = run_case(c, argv, work, timeout, floor)
            if progress:
                tag = "PASS" if r.passed else "SKIP" if r.skipped else "FAIL"
                print(f"{tag} {c.id} ({r.seconds:.1f} s): {r.reason}", flush=True)
            return r

        with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
            results = list(pool.map(one, chosen))
    suite = SuiteResult(" ".join(shlex.quote(a) for a in argv), Path(cases_dir), results, time.monotonic() - t0, floor)
    if report_dir is not None:
        from .report import write_report

        write_report(suite, Path(report_dir))
    return suite
