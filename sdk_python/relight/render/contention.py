"""``relight bench-contention``: render time beside a competing CPU load, as a ratio to the idle time.

A benchmark, not a test: nothing here asserts a time. For every *configuration* it times the same
renders twice, on the machine as it is ("idle") and with a competing load of one busy process per
usable core ("loaded"), and reports loaded / idle. Configurations:

* ``stock``: what a program gets that imports torch before relight and sets nothing: torch's
  default intra-op thread count and GNU OpenMP's default wait (spin about 3 ms, then sleep). For
  ``--backend onnx``: onnxruntime's pool with spinning on. This is the behaviour before issue 11 §6.
* ``default``: relight's choice (:mod:`relight.threads`): the usable physical cores less one (at least 1, at most 8;
  for ``--backend onnx`` all of them),
  and passive waiting.
* a number N: N threads, with relight's passive waiting.

Loads: ``busy`` (a pure Python busy loop per process: a web server, a DCC) or ``torch`` (each
process runs small torch element-wise operations with torch's defaults: another torch program,
whose own pool spins too).

Each configuration runs in a fresh process (the wait policy is read once, when torch loads GNU
OpenMP). It opens the bundle and renders once (maps decoded, work sizes settled) on the machine as
it is, then reports ready; only then is the load started, and after :data:`LOAD_SETTLE_S` the
timed renders run (``repeats`` renders, each from an empty sum cache, so each does all pair
work). A render that does not finish within ``timeout`` seconds ends the configuration's
measurement (the times so far are kept, ``timed_out`` is set). Every process it starts is ended by
its own handle when its measurement ends.

Writes ``contention.json`` (environment, every time), ``contention.txt`` (the table) and
``contention.png`` (idle and loaded median per configuration, log scale, with the ratio).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import select
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from relight.threads import (
    ONNX_RESERVED_CORES, RESERVED_CORES, THREADS_ENV, default_threads, parse_threads, usable_cpus,
)

__all__ = ["Measurement", "run_contention", "summarize", "report", "add_contention_command", "LOAD_KINDS", "DEFAULT_CONFIGS"]

LOAD_KINDS = ("busy", "torch")
#: The comparison of issue 11 §6: the stock settings, relight's default, and one and two threads.
DEFAULT_CONFIGS = ("stock", "default", "1", "2")
#: Seconds between starting the load and the first timed render: long enough for every load
#: process to have started its loop (a Python start is ~0.05 s; importing torch for the ``torch``
#: load ~2 s on the 2-core development machine, so that load waits for each process's ready line
#: instead), short against the renders.
LOAD_SETTLE_S = 0.5
#: Seconds a child may take to import torch, open the bundle and render once before it is given
#: up (idle; the tiny bathroom takes ~6 s on the 2-core development machine).
READY_TIMEOUT_S = 300.0
#: Environment variables that would change what a configuration measures; children start without
#: them (the configuration sets what it needs).
_CLEARED_ENV = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "KMP_BLOCKTIME", THREADS_ENV)

_BUSY_LOAD = "import sys\nsys.stdout.write('ready\\n'); sys.stdout.flush()\nwhile True:\n    pass\n"
_TORCH_LOAD = ("import sys, torch\nx = torch.randn(1 << 16)\nsys.stdout.write('ready\\n'); sys.stdout.flush()\n"
               "while True:\n    torch.exp(x).mul_(x)\n")


@dataclass
class Measurement:
    """One configuration under one condition (``load``: None = idle, else the load kind)."""

    config: str
    load: str | None
    threads: int = 0
    wait_policy: str = ""
    seconds: list[float] = field(default_factory=list)
    timed_out: bool = False
    error: str | None = None

    @property
    def median(self) -> float | None:
        return statistics.median(self.seconds) if self.seconds else None


def _child_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in _CLEARED_ENV}
    src = str(Path(__file__).resolve().parents[2])  # sdk_python: the child imports this same relight
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _child_command(config: str) -> list[str]:
    # "stock" imports torch before relight: GNU OpenMP keeps its default (spinning) wait.
    pre = "import torch; " if config == "stock" else ""
    return [sys.executable, "-c", f"{pre}from relight.render.contention import _child_main; _child_main()"]


def _child_main() -> None:
    """The measuring process: reads its spec (JSON) from the first stdin line, prints JSON lines:
    {"ready": ...} after the warm-up render, then waits for a line on stdin, then one
    {"seconds": s} per timed render."""
    spec = json.loads(sys.stdin.readline())
    config, backend = spec["config"], spec["backend"]
    if backend == "onnx":
        from relight.onnx.runtime import OnnxRenderer

        spin = config == "stock"
        threads = None if config in ("stock", "default") else int(config)
        r = OnnxRenderer(spec["bundle"], threads=threads, spinning=spin, validate_bundle=False)
        info = {"threads": r.threads, "wait_policy": "spin" if spin else "passive"}
    else:
        import torch

        from relight.render import Renderer
        from relight.threads import openmp_wait_policy

        threads = torch.get_num_threads() if config == "stock" else None if config == "default" else int(config)
        r = Renderer(spec["bundle"], threads=threads, validate=False)
        info = {"threads": r.threads, "wait_policy": openmp_wait_policy()}
    r.render(spec["look"], spec["mode"])
    print(json.dumps({"ready": True, **info}), flush=True)
    sys.stdin.readline()
    for _ in range(int(spec["repeats"])):
        r.clear_cache()
        t0 = time.perf_counter()
        r.render(spec["look"], spec["mode"])
        print(json.dumps({"seconds": time.perf_counter() - t0}), flush=True)


class _Lines:
    """Lines of a child's unbuffered stdout with a deadline (select on the descriptor; a buffered
    reader could hold a second line that select no longer reports)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.fd = proc.stdout.fileno()
        self.buf = b""

    def next(self, deadline: float, json_only: bool = False) -> str | None:
        """The next line (with ``json_only``, the next that starts with "{"), or None at the
        deadline or at the end of the output."""
        while True:
            while b"\n" in self.buf:
                line, self.buf = self.buf.split(b"\n", 1)
                text = line.decode("utf-8", "replace")
                if not json_only or text.startswith("{"):
                    return text
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            ready, _, _ = select.select([self.fd], [], [], left)
            if ready:
                chunk = os.read(self.fd, 1 << 16)
                if not chunk:
                    return None
                self.buf += chunk


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
    for p in procs:
        p.wait()
        for s in (p.stdin, p.stdout, p.stderr):
            if s is not None:
                s.close()


