"""The conformance report: ``report.md``, ``index.html`` with expected / actual / difference images
per case, ``results.json``, and the images under ``img/``.

Display: expected and actual are shown with the same scale, radiance / max(peak of expected, floor),
clamped and sRGB-encoded (relight.imageio.to_srgb8). The difference image shows, per pixel, the
largest channel error in units of the case's tolerance: black = 0, gray = up to the tolerance,
red = above it (for a tolerance of 0, any difference is red).

Reject cases list the rule ids the case accepts (the error rules its input breaks) and the rule id
the runtime's refusal line gave (conformance/README.md, the runtime protocol). Cases the runtime
answered ``RELIGHT-UNSUPPORTED`` (an option of spec/analytic.md it lacks) are listed as skipped, with
what it named; they are neither passed nor failed.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from relight.imageio import to_srgb8, write_png

from .runner import CaseResult, SuiteResult

__all__ = ["write_report", "difference_image"]

#: Tiny case images are magnified in the HTML page to at least this width (CSS px, nearest neighbour).
_MIN_DISPLAY_WIDTH = 128


def difference_image(res: CaseResult, floor: float) -> np.ndarray:
    """uint8 [H, W, 3]: per-pixel max channel error / tolerance, gray up to 1, red above."""
    E, A = res.expected, res.actual
    scale = max(float(np.abs(E).max()), floor)
    e = np.where(np.isfinite(A), np.abs(A - E), np.inf).max(axis=-1) / scale
    tol = res.case.tolerance
    over = e > tol
    g = np.zeros_like(e) if tol == 0 else np.clip(e / tol, 0.0, 1.0)
    rgb = to_srgb8(np.repeat(g[..., None], 3, axis=-1))
    rgb[over] = (255, 0, 0)
    return rgb


def _safe(case_id: str) -> str:
    return case_id.replace("/", "__")


def _images(res: CaseResult, out: Path, floor: float) -> dict[str, str] | None:
    if res.expected is None or res.actual is None or res.expected.shape != res.actual.shape:
        return None
    scale = max(float(np.abs(res.expected).max()), floor)
    names = {}
    for kind, img in (("expected", to_srgb8(res.expected / scale)), ("actual", to_srgb8(res.actual / scale)),
                      ("difference", difference_image(res, floor))):
        rel = f"img/{_safe(res.case.id)}.{kind}.png"
        write_png(out / rel, img)
        names[kind] = rel
    return names


def _where(res: CaseResult) -> str:
    c = res.comparison
    if c is None or c.pixel is None:
        return ""
    return f"({c.pixel[0]}, {c.pixel[1]}) {c.channel}"


def _error(res: CaseResult) -> str:
    c = res.comparison
    return "" if c is None else f"{c.error:.3g}"


def _given(res: CaseResult) -> str:
    """The rule id the runtime refused with, or why there is none."""
    if res.refused_with:
        return res.refused_with
    return "(accepted)" if res.returncode == 0 else "(none)"


def _status(res: CaseResult) -> str:
    return "pass" if res.passed else "skipped (unsupported)" if res.skipped else "**FAIL**"


def _markdown(suite: SuiteResult) -> str:
    n_pass = sum(r.passed for r in suite.results)
    n_skip = len(suite.skipped)
    lines = ["# Relight conformance report", "",
             f"- runtime: `{suite.runtime}`",
             f"- cases: {len(suite.results)}, passed {n_pass}, failed {len(suite.failures)}, "
             f"skipped (unsupported) {n_skip}",
             f"- verdict: **{'PASS' if suite.passed else 'FAIL'}**",
             f"- wall time: {suite.seconds:.1f} s",
             "- metric: max over pixels and channels of |actual - expected| / max(peak |expected|, "
             f"{suite.floor:g}); actual must be finite", "",
             "## Summary by feature", "", "| group | passed | skipped (unsupported) | total |", "|---|---|---|---|"]
    for g, (p, k, t) in suite.counts_by_group().items():
        lines.append(f"| {g} | {p} | {k} | {t} |")
    fails = suite.failures
    if fails:
        lines += ["", "## Failures", ""]
        for r in fails:
            lines.append(f"- **{r.case.id}** — {r.reason}" + (f" (largest error at pixel {_where(r)})" if _where(r) else ""))
    if suite.skipped:
        lines += ["", "## Skipped (unsupported)", "", "The runtime answered `RELIGHT-UNSUPPORTED` to these cases' "
                  "request (spec/analytic.md): it does not implement the option, so they are not judged.", "",
                  "| case | request | unsupported |", "|---|---|---|"]
        for r in suite.skipped:
            lines.append(f"| {r.case.id} | `{' '.join(r.case.request())}` | {r.unsupported} |")
    rejects = [r for r in suite.results if r.case.expect == "reject"]
    if rejects:
        lines += ["", "## Refusals", "", "A reject case passes when the runtime's refusal line names one of the "
                  "rule ids the case accepts.", "", "| case | accepts | refused with | result |", "|---|---|---|---|"]
        for r in rejects:
            lines.append(f"| {r.case.id} | {', '.join(r.case.rules)} | {_given(r)} | "
                         f"{'pass' if r.passed else '**FAIL**'} |")
    lines += ["", "## All cases", "", "| case | result | error | tolerance | where | time (s) | details |",
              "|---|---|---|---|---|---|---|"]
    for r in suite.results:
        tol = f"{r.case.tolerance:g}" if r.case.expect == "image" else "reject"
        detail = r.reason.replace("|", "\\|")
        lines.append(f"| {r.case.id} | {_status(r)} | {_error(r)} | {tol} | {_where(r)} | "
                     f"{r.seconds:.1f} | {detail} |")
    return "\n".join(lines) + "\n"


_CSS = """
body { font-family: sans-serif; margin: 1.5em; background: #fafafa; }
table { border-collapse: collapse; margin-bottom: 1.5em; }
td, th { border: 1px solid #ccc; padding: 4px 8px; vertical-align: top; text-align: left; font-size: 13px; }
.pass { color: #086b08; font-weight: bold; } .fail { color: #b00000; font-weight: bold; }
.skip { color: #8a6d00; font-weight: bold; }
img { image-rendering: pixelated; border: 1px solid #888; margin-right: 4px; }
pre { max-width: 50em; white-space: pre-wrap; font-size: 11px; background: #eee; padding: 4px; }
.desc { color: #555; }
"""


def _html(suite: SuiteResult, images: dict[str, dict[str, str] | None]) -> str:
    e = html.escape
    n_pass = sum(r.passed for r in suite.results)
    verdict = "PASS" if suite.passed else "FAIL"
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>relight conformance: {verdict}</title>"
             f"<style>{_CSS}</style></head><body>",
             f"<h1>Relight conformance: <span class='{verdict.lower()}'>{verdict}</span></h1>",
             f"<p>runtime <code>{e(suite.runtime)}</code> &middot; {len(suite.results)} cases, {n_pass} passed, "
             f"{len(suite.failures)} failed, {len(suite.skipped)} skipped (unsupported) &middot; "
             f"{suite.seconds:.1f} s</p>",
             "<p>Images: expected and actual at the same scale (radiance / max(peak, floor), sRGB); difference = "
             "per-pixel error in units of the tolerance, gray up to 1, <span style='color:red'>red</span> above.</p>",
             "<h2>Summary by feature</h2><table><tr><th>group</th><th>passed</th><th>skipped (unsupported)</th>"
             "<th>total</th></tr>"]
    for g, (p, k, t) in suite.counts_by_group().items():
        cls = "pass" if p + k == t else "fail"
        parts.append(f"<tr><td><a href='#{e(g)}'>{e(g)}</a></td><td class='{cls}'>{p}</td><td>{k}</td><td>{t}</td></tr>")
    parts.append("</table>")
    group = None
    for r in suite.results:
        if r.case.group != group:
            if group is not None:
                parts.append("</table>")
            group = r.case.group
            parts.append(f"<h2 id='{e(group)}'>{e(group)}</h2><table><tr><th>case</th><th>result</th>"
                         "<th>expected / actual / difference</th></tr>")
        status = ("<span class='pass'>pass</span>" if r.passed else "<span class='skip'>skipped (unsupported)</span>"
                  if r.skipped else "<span class='fail'>FAIL</span>")
        info = [f"<b>{e(r.case.id)}</b><div class='desc'>{e(r.case.description)}</div>",
                f"<div>{e(r.reason)}</div>"]
        if r.case.expect == "image":
            info.append(f"<div>tolerance {r.case.tolerance:g}" + (f", largest error at {e(_where(r))}" if _where(r)
                                                                   else "") + "</div>")
        else:
            info.append(f"<div>must be refused with one of: {e(', '.join(r.case.rules))}; "
                        f"refused with: <b>{e(_given(r))}</b></div>")
        if r.case.request():
            info.append(f"<div>request: <code>{e(' '.join(r.case.request()))}</code>"
                        + (f"; unsupported: <b>{e(r.unsupported)}</b>" if r.skipped else "") + "</div>")
        info.append(f"<div class='desc'>checks: {e(', '.join(r.case.spec))}</div>")
        if not r.passed and not r.skipped and r.stderr.strip():
            info.append(f"<pre>{e(r.stderr.strip()[-2000:])}</pre>")
        imgs = images.get(r.case.id)
        cell = ""
        if imgs:
            w = r.expected.shape[1]
            disp = max(_MIN_DISPLAY_WIDTH, 4 * w)
            cell = "".join(f"<img src='{e(imgs[k])}' width='{disp}' title='{k}' alt='{k}'>"
                           for k in ("expected", "actual", "difference"))
        parts.append(f"<tr><td>{''.join(info)}</td><td>{status}</td><td>{cell}</td></tr>")
    if group is not None:
        parts.append("</table>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(suite: SuiteResult, out: Path) -> Path:
    """Write the report into folder ``out`` (created); returns the path of index.html."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "img").mkdir(exist_ok=True)
    images = {r.case.id: _images(r, out, suite.floor) for r in suite.results}
    (out / "report.md").write_text(_markdown(suite))
    (out / "index.html").write_text(_html(suite, images))
    results = {
        "runtime": suite.runtime, "passed": suite.passed, "seconds": round(suite.seconds, 2),
        "skipped": len(suite.skipped),
        "cases": [{"id": r.case.id, "group": r.case.group, "passed": r.passed, "skipped": r.skipped,
                   "request": r.case.request(), "unsupported": r.unsupported, "reason": r.reason,
                   "error": None if r.comparison is None or not np.isfinite(r.comparison.error)
                   else r.comparison.error,
                   "pixel": None if r.comparison is None or r.comparison.pixel is None else list(r.comparison.pixel),
                   "channel": None if r.comparison is None else r.comparison.channel,
                   "tolerance": r.case.tolerance if r.case.expect == "image" else None,
                   "accepts": list(r.case.rules) if r.case.expect == "reject" else None,
                   "refusedWith": r.refused_with,
                   "returncode": r.returncode, "seconds": round(r.seconds, 3)} for r in suite.results],
    }
    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    return out / "index.html"
