"""ONNX runtime against the torch renderer, on the same machine in one run: parity and speed.

``relight bench-onnx [-o DIR] [--quick]`` renders the same bundles and looks with both runtimes and
reports time per render (median after a warm-up), max and mean absolute difference, and the graph's
size and operator count; writes JSON, CSV and a PNG bar chart.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from relight.files import atomic_output, check_output, write_text

__all__ = ["run_onnx_bench", "run_estimator_bench", "ESTIMATOR_VARIANTS", "add_commands"]


def _median_ms(fn, repeats: int) -> tuple[float, np.ndarray]:
    out = fn()  # warm-up (and the image we compare)
    if repeats == 0:
        return float("nan"), out
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), out


def _scenes(quick: bool) -> list[tuple[str, dict]]:
    if quick:
        return [("room 48x64 1x1 SS, 64 samples", dict(width=48, height=64, samples=64, page_size=16))]
    return [
        ("room 101x135 1x1 SS, 64 samples", dict(width=101, height=135, samples=64, page_size=32)),
        ("room 101x135 2x2/4x4 SS, 64 samples, window", dict(width=101, height=135, ss_geometry=2, ss_uv=4,
                                                             samples=64, page_size=32, rect_light=True)),
        ("room 202x270 1x1 SS, 128 samples, curved", dict(width=202, height=270, samples=128, page_size=32, curved=True)),
    ]


def run_onnx_bench(out: Path, quick: bool = False, repeats: int = 3) -> dict:
    import onnx
    import torch

    from .. import write_bundle
    from ..render import Renderer
    from ..synthetic import make_room
    from .graph import build_graph
    from .runtime import OnnxRenderer

    out.mkdir(parents=True, exist_ok=True)
    model = build_graph()
    graph_bytes = len(model.SerializeToString())
    rows = []
    look = {"relightLook": "1.0", "surfaces": {"BackWall": {"baseColor": [0.3, 0.45, 0.7], "shininess": 500.0}}}
    with tempfile.TemporaryDirectory() as tmp:
        for name, kw in _scenes(quick):
            path = Path(tmp) / f"b{len(rows)}"
            write_bundle(path, make_room(**kw))
            tr = Renderer(path, device="cpu")
            orr = OnnxRenderer(path)
            # A new look each call: the torch renderer caches per-surface results of a look it has
            # seen, and the point here is the cost of real re-shading, not of a cache hit.
            counter = iter(range(10**6))

            def fresh() -> dict:
                k = next(counter)
                return {"relightLook": "1.0", "surfaces": {"BackWall": {"baseColor": [0.3, 0.45, 0.7],
                                                                         "shininess": 500.0 + k}}}

            _, t_img = _median_ms(lambda: tr.render(look, "direct"), 0)
            _, o_img = _median_ms(lambda: orr.render(look, "direct"), 0)
            t_ms, _ = _median_ms(lambda: tr.render(fresh(), "direct"), repeats)
            o_ms, _ = _median_ms(lambda: orr.render(fresh(), "direct"), repeats)
            d = np.abs(np.asarray(t_img, np.float64) - o_img)
            peak = float(np.abs(t_img).max())
            rows.append({"scene": name, "torch_ms": t_ms, "onnx_ms": o_ms, "onnx_over_torch": o_ms / t_ms,
                         "max_abs_diff": float(d.max()), "mean_abs_diff": float(d.mean()), "peak": peak})
            print(f"{name:<48} torch {t_ms:9.1f} ms   onnx {o_ms:9.1f} ms   (x{o_ms / t_ms:.2f})   "
                  f"max|diff| {d.max():.2e} (peak {peak:.2f})   mean|diff| {d.mean():.2e}")
    result = {
        "machine": {"cpu": _cpu(), "python": platform.python_version(), "torch": torch.__version__,
                    "torch_threads": torch.get_num_threads()},
        "graph": {"bytes": graph_bytes, "nodes": len(model.graph.node), "opset": model.opset_import[0].version,
                  "ops": sorted({n.op_type for n in model.graph.node})},
        "repeats": repeats, "rows": rows,
    }
    write_text(out / "onnx_vs_torch.json", json.dumps(result, indent=2) + "\n")
    f = io.StringIO(newline="")
    w = csv.DictWriter(f, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    write_text(out / "onnx_vs_torch.csv", f.getvalue())
    _plot(out / "onnx_vs_torch.png", rows)
    print(f"graph: {graph_bytes} bytes, {len(model.graph.node)} nodes, opset {model.opset_import[0].version}; "
          f"wrote {out}/onnx_vs_torch.{{json,csv,png}}")
    return result


#: (label, OnnxRenderer options) of ``relight bench-onnx --estimators``: the Monte Carlo estimator at
#: full rate (the spec 1.0 image), at shading rate 1, and prefiltered at rate 1; the analytic
#: estimator at full rate, with prefiltering, and with prefiltering at shading rates 2 and 1.
ESTIMATOR_VARIANTS = [
    ("mc, rate S", dict()),
    ("mc, rate 1", dict(shading_rate=1)),
    ("mc + prefilter, rate 1", dict(prefilter=True, shading_rate=1)),
    ("analytic, rate S", dict(estimator="analytic")),
    ("analytic + prefilter, rate S", dict(estimator="analytic", prefilter=True)),
    ("analytic + prefilter, rate 2", dict(estimator="analytic", prefilter=True, shading_rate=2)),
    ("analytic + prefilter, rate 1", dict(estimator="analytic", prefilter=True, shading_rate=1)),
]


def run_estimator_bench(bundle: Path, out: Path, look: str | None = None, mode: str = "direct", threads: int = 1,
                        repeats: int = 3) -> dict:
    """ONNX analytic against ONNX Monte Carlo on one bundle, same run, same session options
    (``threads`` intra-op threads): the median time of a full render (D(base) recomputed each time
    in delta mode) per variant of :data:`ESTIMATOR_VARIANTS` whose shading rate divides the
    bundle's S and is not S itself (that is the full-rate variant), and each
    image's difference to the Monte Carlo full-rate one (not an error: neither is ground truth;
    error against Mitsuba is ``relight bench-estimators``'s). Writes estimators.json and .png."""
    from .runtime import OnnxRenderer

    from ..reader import open_bundle

    out.mkdir(parents=True, exist_ok=True)
    m = open_bundle(bundle).manifest
    S = max(m.ss_geometry, m.ss_uv)
    rows, ref = [], None
    for label, opts in ESTIMATOR_VARIANTS:
        k = opts.get("shading_rate")
        if k is not None and (S % k or k == S):
            continue
        r = OnnxRenderer(bundle, threads=threads, **opts)

        def render() -> np.ndarray:
            r.clear_cache()
            return r.render(look, mode)

        ms, img = _median_ms(render, repeats)
        if ref is None:
            ref = img
        d = np.abs(np.asarray(img, np.float64) - ref)
        peak = float(np.abs(ref).max())
        st = r._analytic.stats if r._analytic is not None else {}
        rows.append({"variant": label, **opts, "ms": ms, "threads": r.threads,
                     "max_abs_diff_to_mc_of_peak": float(d.max()) / peak, "mean_abs_diff_to_mc_of_peak": float(d.mean()) / peak,
                     "representatives": int(len(r.work)), **st})
        print(f"{label:<32} {ms:9.1f} ms   ({r.threads} threads, {len(r.work)} shaded subsamples)   "
              f"|diff to mc, rate S| max {rows[-1]['max_abs_diff_to_mc_of_peak']:.2e}, "
              f"mean {rows[-1]['mean_abs_diff_to_mc_of_peak']:.2e} of the peak")
    base = rows[0]["ms"]
    for row in rows:
        row["speedup_vs_mc"] = base / row["ms"]
    result = {"machine": {"cpu": _cpu(), "python": platform.python_version()}, "bundle": str(bundle),
              "size": [m.width, m.height], "ss": [m.ss_geometry, m.ss_uv],
              "samples": [l.num_samples for l in m.lights], "look": look, "mode": mode, "repeats": repeats, "rows": rows}
    write_text(out / "estimators.json", json.dumps(result, indent=2) + "\n")
    _plot_estimators(out / "estimators.png", rows, f"{Path(bundle).name} {m.width}x{m.height}, {threads} thread(s)")
    print(f"wrote {out}/estimators.{{json,png}}")
    return result