def _start_load(kind: str, n: int) -> list[subprocess.Popen]:
    """``n`` load processes of ``kind``, each running its loop when this returns."""
    code = _BUSY_LOAD if kind == "busy" else _TORCH_LOAD
    env = {k: v for k, v in os.environ.items() if k not in _CLEARED_ENV}  # the stock settings of a program
    procs = [subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, bufsize=0, env=env) for _ in range(n)]
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        for p in procs:
            if _Lines(p).next(deadline) is None:
                raise RuntimeError(f"a {kind} load process did not start within {READY_TIMEOUT_S:g} s")
    except BaseException:
        _stop(procs)
        raise
    return procs


def _measure(spec: dict, load: str | None, load_procs: int, timeout: float) -> Measurement:
    m = Measurement(config=spec["config"], load=load)
    errlog = tempfile.TemporaryFile(mode="w+")  # a file, not a pipe: a chatty child never blocks on it
    child = subprocess.Popen(_child_command(spec["config"]), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             stderr=errlog, bufsize=0, env=_child_env())
    lines = _Lines(child)
    loads: list[subprocess.Popen] = []
    try:
        child.stdin.write((json.dumps(spec) + "\n").encode())
        line = lines.next(time.monotonic() + READY_TIMEOUT_S, json_only=True)
        if line is None:
            _stop([child])
            errlog.seek(0)
            tail = errlog.read().strip().splitlines()[-1:] or ["no message"]
            m.error = f"the measuring process did not get ready: {tail[0]}"
            return m
        info = json.loads(line)
        m.threads, m.wait_policy = int(info["threads"]), str(info["wait_policy"])
        if load is not None:
            loads = _start_load(load, load_procs)
            time.sleep(LOAD_SETTLE_S)
        child.stdin.write(b"go\n")
        for _ in range(int(spec["repeats"])):
            line = lines.next(time.monotonic() + timeout, json_only=True)
            if line is None:
                m.timed_out = child.poll() is None
                if not m.timed_out:
                    m.error = "the measuring process ended early"
                break
            m.seconds.append(float(json.loads(line)["seconds"]))
    finally:
        _stop(loads + [child])
        errlog.close()
    return m


