"""``relight render`` and ``relight bench`` (plugin of relight.cli: ``add_commands(subparsers)``).

``relight render BUNDLE --look LOOK --mode MODE -o OUT.exr`` is also the protocol of the
conformance runner (conformance/README.md): BUNDLE is a directory or a ``.usdz``; a refused input
(a RelightError) exits 1 with the refusal line ``RB-XXX-NNN: relight render: ...`` as the first
line of stderr (printed by relight.cli.main); any other failure (a bad argument, an unwritable
output) exits non-zero with a message that does not start with a rule id. Nothing is written
unless the render succeeds (the image goes to a temporary file beside OUT, renamed at the end).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

__all__ = ["add_commands", "cmd_render", "OUTPUT_KINDS", "shading_rate_arg"]

OUTPUT_KINDS = (".exr", ".png")

_PNG_NOTE = ("PNG output is tone mapped for viewing with relight.imageio.to_srgb8: the linear image is "
             "multiplied by 2^EXPOSURE, clamped to [0, 1], encoded with the sRGB transfer function "
             "(IEC 61966-2-1) and rounded to 8 bits. EXR output is the linear float32 image "
             "(R, G, B) times 2^EXPOSURE (default 0: unchanged).")


#: Largest exposure magnitude in stops: 2^EV must be a normal float32 (exponents -126..127), or
#: the scale itself is 0 or inf before it meets a pixel.
MAX_EXPOSURE_EV = 126.0


def exposure_arg(text: str) -> float:
    """argparse type of ``--exposure``: a finite number of stops within +-MAX_EXPOSURE_EV."""
    try:
        ev = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of stops, e.g. 1.5 or -2") from None
    if not math.isfinite(ev) or abs(ev) > MAX_EXPOSURE_EV:
        raise argparse.ArgumentTypeError(f"{text!r} is outside [-{MAX_EXPOSURE_EV:g}, {MAX_EXPOSURE_EV:g}] stops; "
                                         "the image is multiplied by 2^EV")
    return ev


def _write_output(out: Path, kind: str, img, ev: float) -> None:
    """The image to ``out``; the writers are atomic and verified (relight.files.atomic_output): any
    failure raises OutputError naming -o and leaves no file."""
    import numpy as np

    from relight.imageio import to_srgb8, write_exr_rgb, write_png

    if kind == ".png":
        write_png(out, to_srgb8(img, ev), arg="-o")
        return
    scaled = img if ev == 0.0 else (img * np.float32(2.0 ** ev)).astype(np.float32)
    if not np.isfinite(scaled).all():
        raise ValueError(f"--exposure {ev:g}: the scaled image overflows float32; use a smaller exposure")
    write_exr_rgb(out, scaled, arg="-o")


def shading_rate_arg(text: str) -> int:
    """argparse type of ``--shading-rate``: a whole number >= 1 (whether it divides the bundle's
    S is checked by the renderer: relight.errors.InvalidRequest)."""
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of shading cells per pixel side, "
                                         "e.g. 1 or 2") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: the shading rate is at least 1 (one cell per pixel)")
    return k


def cmd_render(a: argparse.Namespace) -> int:
    """``relight render``. A request that is invalid for the bundle (spec/analytic.md §1: a shading
    rate that does not divide its S; relight.errors.InvalidRequest, from either backend) exits 2 like a bad
    argument, with one line ``relight render: --shading-rate K: ...`` and no image."""
    from relight.errors import InvalidRequest

    try:
        return _render(a)
    except InvalidRequest as e:
        print(f"relight render: --shading-rate {a.shading_rate}: {e.detail}", file=sys.stderr)
        return 2


def _render(a: argparse.Namespace) -> int:
    from relight.files import check_output

    out = check_output(a.output, "-o", suffix=".exr")
    kind = out.suffix.lower()
    if kind not in OUTPUT_KINDS:
        raise ValueError(f"-o {out}: unsupported extension {out.suffix!r}; use .exr (linear float) or .png (sRGB 8-bit)")
    if a.look is not None and Path(a.look).is_dir():
        raise ValueError(f"--look {a.look}: is a folder; give a Look JSON file")
    from .renderer import Renderer

    compile_ = {"auto": None, "on": True, "off": False}[a.compile]
    if a.backend == "onnx":
        import time

        from relight.onnx.runtime import OnnxRenderer

        providers = {"cpu": ["CPUExecutionProvider"], "cuda": ["CUDAExecutionProvider", "CPUExecutionProvider"]}.get(a.device)
        if providers is None:
            raise ValueError(f"--device {a.device!r}: use cpu or cuda")
        ro = OnnxRenderer(a.bundle, providers=providers, threads=a.threads, estimator=a.estimator,
                          prefilter=a.prefilter, shading_rate=a.shading_rate)
        t0 = time.perf_counter()
        img = ro.render(a.look, a.mode, indirect=False if a.no_indirect else None)
        ms = (time.perf_counter() - t0) * 1e3
        _write_output(out, kind, img, float(a.exposure))
        if not a.quiet:
            m = ro.bundle.manifest
            print(f"wrote {out} ({m.width}x{m.height}, mode {a.mode}, onnxruntime {providers[0]}, {ro.threads} threads): "
                  f"render {ms:.1f} ms",
                  file=sys.stderr)
        return 0
    r = Renderer(a.bundle, device=a.device, compile=compile_, threads=a.threads,
                 indirect=False if a.no_indirect else None, estimator=a.estimator, prefilter=a.prefilter,
                 shading_rate=a.shading_rate)
    img = r.render(a.look, a.mode)  # never non-finite: the renderer refuses such an image (RB-SHD-001)
    _write_output(out, kind, img, float(a.exposure))
    st = r.stats
    if not a.quiet:
        print(f"wrote {out} ({r.manifest.width}x{r.manifest.height}, mode {a.mode}, {r.device}, {r.threads} threads): "
              f"render {st.seconds * 1e3:.1f} ms, {st.pairs / 1e6:.2f} M sample pairs, load {r.load_seconds:.2f} s"
              + (f", estimator {r.estimator}" if r.estimator != "mc" else "")
              + (", prefiltered" if r.prefilter else "")
              + (f", shading rate {r.shading_rate}" if r.shading_rate != r.scene.rate else ""),
              file=sys.stderr)
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    from relight.cli import device_arg
    from relight.threads import MAX_DEFAULT_THREADS, THREADS_ENV, threads_arg

    p = sub.add_parser("render", help="re-shade a bundle with a Look (direct or delta mode) to EXR or PNG",
                       description="Render a Look on a bundle (spec/shading.md). " + _PNG_NOTE,
                       epilog="Exit status 0 on success; 1 on a rejected input, with the first line of stderr "
                              "starting with the rule id (e.g. 'RB-LOOK-002: ...'); nothing is written then.")
    p.add_argument("bundle", help="bundle directory, its bundle.usda, or a .usdz")
    p.add_argument("--look", default=None, help="Look JSON file (default: the bundle's base look)")
    p.add_argument("-o", "--output", required=True, help="output image: .exr (linear) or .png (tone mapped)")
    p.add_argument("--mode", choices=("direct", "delta"), default="direct",
                   help="direct: relit direct light only; delta: beauty + D(look) - D(base), plus the re-shaded "
                        "indirect light where the bundle declares composite:indirect (default direct)")
    p.add_argument("--no-indirect", action="store_true",
                   help="delta mode without re-shading the stored indirect light of a bundle declaring "
                        "composite:indirect (spec/indirect.md): beauty + D(look) - D(base) as spec 1.0, for comparison")
    p.add_argument("--device", default="cpu", type=device_arg, help="cpu, cuda or cuda:N (default cpu)")
    p.add_argument("--backend", choices=("torch", "onnx"), default="torch",
                   help="torch: relight.render.Renderer; onnx: the exported graph on onnxruntime (relight.onnx)")
    p.add_argument("--exposure", type=exposure_arg, default=0.0, metavar="EV",
                   help="exposure in stops: the image is multiplied by 2^EV before writing (default 0)")
    p.add_argument("--compile", choices=("auto", "on", "off"), default="auto",
                   help="torch.compile the shading kernel (auto: for renders of >= 2e8 sample pairs)")
    p.add_argument("--threads", type=threads_arg, default=None, metavar="N",
                   help=f"CPU threads of the renderer (torch intra-op, or the onnxruntime session); default: "
                        f"${THREADS_ENV}, else $OMP_NUM_THREADS, else the usable physical cores less one, "
                        f"at least 1 and at most {MAX_DEFAULT_THREADS}")
    p.add_argument("--estimator", choices=("mc", "analytic"), default="mc",
                   help="mc: the stored samples (spec/shading.md §11, default); analytic: closed-form light per "
                        "light with ratio-estimated shadows (spec/analytic.md)")
    p.add_argument("--prefilter", action="store_true",
                   help="prefilter normal and height maps (mip pyramid, trilinear lookup, Toksvig; spec/analytic.md)")
    p.add_argument("--shading-rate", type=shading_rate_arg, default=None, metavar="K",
                   help="shade K x K cells per pixel (K must divide the bundle's max(ssGeometry, ssUV); default: "
                        "every shading subsample). A K that does not divide it is an invalid request: exit 2")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary line on stderr")
    p.set_defaults(fn=cmd_render)

    from .bench import add_bench_command
    from .contention import add_contention_command

    add_bench_command(sub)
    add_contention_command(sub)
