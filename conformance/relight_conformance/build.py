"""Regenerate conformance/cases/ deterministically: bundles, looks, expected images, manifest.

    python -m relight_conformance.build [--cases DIR]

Steps: write every bundle recipe (negative bundles are broken copies of a valid base, a packed
one is the .usdz of another), write the looks and their maps, check that each valid bundle
validates and each negative case is refused by the oracle runtime for the stated reason, render
every image case with the float64 oracle, measure the float32 error of each case against its
tolerance, and write ``manifest.json`` and ``coverage.md``.

The suite is built in a staging folder next to the target (``.NAME.new-PID-*``) and swapped in
only when complete: one atomic ``renameat2(RENAME_EXCHANGE)`` on Linux, two renames elsewhere. A
build killed at any point leaves the previous suite in place (killed between the fallback's two
renames, the next run puts it back); each run first removes the staging folders of dead builds.
Entries of the target that the builder does not own are carried over into the new suite.
"""

from __future__ import annotations

import argparse
import ctypes
import errno
import json
import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

import relight
from relight.codes import RULES, Severity
from relight.errors import RelightError
from relight.imageio import write_exr_rgb

from . import cases as C
from . import oracle
from .metric import relative_error
from .oracle_runtime import run as oracle_run

__all__ = ["build", "main", "DEFAULT_CASES_DIR", "MANIFEST", "case_paths", "STOP_AT_ENV", "staging_folders"]

DEFAULT_CASES_DIR = Path(__file__).resolve().parent.parent / "cases"
MANIFEST = "manifest.json"
_OWNED = ("bundles", "looks", "expected", MANIFEST, "coverage.md")
#: Modification time given to every file of a bundle before it is packed: a zip header stores each
#: member's time (local time, 2 s resolution), so a fixed local 2000-01-01 00:00:00 makes a packed
#: case's bytes independent of when, and in which time zone, the suite was built.
PACKED_MTIME = (2000, 1, 1, 0, 0, 0)
#: Test hook: a build whose environment sets this to a checkpoint name ('bundles': bundles written;
#: 'cases': the first case done; 'swap': the new suite complete, not yet swapped in;
#: 'between-renames': the two-rename fallback has set the old suite aside; 'cleanup': swapped in,
#: the old suite not yet deleted) stops itself there with SIGSTOP, so that a test can SIGKILL it at
#: a known point. Unset, a checkpoint costs one environment lookup.
STOP_AT_ENV = "RELIGHT_CONFORMANCE_BUILD_STOP_AT"
#: renameat2(2) constants (linux/fcntl.h, linux/fs.h).
_AT_FDCWD, _RENAME_EXCHANGE = -100, 2


def _checkpoint(name: str) -> None:
    if os.environ.get(STOP_AT_ENV) == name and hasattr(signal, "SIGSTOP"):
        os.kill(os.getpid(), signal.SIGSTOP)


def case_paths(spec: C.CaseSpec) -> dict[str, str]:
    """Paths of a case's files, relative to the cases folder ('/' separators)."""
    out = {"bundle": f"bundles/{spec.bundle}", "look": f"looks/{spec.look}.json"}
    if spec.expect == "image":
        out["expected"] = f"expected/{spec.id}.exr"
    return out


def _write_bundles(root: Path, names: set[str], progress: bool) -> None:
    (root / "bundles").mkdir(parents=True)
    todo = [n for n in C.BUNDLES if n in names or any(C.BUNDLES[m].base == n for m in names)]
    for name in tqdm(todo, desc="bundles", disable=not progress):
        r = C.BUNDLES[name]
        if r.make is not None:
            relight.write_bundle(root / "bundles" / name, r.make())
    for name in todo:
        r = C.BUNDLES[name]
        if r.packed:
            _pack(root / "bundles" / r.base, root / "bundles" / name)
        elif r.make is None:
            C.copy_tree(root / "bundles" / r.base, root / "bundles" / name)
            r.mutate(root / "bundles" / name)


