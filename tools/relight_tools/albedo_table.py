"""Build relight/data/specular_albedo_1.{json,f32}: the table of E1, E5 (spec/shading.md §10.2) that
runtimes interpolate for energy compensation (grid and lookup: :mod:`relight.energy`).

Node values come from the conformance oracle's fp64 quadrature of the definition
(:func:`relight_conformance.oracle.specular_albedo_terms`, 3e-8 accurate), so the table's error is
its interpolation error alone; it is measured here against the same quadrature at points drawn
independently of the grid (log-uniform s in [0, 1e6], mu_o uniform and uniform in sqrt, half each)
and written into the json, where the spec's tolerance and the conformance cases read it.

    python -m relight_tools.albedo_table [--out DIR] [--alpha N] [--mu N] [--check N]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from relight.energy import TABLE_NAME, grid_mu, albedo_terms, table_from_arrays

__all__ = ["ALPHA_MIN", "KAPPA", "MU_WEIGHT", "build_nodes", "measure_error", "write_table", "main"]

#: alpha = sqrt(2/(s+2)) at the largest shininess a Look may set (look.md §3: 1e6).
ALPHA_MIN = math.sqrt(2.0 / (1e6 + 2.0))
#: The mu axis follows the grazing structure at mu_o ~ KAPPA alpha with weight MU_WEIGHT, and is
#: uniform in mu with the rest (relight.energy). Chosen by measurement on 32 x 32 and 64 x 64 grids
#: (worst interpolation error over 400 random points: kappa 2, w 0.5 -> 5.6e-3 at 32 x 32; a pure
#: alpha-scaled axis, w = 1, fails at large s and mu ~ 0.4, where E5 ~ (1 - mu)^5 varies).
KAPPA = 2.0
MU_WEIGHT = 0.5
#: mu of the node y = 0: the limit mu -> 0+ (E1 -> 1); the quadrature is exact to 3e-8 down to 1e-7.
MU_FLOOR = 1e-8


def build_nodes(n_alpha: int, n_mu: int, progress=None) -> np.ndarray:
    """(E1, E5) float64 [n_alpha, n_mu, 2] at the nodes of relight.energy's grid."""
    from relight_conformance.oracle import specular_albedo_terms

    e = np.zeros((n_alpha, n_mu, 2))
    for i in range(n_alpha):
        alpha = ALPHA_MIN ** (1.0 - i / (n_alpha - 1))
        s = max(0.0, 2.0 / (alpha * alpha) - 2.0)
        for j in range(n_mu):
            mu = max(MU_FLOOR, grid_mu(j / (n_mu - 1), alpha, KAPPA, MU_WEIGHT))
            e[i, j] = specular_albedo_terms(s, mu)
        if progress:
            progress(f"E1/E5: alpha row {i + 1}/{n_alpha} (s = {s:.6g})")
    return e


def _meta(n_alpha: int, n_mu: int) -> dict:
    return {"version": 1, "definition": "spec/shading.md §10.2", "channels": ["E1", "E5"],
            "layout": "float32 little-endian, C order [nAlpha, nMu, 2]",
            "grid": {"nAlpha": n_alpha, "nMu": n_mu, "alphaMin": ALPHA_MIN, "kappa": KAPPA, "w": MU_WEIGHT}}


def measure_error(payload: np.ndarray, meta: dict, n_points: int, seed: int = 1) -> dict:
    """Interpolation error of the float32 table against the oracle's quadrature at ``n_points``
    points (log-uniform s in [0, 1e6]; mu_o uniform for half of them, uniform in sqrt(mu_o) for the
    other half, which samples the grazing range densely)."""
    from relight_conformance.oracle import specular_albedo_terms

    table = table_from_arrays(payload.astype("<f4").astype(np.float64), meta)
    rng = np.random.default_rng(seed)
    errs = []
    for k in range(n_points):
        s = float(math.expm1(rng.uniform(0.0, math.log1p(1e6))))
        u = float(rng.uniform(1e-6, 1.0))
        mu = u * u if k % 2 else u
        e1, e5 = specular_albedo_terms(s, mu)
        g1, g5 = albedo_terms(s, mu, table)
        errs.append(max(abs(float(g1) - e1), abs(float(g5) - e5)))
    errs = np.sort(np.array(errs))
    return {"points": n_points, "seed": seed, "maxAbs": float(errs[-1]), "p99Abs": float(errs[int(0.99 * (n_points - 1))]),
            "medianAbs": float(errs[n_points // 2]),
            "how": "max over E1 and E5 of |bilinear lookup of the float32 table - oracle quadrature|"}


def write_table(out_dir: Path, payload: np.ndarray, meta: dict) -> tuple[Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    pj, pf = out_dir / f"{TABLE_NAME}.json", out_dir / f"{TABLE_NAME}.f32"
    pf.write_bytes(np.ascontiguousarray(payload, dtype="<f4").tobytes())
    pj.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return pj, pf


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[2] / "sdk_python" / "relight" / "data")
    ap.add_argument("--alpha", type=int, default=96, help="alpha nodes (default 96)")
    ap.add_argument("--mu", type=int, default=96, help="mu nodes (default 96)")
    ap.add_argument("--check", type=int, default=2000, help="random points for the error measurement")
    a = ap.parse_args(argv)
    t0 = time.time()
    e = build_nodes(a.alpha, a.mu, progress=lambda m: print(f"{m} {time.time() - t0:.0f}s", file=sys.stderr, flush=True))
    meta = _meta(a.alpha, a.mu)
    meta["interpolationError"] = measure_error(e, meta, a.check)
    pj, pf = write_table(a.out, e, meta)
    print(f"wrote {pj} and {pf}: {json.dumps(meta['interpolationError'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
