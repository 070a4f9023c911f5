"""A deliberately broken oracle runtime, for testing that the suite catches known bugs (test-only).

    python conformance/tests/broken_runtime.py --bug NAME BUNDLE --look LOOK --mode MODE -o OUT.exr

Each bug replaces one function of the oracle (or of its runtime wrapper) by a wrong version:

- double-cosine: the seed's eqs 4.2-4.4, the receiver cosine applied twice (f cos_i * cos_i);
- seed-normal-decode: the seed's 8/16-bit decoding c/255*2-1 (c/65535*2-1): a flat texel tilts;
- two-sided-lights: lights emit from both faces (|cos_l|, the seed's |cos theta'|);
- half-world-positions: positions rounded to half in world space (the seed's storage), not camera-relative;
- sdk-png-loader: PNG maps with colour premultiplied by alpha (relight.maps' old behaviour);
- no-validation: the bundle validator is skipped (invalid bundles are shaded or crash);
- nan-pixel: one output pixel is NaN;
- half-output: the image is written with HALF channels (rounding 2^-11 of each value);
- wrong-size: the image loses its last column;
- traceback: refusals surface as an unhandled exception;
- silent-refusal: refusals exit 1 without a message;
- misnamed-rule: a refusal for RB-GB-005 (non-unit normals) names RB-GB-004 (non-finite values).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from relight.errors import RelightError
from relight_conformance import oracle, oracle_runtime


def _double_cosine() -> None:
    right = oracle.f_cos_i

    def f_cos_i(mat, n, wo, wi, cos_i):
        return right(mat, n, wo, wi, cos_i) * cos_i[:, None]

    oracle.f_cos_i = f_cos_i


def _seed_normal_decode() -> None:
    def decode_normal_codes(codes: np.ndarray) -> np.ndarray:
        full = 255.0 if codes.dtype == np.uint8 else 65535.0
        return codes.astype(np.float64) / full * 2.0 - 1.0

    oracle.decode_normal_codes = decode_normal_codes


def _two_sided() -> None:
    oracle.emitter_cosine = lambda cos_l: (cos_l != 0, np.abs(cos_l))


def _half_world() -> None:
    right = oracle.load_inputs

    def load_inputs(bundle, dtype=np.float64):
        inp = right(bundle, dtype)
        cov = inp.gid != 0
        world = (inp.P + inp.c).astype(np.float16).astype(np.float64)
        inp.P = np.where(cov[..., None], world - inp.c, inp.P).astype(dtype)
        return inp

    oracle.load_inputs = load_inputs


def _sdk_png_loader() -> None:
    from relight.maps import load_image

    def premultiplied(data, name):
        # What relight.maps did before it asked OpenImageIO for unassociated alpha.
        px = load_image(data, name)
        if px.ndim == 3 and px.shape[2] == 4:
            a = px[..., 3:4].astype(np.float64) / np.iinfo(px.dtype).max
            px = px.copy()
            px[..., :3] = np.rint(px[..., :3] * a).astype(px.dtype)
        return px

    oracle.read_png = premultiplied


def _no_validation() -> None:
    oracle_runtime.check_bundle = lambda path: None


def _nan_pixel() -> None:
    right = oracle_runtime.run

    def run(*a):
        img = right(*a).copy()
        img[0, 0, 1] = np.nan
        return img

    oracle_runtime.run = run


def _half_output() -> None:
    from relight.exrio import write_exr

    oracle_runtime.write_exr_rgb = lambda path, img, arg=None: write_exr(
        path, {c: np.ascontiguousarray(img[..., k]).astype(np.float16) for k, c in enumerate("RGB")}, arg=arg)


def _wrong_size() -> None:
    oracle_runtime.run = (lambda right: lambda *a: right(*a)[:, :-1])(oracle_runtime.run)


def _traceback() -> None:
    right = oracle_runtime.run

    def run(*a):
        try:
            return right(*a)
        except (RelightError, ValueError) as e:
            raise RuntimeError(f"unexpected: {e}") from e

    oracle_runtime.run = run


def _silent() -> None:
    right = oracle_runtime.run

    def run(*a):
        try:
            return right(*a)
        except (RelightError, ValueError):
            sys.exit(1)

    oracle_runtime.run = run


#: The rule id the misnamed-rule bug rewrites, and the id it reports instead.
MISNAMED = ("RB-GB-005", "RB-GB-004")


def _misnamed() -> None:
    right = oracle_runtime.run
    wrong, said = MISNAMED

    def run(*a):
        try:
            return right(*a)
        except RelightError as e:
            if e.code != wrong:
                raise
            raise RelightError.from_finding(dataclasses.replace(e.finding, code=said)) from e

    oracle_runtime.run = run


BUGS = {
    "double-cosine": _double_cosine, "seed-normal-decode": _seed_normal_decode, "two-sided-lights": _two_sided,
    "half-world-positions": _half_world, "sdk-png-loader": _sdk_png_loader, "no-validation": _no_validation,
    "nan-pixel": _nan_pixel, "half-output": _half_output, "wrong-size": _wrong_size, "traceback": _traceback,
    "silent-refusal": _silent, "misnamed-rule": _misnamed,
}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bug", required=True, choices=sorted(BUGS))
    a, rest = p.parse_known_args()
    BUGS[a.bug]()
    return oracle_runtime.main(rest)


if __name__ == "__main__":
    sys.exit(main())