def _pack(src: Path, out: Path) -> None:
    """``src`` packed as one .usdz with relight.pack, every member's time PACKED_MTIME."""
    t = time.mktime(PACKED_MTIME + (0, 0, -1))
    with tempfile.TemporaryDirectory(prefix="relight-pack-") as tmp:
        copy = Path(tmp) / src.name
        C.copy_tree(src, copy)
        for f in copy.rglob("*"):
            if f.is_file():
                os.utime(f, (t, t))
        relight.pack(copy, out)


def _write_looks(root: Path, names: set[str]) -> None:
    (root / "looks" / "maps").mkdir(parents=True)
    for name in sorted(names):
        C.write_look(root / "looks" / f"{name}.json", C.LOOKS[name])
    for name, make in C.LOOK_MAPS.items():
        (root / "looks" / "maps" / name).write_bytes(make())


def _check_valid(root: Path, spec: C.CaseSpec) -> None:
    rep = relight.validate(root / "bundles" / spec.bundle)
    if not rep.ok:
        raise AssertionError(f"{spec.id}: bundle {spec.bundle} is invalid:\n{rep.to_text()}")


def _check_refused(root: Path, spec: C.CaseSpec) -> str:
    """The oracle runtime must refuse the case for one of the stated rules; returns its message."""
    try:
        oracle_run(str(root / "bundles" / spec.bundle), str(root / "looks" / f"{spec.look}.json"), spec.mode)
    except RelightError as e:
        if e.code not in spec.rules:
            raise AssertionError(f"{spec.id}: refused with {e.code}, expected one of {spec.rules}: {e}")
        return str(e)
    except ValueError as e:
        if spec.mode != "delta":
            raise AssertionError(f"{spec.id}: refused with an unexpected error: {e}")
        return str(e)
    raise AssertionError(f"{spec.id}: the oracle runtime accepted an invalid case")


def _check_validator_codes(root: Path, spec: C.CaseSpec) -> None:
    """Every error the validator finds in a reject case's bundle is one of the case's rules (a look
    or mode defect sits on a valid bundle): a listed rule set is complete for what the validator sees."""
    codes = {f.code for f in relight.validate(root / "bundles" / spec.bundle).errors}
    if not codes <= set(spec.rules):
        raise AssertionError(f"{spec.id}: the validator also reports {sorted(codes - set(spec.rules))}; "
                             f"list them in the case's rules (or make the defect minimal)")


def _render(root: Path, spec: C.CaseSpec, dtype: type) -> np.ndarray:
    b = relight.open_bundle(root / "bundles" / spec.bundle)
    look = oracle.load_look_file(str(root / "looks" / f"{spec.look}.json"), b.manifest)
    return oracle.render(b, look, spec.mode, dtype=dtype, estimator=spec.estimator, prefilter=spec.prefilter,
                         shading_rate=spec.shading_rate)


def _coverage_markdown(entries: list[dict]) -> str:
    """Every registered rule with the reject cases that break it and the other cases that check
    it, then every spec section with its cases."""
    reject: dict[str, list[str]] = {}
    other: dict[str, list[str]] = {}
    sections: dict[str, list[str]] = {}
    for e in entries:
        for r in e.get("rules", []):
            reject.setdefault(r, []).append(e["id"])
        for ref in e["spec"]:
            if not ref.startswith("RB-"):
                sections.setdefault(ref, []).append(e["id"])
            elif ref not in e.get("rules", []):
                other.setdefault(ref, []).append(e["id"])

    def cases(ids: list[str]) -> str:
        return ", ".join(f"`{c}`" for c in ids) if ids else "—"

    errors = [c for c, r in RULES.items() if r.severity == Severity.ERROR]
    missing = [c for c in errors if c not in reject and c not in C.NO_REJECT_CASE]
    covered = [c for c in errors if c in reject and c not in C.NO_REJECT_CASE]
    lines = ["# Conformance coverage", "",
             "Generated by `python -m relight_conformance.build` from `relight.codes` and the cases: every rule "
             "with the reject cases whose input breaks it (a runtime must refuse them, naming one of the case's "
             "rules) and the other cases that check it, then every spec section with its cases.", "",
             f"Error rules with a reject case: {len(covered)} of {len(errors)}; exempt (no bundle can break them for "
             f"a complete runtime): {cases(list(C.NO_REJECT_CASE))}; without a case: {cases(missing)}.", "",
             "## Rules", "", "| rule | severity | reject cases | other cases |", "|---|---|---|---|"]
    for code, r in RULES.items():
        if code in C.NO_REJECT_CASE:
            rej = (f"{cases(reject[code])} accept it; " if code in reject else "") + f"exempt: {C.NO_REJECT_CASE[code]}"
        elif code in reject:
            rej = cases(reject[code])
        elif r.severity != Severity.ERROR:
            rej = f"— ({r.severity.value}: not refused)"
        else:
            rej = "**none**"
        lines.append(f"| `{code}` | {r.severity.value} | {rej} | {cases(other.get(code, []))} |")
    lines += ["", "## Spec sections", "", "| section | cases |", "|---|---|"]
    for ref in sorted(sections):
        lines.append(f"| `{ref}` | {cases(sections[ref])} |")
    return "\n".join(lines) + "\n"


