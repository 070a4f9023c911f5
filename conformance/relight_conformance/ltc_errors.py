"""The error of the approximations spec/analytic.md §9 allows, on each `analytic` case, against
the exact integrals of the oracle: the figure the case's tolerance is derived from (§8.2).

    python -m relight_conformance.ltc_errors [--cases DIR] [--filter GLOB]

For every analytic-estimator case it renders the case twice with :func:`.analytic_oracle.direct_image`
in float64 -- once with the exact integrals (the expected image) and once with the integrals
replaced by the approximations of §9: IA1, IA2 by the LTC table the runtimes read
(``relight.ltc.ltc_polygon_integral``), IB1 of a disc by the equal-area 32-gon, IB3 by
``relight.ltc.ib3_approximation`` -- and prints the conformance metric between the two. Everything
else (the ratio estimator, prefiltering, cells) is identical in both, so the figure isolates the
integrals' approximation. This module is a measurement, not the oracle: the oracle never imports
relight.ltc.
"""

from __future__ import annotations

import argparse
import fnmatch
import math
import sys
from pathlib import Path

import numpy as np

import relight

from . import analytic_oracle as A
from . import cases as C
from . import oracle as O
from .build import DEFAULT_CASES_DIR
from .metric import relative_error

__all__ = ["DISC_VERTICES", "approximate_integrals", "case_error", "main"]

#: K of the runtimes' disc polygon (sdk_python/relight/render/analytic.py DISC_POLYGON_VERTICES).
DISC_VERTICES = 32


def _polygon(shape: A.LightShape) -> np.ndarray:
    if shape.kind == "rect":
        return shape.corners()
    from .analytic_errors import disc_polygon

    return disc_polygon(shape, DISC_VERTICES)


def approximate_integrals(points: list, shapes: list[A.LightShape]) -> np.ndarray:
    """The §9 approximations of (IA1, IA2, IB1, IB3) [P, 4], the same contract as
    :func:`.analytic_oracle.integrals`."""
    from relight import ltc

    out = np.zeros((len(points), 4))
    for k, (pt, shape) in enumerate(zip(points, shapes)):
        x, n, N, s = pt.x, pt.n, pt.N, pt.s
        if not float(shape.n_l @ (x - shape.centre)) > 0:
            continue
        poly = _polygon(shape) - x
        wo = -x / np.linalg.norm(x)
        spec = ltc.ltc_polygon_integral(poly, n, wo, s, N_hat=N)
        out[k, :2] = spec * 2 * math.pi / (s + 2)
        out[k, 2] = ltc.lambert_polygon_integral(poly, n, N_hat=N)
        out[k, 3] = ltc.ib3_approximation(poly, n, wo, N_hat=N)
    return out


def case_error(spec: C.CaseSpec, cases_dir: Path = DEFAULT_CASES_DIR) -> float:
    """The metric (max |approx - exact| / max(peak, floor)) between the case's image with the §9
    approximations and with the exact integrals, float64."""
    b = relight.open_bundle(cases_dir / "bundles" / spec.bundle)
    look = O.load_look_file(str(cases_dir / "looks" / f"{spec.look}.json"), b.manifest)
    imgs = []
    for integrate in (None, approximate_integrals):
        def direct(i, mats, lights, integrate=integrate):
            return A.direct_image(i, mats, lights, spec.estimator, spec.prefilter, spec.shading_rate, integrate)
        inp = O.load_inputs(b)
        d_look = direct(inp, O.effective_materials(b, look), O._lights_under(inp, look))
        if spec.mode == "delta":
            base = O.base_look(b)
            d_look = inp.beauty + (d_look - direct(inp, O.effective_materials(b, base), O._lights_under(inp, base)))
        imgs.append(d_look)
    return relative_error(imgs[0], imgs[1], C.REFERENCE_FLOOR)[0]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m relight_conformance.ltc_errors", description=__doc__.splitlines()[0])
    p.add_argument("--cases", default=str(DEFAULT_CASES_DIR), help="a built suite (for its bundles and looks)")
    p.add_argument("--filter", default="analytic/*", help="case id glob (default analytic/*)")
    a = p.parse_args(argv)
    for spec in C.CASES:
        if spec.estimator != "analytic" or not fnmatch.fnmatchcase(spec.id, a.filter):
            continue
        err = case_error(spec, Path(a.cases))
        print(f"{spec.id:36s} {err:10.3g}   tolerance {spec.tolerance:g} ({spec.tolerance_reason})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