def _plot_estimators(path: Path, rows: list[dict], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5))
    y = np.arange(len(rows))
    ax.barh(y, [r["ms"] for r in rows])
    ax.set_yticks(y, [r["variant"] for r in rows], fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("ms per render (median), log scale")
    ax.set_title("relight ONNX runtime: analytic vs Monte Carlo graph, same run\n" + title, fontsize=9)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _plot(path: Path, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5))
    y = np.arange(len(rows))
    ax.barh(y - 0.2, [r["torch_ms"] for r in rows], height=0.4, label="torch (CPU)")
    ax.barh(y + 0.2, [r["onnx_ms"] for r in rows], height=0.4, label="onnxruntime (CPU)")
    ax.set_yticks(y, [r["scene"] for r in rows], fontsize=8)
    ax.set_xlabel("ms per render (median)")
    ax.legend()
    ax.set_title("relight: ONNX runtime vs torch renderer, same machine, same run")
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def add_commands(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("bench-onnx", help="ONNX runtime vs torch renderer: parity and time per render (JSON, CSV, PNG)")
    b.add_argument("-o", "--output", default="out/bench-onnx", help="output folder")
    b.add_argument("--quick", action="store_true", help="one small scene (seconds)")
    b.add_argument("--repeats", type=int, default=3, help="timed renders per point after one warm-up")
    b.add_argument("--estimators", metavar="BUNDLE", default=None,
                   help="instead: time the analytic graph against the Monte Carlo graph on BUNDLE (estimators.json, .png)")
    b.add_argument("--look", default=None, help="with --estimators: the Look to render (default: the base look)")
    b.add_argument("--mode", choices=("direct", "delta"), default="direct",
                   help="with --estimators (default direct: one D(look) per render)")
    b.add_argument("--threads", type=int, default=1, help="with --estimators: intra-op threads of every session (default 1)")

    def run(a: argparse.Namespace) -> int:
        out = check_output(a.output, "-o", kind="dir")
        if a.estimators:
            run_estimator_bench(Path(a.estimators), out, a.look, a.mode, a.threads, a.repeats)
        else:
            run_onnx_bench(out, a.quick, a.repeats)
        return 0

    b.set_defaults(fn=run)