def staging_folders(target: str | os.PathLike) -> list[Path]:
    """The folders builds of ``target`` leave next to it while they run: ``.NAME.new-PID-*`` (a
    suite being built, or the old one being deleted) and ``.NAME.old-PID-*`` (the old suite set
    aside by the two-rename fallback)."""
    t = Path(os.path.abspath(target))
    return sorted(p for kind in ("new", "old") for p in t.parent.glob(f".{t.name}.{kind}-*") if p.is_dir())


def _owner_pid(folder: Path) -> int | None:
    try:
        return int(folder.name.rsplit(".", 1)[1].split("-")[1])
    except (IndexError, ValueError):
        return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def _recover(target: Path) -> None:
    """Undo what dead builds left: put back a suite the fallback set aside before it was replaced,
    and delete their staging folders. Folders of live builds are left alone."""
    stale = [p for p in staging_folders(target) if (pid := _owner_pid(p)) is not None and not _alive(pid)]
    aside = [p for p in stale if p.name.startswith(f".{target.name}.old-")]
    if aside and not target.exists():
        keep = max(aside, key=lambda p: p.stat().st_mtime)
        os.rename(keep, target)
        stale.remove(keep)
    for p in stale:
        shutil.rmtree(p, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 with RENAME_EXCHANGE); False where the C library
    or the file system cannot."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # a C library without renameat2 (glibc < 2.28)
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _swap_in(stage: Path, target: Path) -> Path | None:
    """Make the complete suite ``stage`` the ``target``; returns the folder now holding the old
    suite (to delete), or None when there was none."""
    if not target.exists():
        os.rename(stage, target)
        return None
    if _exchange(stage, target):
        return stage
    aside = stage.with_name(stage.name.replace(".new-", ".old-", 1))
    os.rename(target, aside)
    _checkpoint("between-renames")
    os.rename(stage, target)
    return aside


def build(cases_dir: str | os.PathLike = DEFAULT_CASES_DIR, progress: bool = True,
          only: list[str] | None = None) -> dict:
    """(Re)generate the suite into ``cases_dir``; returns the manifest dict. ``only`` restricts the
    build to the named case ids (for tests of the builder). The suite is built next to
    ``cases_dir`` and swapped in complete (module docstring)."""
    specs = [s for s in C.CASES if only is None or s.id in only]
    ids = [s.id for s in specs]
    if len(set(ids)) != len(ids):
        raise AssertionError("duplicate case ids")
    target = Path(os.path.abspath(cases_dir))
    target.parent.mkdir(parents=True, exist_ok=True)
    _recover(target)
    stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.new-{os.getpid()}-", dir=target.parent))
    try:
        os.chmod(stage, (target.stat().st_mode & 0o7777) if target.is_dir() else 0o755)
        manifest = _build_into(stage, specs, progress, only)
        if target.is_dir():
            for e in sorted(target.iterdir()):
                if e.name not in _OWNED:
                    (shutil.copytree if e.is_dir() else shutil.copy2)(e, stage / e.name)
        _checkpoint("swap")
        old = _swap_in(stage, target)
        _checkpoint("cleanup")
        if old is not None:
            shutil.rmtree(old)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)
    return manifest


