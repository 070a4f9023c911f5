"""The ``relight`` command line."""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

from .codes import render_rules_markdown
from .errors import RelightError

__all__ = ["main", "device_arg"]

#: Devices the renderers run on (relight.render.Renderer: "cpu" or "cuda", "cuda:N" for GPU N).
_DEVICE = re.compile(r"cpu|cuda(:[0-9]+)?")


def device_arg(text: str) -> str:
    """argparse type of every ``--device``: cpu, cuda or cuda:N, checked here so that a typo gets
    one line naming the option instead of torch's list of every device type it knows."""
    if not _DEVICE.fullmatch(text.strip()):
        raise argparse.ArgumentTypeError(f"{text!r} is not a device of the renderer; use cpu, cuda or cuda:N")
    return text.strip()


def _cmd_validate(a: argparse.Namespace) -> int:
    from .validate import validate

    rep = validate(a.path)
    if a.json:
        print(rep.to_json())
    else:
        print(rep.to_text())
    return 0 if rep.ok else 1


def _cmd_info(a: argparse.Namespace) -> int:
    from .info import bundle_info, format_info
    from .reader import open_bundle

    d = bundle_info(open_bundle(a.path))
    print(json.dumps(d, indent=2) if a.json else format_info(d))
    return 0


def _cmd_pack(a: argparse.Namespace) -> int:
    from .files import check_output
    from .package import pack

    out = pack(a.dir, check_output(a.output, "-o", suffix=".usdz"), arg="-o")
    print(f"wrote {out} ({out.stat().st_size / 1e6:.3f} MB)")
    return 0


def _cmd_rules(a: argparse.Namespace) -> int:
    print(render_rules_markdown(), end="")
    return 0


def _cmd_demo(a: argparse.Namespace) -> int:
    from .files import check_output

    check_output(a.output, "-o", kind="dir")
    if not a.synthetic:
        try:
            from relight_tools.demo import run_demo as full_demo  # needs the tools and torch extras
        except ImportError as e:
            print(f"relight demo: the full demo needs {e.name!r} (pip install 'relight[all]'); "
                  "running the synthetic bundle demo instead", file=sys.stderr)
        else:
            full_demo(Path(a.output), size=a.size)
            return 0
    from .demo import run_demo

    run_demo(Path(a.output), size=a.size)
    return 0


#: Modules that add subcommands (renderers, converters, conformance). Each has
#: ``add_commands(subparsers)``; a module whose optional dependencies are not installed is skipped,
#: and its commands then answer with the pip extra to install.
PLUGINS: dict[str, tuple[str, list[str]]] = {
    "relight.render.cli": ("torch", ["render", "bench", "bench-contention"]),
    "relight.onnx.cli": ("onnx", ["export-onnx", "bench-onnx"]),
    "relight_conformance.cli": ("test", ["conformance"]),
    "relight_tools.cli": ("tools", ["bake", "import-aovs", "maps", "reference", "compare", "ltc-fit"]),
}


def _add_plugins(sub: argparse._SubParsersAction) -> None:
    import importlib

    for module, (extra, commands) in PLUGINS.items():
        why = ""
        try:
            mod = importlib.import_module(module)
        except ImportError as e:
            missing = e.name or ""
            if module == missing or module.startswith(missing + "."):
                why = f"not part of this installation ({module} is missing)"
            else:
                why = f"needs optional dependency {missing!r}: pip install 'relight[{extra}]'"
        except Exception as e:  # a broken plugin must not take the whole CLI down
            why = f"failed to load ({type(e).__name__}: {e})"
        if why:
            for c in commands:
                if c not in sub.choices:
                    s = sub.add_parser(c, help=f"({why})")
                    s.set_defaults(fn=lambda a, why=why: _unavailable(a, why))
            continue
        mod.add_commands(sub)


def _unavailable(a: argparse.Namespace, why: str) -> int:
    print(f"relight {a.cmd}: {why}", file=sys.stderr)
    return 2


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (usage is one ``--help`` away); subcommands inherit it."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _os_error_line(e: OSError) -> str:
    """One located line for a failed file operation: OutputError says it all; others name the file."""
    from .files import OutputError

    if isinstance(e, OutputError) or not e.filename:
        return str(e).splitlines()[0] if str(e) else type(e).__name__
    both = f"{e.filename} -> {e.filename2}" if e.filename2 else f"{e.filename}"
    return f"{both}: {e.strerror or e}"


def main(argv: list[str] | None = None) -> int:
    p = _Parser(prog="relight", description="Relight Bundle SDK: re-shade pre-rendered images.")
    sub = p.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("validate", help="check a bundle against every rule of the spec (exit 1 on errors)")
    v.add_argument("path", help="bundle directory, its bundle.usda, or a .usdz")
    v.add_argument("--json", action="store_true", help="machine-readable report")
    v.set_defaults(fn=_cmd_validate)
    i = sub.add_parser("info", help="resolution, lights, samples, surfaces and bytes per part")
    i.add_argument("path")
    i.add_argument("--json", action="store_true")
    i.set_defaults(fn=_cmd_info)
    k = sub.add_parser("pack", help="package a bundle directory as one .usdz")
    k.add_argument("dir")
    k.add_argument("-o", "--output", required=True, help="output .usdz path")
    k.set_defaults(fn=_cmd_pack)
    r = sub.add_parser("rules", help="print the rule/issue-code registry as Markdown")
    r.set_defaults(fn=_cmd_rules)
    d = sub.add_parser("demo", help="bake the demo bathroom, re-shade several looks, write PNGs and an HTML page")
    d.add_argument("-o", "--output", default="out/demo", help="output folder (default out/demo)")
    d.add_argument("--size", choices=("tiny", "small"), default="tiny",
                   help="tiny: the 101x135 bathroom (seconds); small: 808x1080 like the seed (minutes)")
    d.add_argument("--synthetic", action="store_true",
                   help="only the numpy-built synthetic room bundle (no Mitsuba, no renderer)")
    d.set_defaults(fn=_cmd_demo)
    _add_plugins(sub)
    a, extra = p.parse_known_args(argv)
    if extra and not getattr(a, "accepts_extra", False):
        p.error(f"unrecognized arguments: {' '.join(extra)}")
    a.extra = extra
    try:
        return int(a.fn(a))
    except RelightError as e:  # a refusal: the rule id starts the line (conformance/README.md)
        print(e.refusal_line(f"relight {a.cmd}"), file=sys.stderr)
        return 1
    except (FileExistsError, ValueError) as e:
        print(f"relight {a.cmd}: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # an output that cannot be written (relight.files.OutputError), a file not read
        print(f"relight {a.cmd}: {_os_error_line(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"relight {a.cmd}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a bug: still one line; RELIGHT_TRACEBACK=1 shows where
        if os.environ.get("RELIGHT_TRACEBACK"):
            raise
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        print(f"relight {a.cmd}: internal error ({type(e).__name__}: {first}); please report it with the command "
              "line (RELIGHT_TRACEBACK=1 prints the traceback)", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
