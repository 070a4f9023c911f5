"""``relight export-onnx``: write the shading graph (Monte Carlo, or ``--estimator analytic``)."""

from __future__ import annotations

import argparse

from relight.files import check_output, write_bytes

__all__ = ["add_commands"]


def _export(a: argparse.Namespace) -> int:
    from .analytic_graph import build_analytic_graph
    from .graph import GRAPH_FEATURES, build_graph

    unknown = sorted(set(a.features or []) - set(GRAPH_FEATURES))
    if unknown:
        raise ValueError(f"--features {unknown} are not supported by the graph; it supports {list(GRAPH_FEATURES)}")
    out = check_output(a.output, "-o", suffix=".onnx")
    model = build_analytic_graph() if a.estimator == "analytic" else build_graph()
    blob = model.SerializeToString()  # what onnx.save writes for a graph without external data
    write_bytes(out, blob, "-o")
    ops = sorted({n.op_type for n in model.graph.node})
    print(f"wrote {out}: {out.stat().st_size} bytes, {len(model.graph.node)} nodes, opset "
          f"{model.opset_import[0].version}, ops {', '.join(ops)}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("export-onnx", help="write the shading stage as an ONNX graph (spec/onnx.md)")
    e.add_argument("-o", "--output", required=True, help="output .onnx path")
    e.add_argument("--features", nargs="*", help="features the graph must support (checked; the one graph supports all 1.0 features)")
    e.add_argument("--estimator", choices=("mc", "analytic"), default="mc",
                   help="mc: the Monte Carlo graph (spec/onnx.md §1-§4, default); analytic: the analytic "
                        "estimator's graph (spec/onnx.md §5)")
    e.set_defaults(fn=_export)
    from .bench import add_commands as add_bench

    add_bench(sub)