def _build_into(root: Path, specs: list[C.CaseSpec], progress: bool, only: list[str] | None) -> dict:
    """Write the suite of ``specs`` into the empty folder ``root``; returns the manifest dict."""
    _write_bundles(root, {s.bundle for s in specs}, progress)
    _checkpoint("bundles")
    _write_looks(root, set(C.LOOKS) if only is None else {s.look for s in specs})

    entries = []
    for spec in tqdm(specs, desc="cases", disable=not progress):
        paths = case_paths(spec)
        man = relight.open_bundle(root / paths["bundle"]).manifest if spec.expect == "image" else None
        entry: dict = {
            "id": spec.id, "group": spec.group, "description": spec.description, "expect": spec.expect,
            "bundle": paths["bundle"], "look": paths["look"], "mode": spec.mode, "spec": list(spec.spec),
            **spec.request(),
        }
        if spec.expect == "reject":
            entry["rules"] = list(spec.rules)
            # the message without this machine's path to the cases folder, so rebuilds compare equal
            entry["oracleMessage"] = _check_refused(root, spec).replace(str(root) + os.sep, "")
            _check_validator_codes(root, spec)
        else:
            _check_valid(root, spec)
            img = _render(root, spec, np.float64)
            img32 = _render(root, spec, np.float32)
            err32, _ = relative_error(img.astype(np.float32).astype(np.float64), img32.astype(np.float64),
                                      C.REFERENCE_FLOOR)
            if not np.isfinite(img32).all() or err32 * C.TOLERANCE_MARGIN > spec.tolerance:
                raise AssertionError(f"{spec.id}: float32 evaluation error {err32:.3g} is not {C.TOLERANCE_MARGIN}x "
                                     f"below the tolerance {spec.tolerance:g} ({spec.tolerance_reason})")
            out = root / paths["expected"]
            out.parent.mkdir(parents=True, exist_ok=True)
            write_exr_rgb(out, img.astype(np.float32))
            entry.update(expected=paths["expected"], resolution=list(man.resolution),
                         peak=float(np.abs(img).max()), tolerance=spec.tolerance,
                         toleranceName=spec.tolerance_reason,
                         toleranceReason=C.TOLERANCES[spec.tolerance_reason][1],
                         float32Error=float(f"{err32:.3g}"))
        entries.append(entry)
        _checkpoint("cases")

    manifest = {
        "suite": "relight-conformance",
        "specVersion": relight.SPEC_VERSION,
        "protocol": "RUNTIME BUNDLE --look LOOK.json --mode direct|delta -o OUT.exr [--estimator analytic] "
                    "[--prefilter] [--shading-rate K] (conformance/README.md)",
        "metric": {
            "definition": "max over pixels and channels of |actual - expected| / max(peak, referenceFloor), "
                          "peak = max |expected|; actual must be finite, W x H, channels R G B (HALF or FLOAT)",
            "referenceFloor": C.REFERENCE_FLOOR,
        },
        "toleranceMargin": C.TOLERANCE_MARGIN,
        "groups": C.GROUPS,
        "cases": entries,
    }
    (root / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    (root / "coverage.md").write_text(_coverage_markdown(entries))
    return manifest


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m relight_conformance.build", description=__doc__.splitlines()[0])
    p.add_argument("--cases", default=str(DEFAULT_CASES_DIR), help="cases folder (default: conformance/cases)")
    a = p.parse_args(argv)
    m = build(a.cases)
    n_img = sum(c["expect"] == "image" for c in m["cases"])
    print(f"wrote {len(m['cases'])} cases ({n_img} images, {len(m['cases']) - n_img} negative) to {a.cases}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
