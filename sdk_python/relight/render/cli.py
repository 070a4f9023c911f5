"""``relight render`` and ``relight bench`` (plugin of relight.cli: ``add_commands(subparsers)``).

``relight render BUNDLE --look LOOK --mode MODE -o OUT.exr`` is also the protocol of the
conformance runner: on any rejection it exits non-zero with a coded message and writes nothing
(the image is written to a temporary file beside OUT and renamed only after a successful render).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from pathlib import Path

__all__ = ["add_commands", "cmd_render", "OUTPUT_KINDS"]

OUTPUT_KINDS = (".exr", ".png")

_PNG_NOTE = ("PNG output is tone mapped for viewing with relight.imageio.to_srgb8: the linear image is "
             "multiplied by 2^EXPOSURE, clamped to [0, 1], encoded with the sRGB transfer function "
             "(IEC 61966-2-1) and rounded to 8 bits. EXR output is the linear float32 image "
             "(R, G, B) times 2^EXPOSURE (default 0: unchanged).")


def _write_atomic(path: Path, write) -> None:
    """Write through a temporary file in the target folder, then rename: a failure leaves nothing."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _write_output(out: Path, kind: str, img, ev: float) -> None:
    import numpy as np

    from relight.imageio import to_srgb8, write_exr_rgb, write_png

    if kind == ".png":
        _write_atomic(out, lambda p: write_png(p, to_srgb8(img, ev)))
    else:
        scaled = img if ev == 0.0 else (img * np.float32(2.0 ** ev)).astype(np.float32)
        _write_atomic(out, lambda p: write_exr_rgb(p, scaled))


def cmd_render(a: argparse.Namespace) -> int:
    out = Path(a.output)
    kind = out.suffix.lower()
    if kind not in OUTPUT_KINDS:
        raise ValueError(f"output {out}: unsupported extension {out.suffix!r}; use .exr (linear float) or .png (sRGB 8-bit)")
    if out.exists() and out.is_dir():
        raise ValueError(f"output {out} is a directory")
    if not math.isfinite(float(a.exposure)):
        raise ValueError(f"--exposure {a.exposure!r}: must be a finite number of stops")
    import numpy as np

    from .renderer import Renderer

    compile_ = {"auto": None, "on": True, "off": False}[a.compile]
    if a.backend == "onnx":
        import time

        from relight.onnx.runtime import OnnxRenderer

        providers = {"cpu": ["CPUExecutionProvider"], "cuda": ["CUDAExecutionProvider", "CPUExecutionProvider"]}.get(a.device)
        if providers is None:
            raise ValueError(f"--device {a.device!r}: use cpu or cuda")
        ro = OnnxRenderer(a.bundle, providers=providers)
        t0 = time.perf_counter()
        img = ro.render(a.look, a.mode)
        ms = (time.perf_counter() - t0) * 1e3
        if not np.isfinite(img).all():
            raise ValueError(f"render of {a.bundle} produced non-finite values; nothing written")
        _write_output(out, kind, img, float(a.exposure))
        if not a.quiet:
            m = ro.bundle.manifest
            print(f"wrote {out} ({m.width}x{m.height}, mode {a.mode}, onnxruntime {providers[0]}): render {ms:.1f} ms",
                  file=sys.stderr)
        return 0
    r = Renderer(a.bundle, device=a.device, compile=compile_)
    img = r.render(a.look, a.mode)
    if not np.isfinite(img).all():  # never expected (spec §15); refuse rather than write garbage
        raise ValueError(f"render of {a.bundle} produced non-finite values; nothing written")
    _write_output(out, kind, img, float(a.exposure))
    st = r.stats
    if not a.quiet:
        print(f"wrote {out} ({r.manifest.width}x{r.manifest.height}, mode {a.mode}, {r.device}): "
              f"render {st.seconds * 1e3:.1f} ms, {st.pairs / 1e6:.2f} M sample pairs, load {r.load_seconds:.2f} s",
              file=sys.stderr)
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="re-shade a bundle with a Look (direct or delta mode) to EXR or PNG",
                       description="Render a Look on a bundle (spec/shading.md). " + _PNG_NOTE,
                       epilog="Exit status 0 on success; 1 with a coded message (e.g. RB-LOOK-002) on any "
                              "rejected input, in which case nothing is written.")
    p.add_argument("bundle", help="bundle directory, its bundle.usda, or a .usdz")
    p.add_argument("--look", default=None, help="Look JSON file (default: the bundle's base look)")
    p.add_argument("-o", "--output", required=True, help="output image: .exr (linear) or .png (tone mapped)")
    p.add_argument("--mode", choices=("direct", "delta"), default="direct",
                   help="direct: relit direct light only; delta: beauty + D(look) - D(base) (default direct)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--backend", choices=("torch", "onnx"), default="torch",
                   help="torch: relight.render.Renderer; onnx: the exported graph on onnxruntime (relight.onnx)")
    p.add_argument("--exposure", type=float, default=0.0, metavar="EV",
                   help="exposure in stops: the image is multiplied by 2^EV before writing (default 0)")
    p.add_argument("--compile", choices=("auto", "on", "off"), default="auto",
                   help="torch.compile the shading kernel (auto: for renders of >= 2e8 sample pairs)")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary line on stderr")
    p.set_defaults(fn=cmd_render)

    from .bench import add_bench_command

    add_bench_command(sub)
