"""``relight conformance run|list|build``: the conformance suite on the relight command line."""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["add_commands"]


def _cmd_run(a: argparse.Namespace) -> int:
    from relight.files import check_output

    from .runner import run_suite

    if a.report:
        check_output(a.report, "--report", kind="dir")
    suite = run_suite(a.runtime, a.cases, a.filter, a.report, jobs=a.jobs, timeout=a.timeout, progress=True)
    print()
    for g, (p, k, t) in suite.counts_by_group().items():
        print(f"  {g:14s} {p:3d}/{t:<3d} passed" + (f", {k} skipped (unsupported)" if k else ""))
    for r in suite.failures:
        where = ""
        c = r.comparison
        if c is not None and c.pixel is not None:
            where = f" [largest error at pixel ({c.pixel[0]}, {c.pixel[1]}) channel {c.channel}]"
        print(f"FAILED {r.case.id}: {r.reason}{where}")
    n = len(suite.results)
    skipped = f", {len(suite.skipped)} skipped (unsupported)" if suite.skipped else ""
    print(f"{n - len(suite.failures) - len(suite.skipped)}/{n} cases passed{skipped} in {suite.seconds:.1f} s"
          + (f"; report: {a.report}/index.html" if a.report else ""))
    return 0 if suite.passed else 1


def _cmd_list(a: argparse.Namespace) -> int:
    from .runner import load_cases, select

    _, cases = load_cases(a.cases)
    chosen = select(cases, a.filter)
    if a.json:
        print(json.dumps([{"id": c.id, "group": c.group, "expect": c.expect, "mode": c.mode,
                           "tolerance": c.tolerance, "description": c.description, "spec": c.spec,
                           "request": c.request()}
                          for c in chosen], indent=1))
        return 0
    for c in chosen:
        kind = f"tol {c.tolerance:g}" if c.expect == "image" else "reject " + ",".join(c.rules)
        req = " ".join(c.request())
        print(f"{c.id:40s} {c.mode:6s} {kind:28s} " + (f"[{req}] " if req else "") + c.description)
    print(f"{len(chosen)} cases", file=sys.stderr)
    return 0


def _cmd_build(a: argparse.Namespace) -> int:
    from .build import build

    m = build(a.cases)
    print(f"wrote {len(m['cases'])} cases to {a.cases}")
    return 0


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``conformance`` with sub-commands run, list and build to the relight CLI."""
    from .build import DEFAULT_CASES_DIR
    from .runner import DEFAULT_JOBS, DEFAULT_TIMEOUT_S

    c = subparsers.add_parser("conformance", help="run the conformance suite against a runtime (conformance/README.md)")
    sub = c.add_subparsers(dest="conformance_cmd", required=True)
    r = sub.add_parser("run", help="run the cases against a runtime command; exit 1 if any case fails")
    r.add_argument("--runtime", required=True,
                   help="command of the runtime under test, e.g. 'relight render --device cpu'; the runner appends "
                        "BUNDLE --look LOOK.json --mode direct|delta -o OUT.exr, plus --estimator analytic, --prefilter "
                        "and --shading-rate K for the cases that request them")
    r.add_argument("--filter", action="append", metavar="GLOB",
                   help="run only cases whose id or group matches (repeatable), e.g. 'maps/*' or 'extremes'")
    r.add_argument("--report", metavar="DIR", help="write report.md, index.html, results.json and images to DIR")
    r.add_argument("--jobs", type=int, default=DEFAULT_JOBS, help=f"cases run in parallel (default {DEFAULT_JOBS})")
    r.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S,
                   help=f"seconds allowed per case (default {DEFAULT_TIMEOUT_S:g})")
    r.add_argument("--cases", default=str(DEFAULT_CASES_DIR), help="cases folder (default: the suite's own)")
    r.set_defaults(fn=_cmd_run)
    l = sub.add_parser("list", help="list the cases")
    l.add_argument("--filter", action="append", metavar="GLOB")
    l.add_argument("--json", action="store_true")
    l.add_argument("--cases", default=str(DEFAULT_CASES_DIR))
    l.set_defaults(fn=_cmd_list)
    b = sub.add_parser("build", help="regenerate the cases (bundles, looks, expected images) deterministically")
    b.add_argument("--cases", default=str(DEFAULT_CASES_DIR))
    b.set_defaults(fn=_cmd_build)