def _default_bundle(out_dir: Path) -> Path:
    """A synthetic room (relight.synthetic.make_room defaults, 96x128, 64 samples), written once."""
    from relight.synthetic import make_room
    from relight.writer import write_bundle

    path = out_dir / "room-bundle"
    if not (path / "bundle.usda").exists():
        write_bundle(path, make_room(), overwrite=True)
    return path


def _environment(backend: str) -> dict:
    from .bench import _cpu_model

    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {"cpu": _cpu_model(), "usable_cpus": usable_cpus(), "default_threads": default_threads(ONNX_RESERVED_CORES if backend == "onnx" else RESERVED_CORES),
            "python": platform.python_version(), "platform": platform.platform(), "loadavg_at_start": load}


def run_contention(bundle: str | os.PathLike | None, out_dir: str | os.PathLike, *, look: str | None = None,
                   mode: str | None = None, configs: tuple[str, ...] = DEFAULT_CONFIGS, load: str = "busy",
                   load_procs: int | None = None, repeats: int = 3, timeout: float = 120.0,
                   backend: str = "torch", progress: bool = True) -> dict:
    """Measure every configuration idle and loaded; write contention.json / .txt / .png into
    ``out_dir``; return the result dict. ``bundle`` None: a synthetic room written into out_dir.
    ``mode`` None: delta where the bundle declares composite:delta, else direct."""
    from relight.reader import open_bundle

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if load not in LOAD_KINDS:
        raise ValueError(f"load {load!r}: use one of {', '.join(LOAD_KINDS)}")
    for c in configs:
        if c not in ("stock", "default"):
            parse_threads(c, f"configuration {c!r}")
    n_load = usable_cpus() if load_procs is None else int(load_procs)
    if n_load < 1 or repeats < 1 or timeout <= 0:
        raise ValueError("load_procs and repeats must be >= 1 and timeout > 0")
    path = Path(bundle) if bundle is not None else _default_bundle(out)
    b = open_bundle(path)
    if mode is None:
        mode = "delta" if "composite:delta" in b.manifest.features else "direct"
    m = b.manifest
    env = _environment(backend)
    rows: list[Measurement] = []
    for c in configs:
        spec = {"config": c, "backend": backend, "bundle": str(path), "look": None if look is None else str(look),
                "mode": mode, "repeats": repeats}
        for cond in (None, load):
            if progress:
                print(f"  {c:>8} {'idle' if cond is None else cond + ' load':>10} ...", end="", flush=True, file=sys.stderr)
            r = _measure(spec, cond, n_load, timeout)
            rows.append(r)
            if progress:
                what = r.error or " ".join([f"{s:.2f} s" for s in r.seconds] +
                                           ([f"a render took > {timeout:g} s"] if r.timed_out else []))
                print(f" {r.threads} threads, {r.wait_policy}: {what}", file=sys.stderr)
    try:
        env["loadavg_at_end"] = list(os.getloadavg())
    except OSError:
        pass
    result = {"bundle": str(path), "size": [m.width, m.height], "mode": mode, "look": look, "backend": backend,
              "load": load, "load_procs": n_load, "repeats": repeats, "timeout_s": timeout,
              "environment": env, "measurements": [], "summary": []}
    for r in rows:
        d = asdict(r)
        d["median"] = r.median
        result["measurements"].append(d)
    result["summary"] = summarize(result)
    (out / "contention.json").write_text(json.dumps(result, indent=2))
    (out / "contention.txt").write_text(report(result))
    _plot(out / "contention.png", result)
    return result


