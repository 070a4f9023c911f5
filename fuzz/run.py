"""Drive the fuzz harnesses: ``python -m fuzz.run [--seconds N | --runs N] [--harness NAME ...]``.

Per harness: generate its seed corpus (and dictionary) from the conformance suite, run it under
libFuzzer with a per-input time limit and an RSS limit, restart it after a hang or a memory
blow-up (keeping the corpus it grew, in ``OUT/NAME/corpus``), and collect what it found. Prints
one line per harness (inputs run, seconds, libFuzzer's cov/ft figures, findings) and writes
``OUT/summary.json``. Exit status 1 when any harness found anything, 2 when atheris is missing.

The long campaign: ``nice -n 10 .venv/bin/python -m fuzz.run --seconds 600`` (10 minutes a
harness, one worker each); ``make test`` runs ``--runs 300`` per harness
(sdk_python/tests/test_fuzz_harnesses.py).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from fuzz.seeds import MAX_LEN, ROOT, dictionary, seeds

__all__ = ["HARNESSES", "run_harness", "main"]

HARNESSES = ("manifest", "exr", "maps", "usdz", "look")
#: Per-input time limit (s). A conformance-sized input takes 1-20 ms through validate + open;
#: 10 s is 500x that, so only a hang (or a quadratic blow-up) reaches it.
TIMEOUT_S = 10
#: libFuzzer's RSS limit (MB): the interpreter with usd-core, OpenEXR, OIIO and numpy is ~200 MB
#: and a harness may load up to fuzz.harness.MEMORY_LIMIT (64 MiB) a few times over in temporaries;
#: 2048 MB is well above that and below what a runaway allocation reaches in a second.
RSS_LIMIT_MB = 2048
#: Restarts after a hang or blow-up before a harness is given up (each leaves an artifact).
MAX_RESTARTS = 20

_STAT = re.compile(r"^#(\d+)\s+(\w+)\s+cov: (\d+) ft: (\d+) corp: (\d+)/")
_UNITS = re.compile(r"^stat::number_of_executed_units:\s+(\d+)")
_PEAK = re.compile(r"^stat::peak_rss_mb:\s+(\d+)")
_KEEP = ("#", "INFO:", "==", "stat::", "Done", "ALARM", "MS:", "SUMMARY", "artifact_prefix", "Test unit",
         "Base64", "Running", "Executed", "***", "DEDUP")


def _atheris_available() -> bool:
    try:
        import atheris  # noqa: F401
    except ImportError:
        return False
    return True


def _prepare(name: str, out: Path, max_seeds: int | None = None) -> tuple[Path, Path, Path | None]:
    hdir = out / name
    seed_dir, corpus = hdir / "seeds", hdir / "corpus"
    if seed_dir.exists():
        shutil.rmtree(seed_dir)
    seed_dir.mkdir(parents=True)
    corpus.mkdir(parents=True, exist_ok=True)
    lst = seeds(name)
    if max_seeds is not None and len(lst) > max_seeds:  # an even spread over bundles and parts
        lst = [lst[i * len(lst) // max_seeds] for i in range(max_seeds)]
    for sname, data in lst:
        (seed_dir / sname).write_bytes(data)
    d = dictionary(name, lst)
    dict_path = None
    if d is not None:
        dict_path = hdir / "dict.txt"
        dict_path.write_bytes(d)
    return seed_dir, corpus, dict_path


def run_harness(name: str, out: Path, seconds: float | None, runs: int | None, max_seeds: int | None = None,
                log=print) -> dict:
    """Fuzz one harness for ``seconds`` (wall) or ``runs`` inputs; returns its summary."""
    seed_dir, corpus, dict_path = _prepare(name, out, max_seeds)
    hdir = out / name
    art = hdir / "artifacts"
    art.mkdir(exist_ok=True)
    findings_root = out / "findings"
    jsonl = findings_root / name / "findings.jsonl"
    if jsonl.exists():
        jsonl.unlink()  # count this run's occurrences only (the kept inputs stay)
    before = set(os.listdir(art))
    t0 = time.monotonic()
    units = restarts = 0
    cov = ft = corp = peak = 0
    log_path = hdir / "libfuzzer.log"
    noise = 0
    with open(log_path, "w") as lf:
        while True:
            left_s = None if seconds is None else seconds - (time.monotonic() - t0)
            left_runs = None if runs is None else runs - units
            if (left_s is not None and left_s < 1) or (left_runs is not None and left_runs <= 0):
                break
            work = hdir / "work"
            shutil.rmtree(work, ignore_errors=True)
            work.mkdir()
            cmd = [sys.executable, "-m", f"fuzz.fuzz_{name}", str(corpus), str(seed_dir),
                   f"-timeout={TIMEOUT_S}", f"-rss_limit_mb={RSS_LIMIT_MB}", f"-max_len={MAX_LEN[name]}",
                   f"-artifact_prefix={art}/", "-print_final_stats=1", "-reload=0", "-len_control=0"]
            if dict_path is not None:
                cmd.append(f"-dict={dict_path}")
            if left_s is not None:
                cmd.append(f"-max_total_time={max(1, int(left_s))}")
            if left_runs is not None:
                cmd.append(f"-runs={left_runs}")
            env = dict(os.environ, RELIGHT_FUZZ_WORK=str(work), RELIGHT_FUZZ_FINDINGS=str(findings_root),
                       OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENIMAGEIO_THREADS="1",
                       PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
            lf.write(f"$ {' '.join(cmd)}\n")
            lf.flush()
            run_units = 0
            with subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True, errors="replace") as p:
                for line in p.stderr or ():
                    if not line.startswith(_KEEP):
                        noise += 1  # usd-core / OIIO diagnostics about the fuzzed input
                        continue
                    lf.write(line)
                    m = _STAT.match(line)
                    if m:
                        run_units = max(run_units, int(m.group(1)))
                        cov, ft, corp = int(m.group(3)), int(m.group(4)), int(m.group(5))
                    m = _UNITS.match(line)
                    if m:
                        run_units = int(m.group(1))
                    m = _PEAK.match(line)
                    if m:
                        peak = max(peak, int(m.group(1)))
                rc = p.wait()
            units += run_units
            shutil.rmtree(work, ignore_errors=True)
            if rc == 0:
                break
            restarts += 1
            lf.write(f"# exit status {rc}; restart {restarts}\n")
            if restarts > MAX_RESTARTS:
                break
    new = sorted(set(os.listdir(art)) - before)
    classes: dict[str, dict] = {}
    if jsonl.exists():
        for line in jsonl.read_text().splitlines():
            r = json.loads(line)
            c = classes.setdefault(r["class"], {"type": r["type"], "site": r["site"], "message": r["message"], "count": 0})
            c["count"] += 1
    summary = {
        "harness": name, "inputs": units, "seconds": round(time.monotonic() - t0, 1), "restarts": restarts,
        "cov": cov, "ft": ft, "corpus": corp, "peak_rss_mb": peak, "seeds": len(os.listdir(seed_dir)),
        "diagnostic_lines": noise, "artifacts": new, "findings": classes,
    }
    log(f"{name:9s} inputs {units:8d}  {summary['seconds']:7.1f} s  cov {cov:5d}  ft {ft:6d}  corpus {corp:5d}"
        f"  peak rss {peak} MB  restarts {restarts}  artifacts {len(new)}  finding classes {len(classes)}")
    for a in new:
        log(f"    artifact {art / a}")
    for k, c in classes.items():
        log(f"    {k}: {c['count']}x {c['type']} at {c['site']}: {c['message'][:160]}")
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fuzz.run", description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--seconds", type=float, help="wall seconds per harness (default 60)")
    g.add_argument("--runs", type=int, help="inputs per harness instead of a time budget")
    ap.add_argument("--harness", action="append", choices=HARNESSES, help="repeatable; default all")
    ap.add_argument("--budget", action="append", default=[], metavar="NAME=SECONDS",
                    help="a harness's own time budget, overriding --seconds for it (repeatable)")
    ap.add_argument("--max-seeds", type=int, help="use at most this many seeds per harness (an even spread)")
    ap.add_argument("--out", default=str(ROOT / "out" / "fuzz"), help="corpora, artifacts, findings, logs")
    a = ap.parse_args(argv)
    if not _atheris_available():
        print("atheris is not installed: pip install atheris (the 'fuzz' extra)", file=sys.stderr)
        return 2
    seconds = None if a.runs is not None else (a.seconds if a.seconds is not None else 60.0)
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    own: dict[str, float] = {}
    for item in a.budget:
        name, _, secs = item.partition("=")
        if name not in HARNESSES or not secs:
            ap.error(f"--budget {item!r}: expected NAME=SECONDS with NAME one of {', '.join(HARNESSES)}")
        own[name] = float(secs)
    results = [run_harness(h, out, own.get(h, seconds), a.runs, a.max_seeds) for h in (a.harness or HARNESSES)]
    total = sum(r["inputs"] for r in results)
    bad = sum(len(r["findings"]) + len(r["artifacts"]) for r in results)
    (out / "summary.json").write_text(json.dumps({"total_inputs": total, "harnesses": results}, indent=1))
    print(f"total inputs {total}; {bad} finding classes and artifacts; summary in {out / 'summary.json'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
