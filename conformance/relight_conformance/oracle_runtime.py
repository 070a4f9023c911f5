"""The oracle as a runtime under the conformance protocol (conformance/README.md):

    python -m relight_conformance.oracle_runtime BUNDLE --look LOOK.json --mode direct|delta -o OUT.exr
        [--estimator mc|analytic] [--prefilter] [--shading-rate K]

It refuses every bundle the validator finds an error in (a reader MUST refuse an invalid bundle,
spec/README.md §2.1), every invalid look, and delta mode on a bundle without composite:delta
(RB-BTY-003); it then renders with the float64 oracle and writes a FLOAT EXR (R, G, B) atomically,
so a refusal or a failure never leaves an output file. BUNDLE is a directory or a ``.usdz``.
``--estimator``, ``--prefilter`` and ``--shading-rate`` are the runtime request of
spec/analytic.md (the float64 analytic oracle, :mod:`.analytic_oracle`); a shading rate that does
not divide the bundle's S is a bad argument (exit 1, no refusal line).

A refusal exits 1 with the refusal line ``RB-XXX-NNN: python -m relight_conformance.oracle_runtime:
LOCATION: MESSAGE`` on stderr (for an invalid bundle: the validator's first error, the codes of
the others appended); any other failure (a bad argument, an unreadable path) exits 1 with a
message that does not start with a rule id.

It is slow (pure numpy, one subsample at a time) and meant for the conformance suite's tiny cases,
not for production images.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from relight import FEATURES, open_bundle, require_features, validate
from relight.errors import Location, RelightError
from relight.imageio import write_exr_rgb
from relight.reader import Bundle

from . import oracle

__all__ = ["main", "run", "check_bundle", "RUNTIME_NAME"]

RUNTIME_NAME = "relight-conformance-oracle"
_PROG = "python -m relight_conformance.oracle_runtime"


def check_bundle(path: str) -> None:
    """Refuse a bundle with any validator error (the first error is raised, all are named)."""
    rep = validate(path)
    if not rep.ok:
        first = rep.errors[0]
        more = "" if len(rep.errors) == 1 else f" (and {len(rep.errors) - 1} more error(s): " + \
            ", ".join(sorted({f.code for f in rep.errors[1:]})) + ")"
        raise RelightError.from_finding(dataclasses.replace(first, message=first.message + more))


def run(bundle_path: str, look_path: str, mode: str, estimator: str = "mc", prefilter: bool = False,
        shading_rate: int | None = None) -> np.ndarray:
    """Check the inputs and render; returns float64 [H, W, 3]. Raises RelightError or ValueError
    for input the runtime refuses (ValueError also for a shading rate that does not divide S)."""
    if mode not in ("direct", "delta"):
        raise ValueError(f"--mode must be 'direct' or 'delta', got {mode!r}")
    bundle: Bundle = open_bundle(bundle_path)
    require_features(bundle.manifest, FEATURES, RUNTIME_NAME)
    check_bundle(bundle_path)
    if mode == "delta" and "composite:delta" not in bundle.manifest.features:
        raise RelightError("RB-BTY-003", Location(file="bundle.usda", pointer="/customLayerData/relight/features"),
                           detail=f"it declares {sorted(bundle.manifest.features)}")
    look = oracle.load_look_file(look_path, bundle.manifest)
    # never non-finite: oracle.render refuses (RB-SHD-001)
    return oracle.render(bundle, look, mode, estimator=estimator, prefilter=prefilter, shading_rate=shading_rate)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=_PROG, description="The float64 conformance oracle as a relight runtime.")
    p.add_argument("bundle", help="bundle directory, bundle.usda or .usdz")
    p.add_argument("--look", required=True, help="look JSON file")
    p.add_argument("--mode", required=True, choices=("direct", "delta"), help="composite mode (shading.md §13)")
    p.add_argument("-o", "--output", required=True, help="output EXR (R, G, B FLOAT)")
    p.add_argument("--estimator", choices=("mc", "analytic"), default="mc",
                   help="direct-light estimator (spec/analytic.md §1; default mc, shading.md §11)")
    p.add_argument("--prefilter", action="store_true", help="prefiltered normal maps (spec/analytic.md §6)")
    p.add_argument("--shading-rate", type=int, metavar="K",
                   help="K x K shading cells per pixel, K dividing max(ssGeometry, ssUV) (spec/analytic.md §5)")
    a = p.parse_args(argv)
    try:
        img = run(a.bundle, a.look, a.mode, a.estimator, a.prefilter, a.shading_rate)
        write_exr_rgb(a.output, img.astype(np.float32), arg="-o")  # atomic and verified
    except RelightError as e:
        print(e.refusal_line(_PROG), file=sys.stderr)
        return 1
    except (ValueError, OSError) as e:
        print(f"{_PROG}: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