def summarize(result: dict) -> list[dict]:
    """Per configuration: median idle and loaded seconds and their ratio, from
    ``result["measurements"]``; ``ratio_to_best_idle``: loaded / the fastest idle median of all
    configurations. A render cut off at the timeout counts as taking the timeout: the
    loaded median and the ratio are then lower bounds (``loaded_timed_out``)."""
    out = []
    ms = result["measurements"]
    for c in dict.fromkeys(m["config"] for m in ms):
        idle = next(m for m in ms if m["config"] == c and m["load"] is None)
        busy = next(m for m in ms if m["config"] == c and m["load"] is not None)
        idle_s = statistics.median(idle["seconds"]) if idle["seconds"] else None
        loaded = busy["seconds"] + ([result["timeout_s"]] if busy["timed_out"] else [])
        loaded_s = statistics.median(loaded) if loaded else None
        ratio = loaded_s / idle_s if idle_s and loaded_s is not None else None
        out.append({"config": c, "threads": busy["threads"] or idle["threads"],
                    "wait_policy": busy["wait_policy"] or idle["wait_policy"], "idle_s": idle_s,
                    "loaded_s": loaded_s, "ratio": ratio, "loaded_timed_out": busy["timed_out"],
                    "error": idle["error"] or busy["error"]})
    idles = [r["idle_s"] for r in out if r["idle_s"]]
    for r in out:  # against the fastest idle configuration: what the load costs a user who picked well
        r["ratio_to_best_idle"] = r["loaded_s"] / min(idles) if idles and r["loaded_s"] is not None else None
    return out


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def report(result: dict) -> str:
    """The summary table as text."""
    env = result["environment"]
    lines = [f"relight bench-contention: {result['bundle']} ({result['size'][0]}x{result['size'][1]}, mode "
             f"{result['mode']}, backend {result['backend']})",
             f"CPU {env['cpu']}, usable cores {env['usable_cpus']}, load average at start {env.get('loadavg_at_start')}",
             f"load: {result['load_procs']} x {result['load']} process(es); median of {result['repeats']} render(s); "
             "idle = without the added load (other work on the machine goes on)",
             "",
             f"{'config':>8} {'threads':>7} {'wait':>8} {'idle s':>8} {'loaded s':>9} {'loaded/idle':>11} "
             f"{'loaded/best idle':>16}"]
    for s in result["summary"]:
        cut = ">" if s["loaded_timed_out"] else ""
        lines.append(f"{s['config']:>8} {s['threads']:>7} {s['wait_policy']:>8} {_fmt(s['idle_s'], '.3f'):>8} "
                     f"{cut + _fmt(s['loaded_s'], '.3f'):>9} {cut + _fmt(s['ratio'], '.2f'):>11} "
                     f"{cut + _fmt(s['ratio_to_best_idle'], '.2f'):>16}"
                     + (f"  ({s['error']})" if s["error"] else ""))
    if any(s["loaded_timed_out"] for s in result["summary"]):
        lines.append(f">: a render did not finish within {result['timeout_s']:g} s and counts as {result['timeout_s']:g} s "
                     "(a lower bound)")
    return "\n".join(lines) + "\n"


