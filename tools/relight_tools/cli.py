"""``relight`` subcommands of the converters: bake, import-aovs, maps, reference, compare, bench-scenes,
bench-estimators.

:func:`add_commands` is called by ``relight.cli``; every command raises ValueError (SceneError is
one) for bad input, which ``relight`` prints and turns into exit status 1.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["add_commands"]

_HELP_FORMAT = argparse.ArgumentDefaultsHelpFormatter


def _split_ids(text: str) -> list[str]:
    ids = [t.strip() for t in text.split(",") if t.strip()]
    if not ids:
        raise ValueError("--surfaces needs at least one shape id")
    return ids


def _cmd_bake(a: argparse.Namespace) -> int:
    from relight.files import check_output

    from .bake import BakeOptions, bake, parse_precision, parse_samples

    check_output(a.output, "-o", kind="dir")
    o = BakeOptions(samples=parse_samples(a.samples), ss_geometry=a.ss_geometry, ss_uv=a.ss_uv,
                    page_size=a.page_size, precision=parse_precision(a.precision), beauty_spp=a.beauty_spp,
                    max_depth=a.max_depth, indirect=a.indirect, indirect_spp=a.indirect_spp,
                    indirect_order=a.indirect_order, indirect_fold=a.indirect_fold, indirect_cap=a.indirect_cap, seed=a.seed, progress=not a.quiet, validate=not a.no_validate)
    r = bake(a.scene, _split_ids(a.surfaces), a.output, o, base_look=a.base_look, overwrite=a.force)
    print(f"wrote {r.path}")
    t = r.timings
    print("  " + ", ".join(f"{k} {v:.2f} s" for k, v in t.items()))
    print(f"  {r.rays:,} shadow rays; mixed pages per light: " + ", ".join(f"{k} {v}" for k, v in r.mixed_pages.items()))
    print(f"  max_depth {r.max_depth}; " + (f"{r.indirect_terms} indirect terms" if r.indirect_terms else "no indirect terms"))
    for w in r.warnings:
        print(f"  {w}")
    return 0


def _cmd_reference(a: argparse.Namespace) -> int:
    from relight.files import check_output

    from .reference import ReferenceOptions, render_reference, write_reference

    check_output(a.output, "-o", suffix=".exr")
    o = ReferenceOptions(spp=a.spp, direct_only=a.direct_only, max_depth=a.max_depth, seed=a.seed,
                         progress=not a.quiet)
    img = render_reference(a.scene, a.look, o, surfaces=_split_ids(a.surfaces) if a.surfaces else None)
    p = write_reference(a.output, img)
    print(f"wrote {p} ({img.shape[1]}x{img.shape[0]}, {a.spp} spp, {'direct only' if a.direct_only else 'full'})")
    return 0


def _cmd_compare(a: argparse.Namespace) -> int:
    from relight.files import check_output

    from .compare import compare_images, format_metrics, metrics_json, read_rgb_exr, write_heatmap

    if a.heatmap:
        check_output(a.heatmap, "--heatmap", suffix=".png")
    m, heat = compare_images(read_rgb_exr(a.a), read_rgb_exr(a.b), with_flip=not a.no_flip)
    if a.heatmap and heat is not None:
        write_heatmap(a.heatmap, heat)
        m["heatmap"] = str(a.heatmap)
    print(metrics_json(m) if a.json else format_metrics(m))
    return 0


def _cmd_maps(a: argparse.Namespace) -> int:
    from relight.files import check_output

    from .mapgen import KINDS, write_maps

    check_output(a.output, "-o", kind="dir")
    kinds = [k.strip() for k in a.kind.split(",")] if a.kind else list(KINDS)
    idx = write_maps(a.output, kinds, size=a.size, seed=a.seed, formats=tuple(f.strip() for f in a.formats.split(",")))
    print(f"wrote {len(idx['maps'])} map sets ({a.size}x{a.size}) to {a.output}: {', '.join(idx['maps'])}")
    return 0


def _cmd_import_aovs(a: argparse.Namespace) -> int:
    from relight.files import check_output

    from .aovs import import_aovs

    check_output(a.output, "-o", kind="dir")
    r = import_aovs(a.passes, a.shadows, a.description, a.output, page_size=a.page_size, naming=a.naming,
                    overwrite=a.force, progress=not a.quiet)
    print(f"wrote {r}")
    return 0


def _cmd_ltc_fit(a: argparse.Namespace) -> int:
    from .ltc_fit import run_args

    return run_args(a)


def add_commands(sub: argparse._SubParsersAction) -> None:
    from .indirect import DEFAULT_FOLD, DEFAULT_ORDER, DEFAULT_SPP, FOLDS

    """Add bake, import-aovs, maps, reference, compare, bench-scenes and bench-estimators to ``relight``'s subparsers."""
    b = sub.add_parser("bake", help="bake a Mitsuba 3 scene into a bundle (G-buffers, visibility, beauty)",
                       formatter_class=_HELP_FORMAT,
                       description="Bake a Mitsuba 3 XML scene: area lights on disk/rectangle shapes become the "
                       "bundle's lights, the shapes named by --surfaces its re-shadable surfaces.")
    b.add_argument("scene", help="Mitsuba 3 scene XML")
    b.add_argument("--surfaces", required=True, help="re-shadable shape ids, comma-separated (surface ids 1.. in order)")
    b.add_argument("-o", "--output", required=True, help="bundle directory to write")
    b.add_argument("--samples", default="64",
                   help="light samples: COUNT for every light, and/or LIGHT=COUNT per light, e.g. 64,Window=256")
    b.add_argument("--ss-geometry", type=int, default=2, help="geometry supersampling per axis (1..16)")
    b.add_argument("--ss-uv", type=int, default=4, help="UV supersampling per axis (1..16)")
    b.add_argument("--page-size", type=int, default=32, help="visibility page edge in geometry subsamples")
    b.add_argument("--precision", default="half",
                   help="'float', 'half' (normal and tangent half), or e.g. position=float,normal=half,tangent=float")
    b.add_argument("--beauty-spp", type=int, default=256, help="path-traced beauty samples per pixel (0: no beauty)")
    b.add_argument("--max-depth", type=int, default=None,
                   help="path length of the beauty and the indirect terms, Mitsuba's meaning (-1 unbounded); "
                   "default: the scene's integrator max_depth")
    b.add_argument("--indirect", action=argparse.BooleanOptionalAction, default=None,
                   help="store the indirect irradiance terms (composite:indirect, spec/indirect.md) so that delta "
                   "mode re-shades indirect light; default: on when a beauty is baked")
    b.add_argument("--indirect-spp", type=int, default=DEFAULT_SPP, help="indirect paths per pixel")
    b.add_argument("--indirect-order", type=int, default=DEFAULT_ORDER,
                   help="bounces counted exactly in the indirect terms (0: re-shade the same incident light)")
    b.add_argument("--indirect-fold", default=DEFAULT_FOLD, choices=FOLDS,
                   help="paths with more bounces: 'last' adds them to the exponent of the order-th bounce's surface, "
                   "'truncate' stops counting (spec/indirect.md §3)")
    b.add_argument("--indirect-cap", type=int, default=None,
                   help="largest total degree of a term with --indirect-fold last; default: max_depth - 2")
    b.add_argument("--seed", type=int, default=0, help="seed of the light samples and the beauty")
    b.add_argument("--base-look", default=None,
                   help="Look JSON overriding the surfaces' default materials (maps relative to the file)")
    b.add_argument("--force", action="store_true", help="replace an existing output")
    b.add_argument("--no-validate", action="store_true", help="skip relight validate at the end")
    b.add_argument("--quiet", action="store_true", help="no progress bars")
    b.set_defaults(fn=_cmd_bake)

    r = sub.add_parser("reference", help="ground-truth render of a scene with the spec's shading model",
                       formatter_class=_HELP_FORMAT)
    r.add_argument("scene", help="Mitsuba 3 scene XML")
    r.add_argument("--look", default=None, help="Look JSON (surfaces and lights named like the bake names them)")
    r.add_argument("--spp", type=int, default=256, help="samples per pixel")
    r.add_argument("--direct-only", action="store_true",
                   help="direct light only (emitter sampling), to compare with the 'direct' composite")
    r.add_argument("--surfaces", default=None, help="re-shadable shape ids (default: the look's and relight BSDFs)")
    r.add_argument("--max-depth", type=int, default=8, help="path length (full mode)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("-o", "--output", required=True, help="output EXR")
    r.add_argument("--quiet", action="store_true", help="no progress bars")
    r.set_defaults(fn=_cmd_reference)

    c = sub.add_parser("compare", help="PSNR, relative MSE and HDR-FLIP between two EXR images",
                       formatter_class=_HELP_FORMAT)
    c.add_argument("a", help="reference EXR")
    c.add_argument("b", help="test EXR")
    c.add_argument("--heatmap", default=None, help="write the FLIP error map (magma) as PNG")
    c.add_argument("--json", action="store_true", help="machine-readable output")
    c.add_argument("--no-flip", action="store_true", help="skip FLIP")
    c.set_defaults(fn=_cmd_compare)

    m = sub.add_parser("maps", help="procedural height, normal, albedo and mask maps (PNG 16-bit, EXR)",
                       formatter_class=_HELP_FORMAT)
    m.add_argument("-o", "--output", required=True, help="output folder")
    m.add_argument("--kind", default=None,
                   help="comma-separated kinds (default all): tiles, tiles-small, tiles-large, subway, hexagon, "
                   "pyramid, sphere, wood")
    m.add_argument("--size", type=int, default=512, help="texels per side")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--formats", default="png,exr", help="png and/or exr")
    m.set_defaults(fn=_cmd_maps)

    i = sub.add_parser("import-aovs", help="build a bundle from a renderer's EXR passes and shadow masks",
                       formatter_class=_HELP_FORMAT,
                       description="Build a bundle from DCC render passes: an EXR with position, normal, UV, "
                       "optional tangent and object id; a folder of per-light-sample shadow masks; and a JSON "
                       "with camera, lights, samples and surfaces. See relight_tools/aovs.py for the formats.")
    i.add_argument("passes", help="multi-channel EXR with the G-buffer passes at the supersampled resolution")
    i.add_argument("--shadows", required=True, help="folder of shadow masks <light>_<sample>.png|exr (1 = lit)")
    i.add_argument("--description", required=True, help="lights + camera + surfaces JSON")
    i.add_argument("-o", "--output", required=True, help="bundle directory to write")
    i.add_argument("--naming", default="auto", choices=("auto", "relight", "cycles", "arnold", "redshift"),
                   help="pass naming convention")
    i.add_argument("--page-size", type=int, default=32)
    i.add_argument("--force", action="store_true")
    i.add_argument("--quiet", action="store_true")
    i.set_defaults(fn=_cmd_import_aovs)

    lf = sub.add_parser("ltc-fit", help="fit the LTC table of relight/ltc.py (writes ltc_relight_1.json and .f32)",
                        formatter_class=_HELP_FORMAT)
    from .ltc_fit import add_arguments as _ltc_arguments

    _ltc_arguments(lf)
    lf.set_defaults(fn=_cmd_ltc_fit)

    from .accuracy import add_bench_scenes_command
    from .estimator_bench import add_bench_estimators_command

    add_bench_scenes_command(sub)
    from .indirect_study import add_indirect_study_command

    add_indirect_study_command(sub)
    add_bench_estimators_command(sub)


if __name__ == "__main__":  # pragma: no cover
    from relight.cli import main

    sys.exit(main(sys.argv[1:]))