def _plot(path: Path, result: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["summary"]
    fig, ax = plt.subplots(figsize=(1.6 * len(rows) + 2.5, 3.6), dpi=120)
    xs = range(len(rows))
    w = 0.38
    idle = [s["idle_s"] or 0.0 for s in rows]
    busy = [s["loaded_s"] or 0.0 for s in rows]
    ax.bar([x - w / 2 for x in xs], idle, w, label="idle (no added load)", color="#4c72b0")
    ax.bar([x + w / 2 for x in xs], busy, w, label=f"{result['load_procs']} x {result['load']} load", color="#dd8452")
    for x, s in zip(xs, rows):
        if s["ratio"] is not None:
            ax.annotate(f"{'>' if s['loaded_timed_out'] else ''}{s['ratio']:.1f}x", (x + w / 2, max(s["loaded_s"], 1e-6)), ha="center", va="bottom", fontsize=8)
    ax.set_xticks(list(xs), [f"{s['config']}\n{s['threads']} thr, {s['wait_policy']}" for s in rows], fontsize=8)
    if max(idle + busy) > 0:
        ax.set_yscale("log")
    ax.set_ylabel("render time (s)")
    ax.set_title(f"render time under CPU contention ({result['backend']}, {result['size'][0]}x{result['size'][1]}, "
                 f"{result['mode']})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _configs_arg(text: str) -> tuple[str, ...]:
    items = tuple(t.strip() for t in text.split(",") if t.strip())
    if not items:
        raise argparse.ArgumentTypeError("give configurations such as stock,default,1,2")
    for c in items:
        if c not in ("stock", "default"):
            try:
                parse_threads(c, f"configuration {c!r}")
            except ValueError as e:
                raise argparse.ArgumentTypeError(f"{e}; or 'stock' / 'default'") from None
    return items


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return v


def cmd_contention(a: argparse.Namespace) -> int:
    res = run_contention(a.bundle, a.output, look=a.look, mode=a.mode, configs=a.configs, load=a.load,
                         load_procs=a.load_procs, repeats=a.repeats, timeout=a.timeout, backend=a.backend,
                         progress=not a.quiet)
    print(report(res), end="")
    print(f"wrote {Path(a.output) / 'contention.json'}, contention.txt, contention.png")
    return 0


def add_contention_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench-contention", help="benchmark: render time with a competing CPU load, as a ratio to idle",
                       description="Time the same renders without and with a competing CPU load (default: one "
                                   "busy process per usable core) for each thread configuration, and report "
                                   "loaded / idle. Each configuration runs in a fresh process. Writes "
                                   "contention.json, contention.txt and contention.png. A benchmark: it asserts "
                                   "no times.")
    p.add_argument("bundle", nargs="?", default=None, help="bundle to render (default: a synthetic room)")
    p.add_argument("--look", default=None, help="Look JSON (default: the bundle's base look)")
    p.add_argument("--mode", choices=("direct", "delta"), default=None, help="default: delta where the bundle allows it")
    p.add_argument("--configs", type=_configs_arg, default=DEFAULT_CONFIGS, metavar="LIST",
                   help="comma-separated: stock (torch's / onnxruntime's own settings), default (relight's), "
                        "or thread counts (default stock,default,1,2)")
    p.add_argument("--load", choices=LOAD_KINDS, default="busy",
                   help="busy: Python busy loops; torch: processes running torch ops with torch's defaults")
    p.add_argument("--load-procs", type=_positive_int, default=None, metavar="N",
                   help="competing processes (default: one per usable core)")
    p.add_argument("--repeats", type=_positive_int, default=3, help="timed renders per measurement (default 3)")
    p.add_argument("--timeout", type=_positive_float, default=120.0, metavar="S",
                   help="seconds one render may take before the measurement ends (default 120)")
    p.add_argument("--backend", choices=("torch", "onnx"), default="torch")
    p.add_argument("-o", "--output", default="out/bench-contention", help="output folder (default out/bench-contention)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.set_defaults(fn=cmd_contention)
