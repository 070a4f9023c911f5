"""``relight indirect-study``: what the indirect terms buy in delta mode, against Mitsuba (issue #13).

For every demo scene, a *diffuse colour change*: the three walls from the scene's grey to the demo's
blue (:data:`LOOK_COLOR`, the colour of the demo look "subway tiles, blue"), nothing else changed
(same normal maps, reflectivity, R0, shininess). Ground truth: Mitsuba's ``path`` integrator on the
changed look (the ``relight`` BSDF on the re-shadable surfaces, the scene's ``max_depth``), rendered as
two independent halves so that its own noise is measured too.

Compared composites, all built from *ideal* (exact, high-spp Mitsuba) parts, so that what is measured
is the composite model and not the bake's discretisation:

* ``delta``: the 1.1 delta mode, beauty + D(look) - D(base); the beauty is Mitsuba ``path`` of the base
  look, D Mitsuba's ``direct`` integrator (emitter sampling only, common random numbers for the two);
* ``order D`` (D = 0, 1, ...): delta + Dind with the indirect terms of order D (spec/indirect.md §4):
  order 0 only re-shades the same incident indirect light with the new material, order 1 adds the light
  that bounced once off a re-shadable surface, and so on. The terms come from one trace of
  :class:`relight_tools.indirect.IndirectTracer` split by ordered bounce sequences up to the largest
  order, folded into each order exactly as a bake of that order folds them
  (:func:`relight_tools.indirect.fold_sequences`);
* ``order D, bundle spp``: the same with terms traced as the bake traces them by default (2 x 2
  geometry subsamples, :data:`relight_tools.indirect.DEFAULT_SPP` paths per pixel): what a default
  bundle delivers, including the terms' own noise.

Metrics on the *interior* pixels of the re-shaded walls (and, separately, of all re-shadable surfaces:
the floor is not re-shaded but receives the walls' changed bounce light): the bias, per channel and of
the luminance Y (Rec. 709), as sum(composite) / sum(truth) - 1; and mean HDR-FLIP
(:func:`relight_tools.accuracy.masked_metrics`). Storage: bytes per pixel of the indirect file as a
bundle stores it (HALF, ZIP) for each order, with the bundle's other files of a default bake beside it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from relight.files import atomic_output, write_text

__all__ = ["LOOK_COLOR", "WALLS", "StudyOptions", "blue_walls_look", "evaluate_indirect", "run_study",
           "add_indirect_study_command", "TARGET_BIAS", "TARGET_FLIP"]

#: The demo's blue (relight_tools.demo.DEMO_LOOKS, "subway tiles, blue"), as a pure colour change.
LOOK_COLOR = (0.25, 0.40, 0.62)
WALLS = ("BackWall", "LeftWall", "RightWall")
#: The issue's targets against full path tracing of the changed look.
TARGET_BIAS = 0.02
TARGET_FLIP = 0.10
_Y = np.array([0.2126, 0.7152, 0.0722])


@dataclass
class StudyOptions:
    """Sample counts. ``ref_spp``: truth (two halves) and beauty; ``direct_spp``: each direct image;
    ``terms_spp``: exact terms, paths per pixel at ``terms_ss`` x ``terms_ss`` subsamples;
    ``bundle_spp``: the default bake's terms (at 2 x 2); ``max_order``: the largest order studied."""

    ref_spp: int = 4096
    direct_spp: int = 1024
    terms_spp: int = 2048
    terms_ss: int = 2
    bundle_spp: int = 256
    max_order: int = 2
    seed: int = 0
    progress: bool = True


def blue_walls_look(surfaces: tuple[str, ...]) -> dict:
    """The studied Look: baseColor of the walls (of ``surfaces``) set to LOOK_COLOR, nothing else."""
    return {"relightLook": "1.0",
            "surfaces": {w: {"baseColor": list(LOOK_COLOR)} for w in WALLS if w in surfaces}}


def evaluate_indirect(terms: list[dict[int, int]], E: dict[int, np.ndarray], cover: dict[int, np.ndarray],
                      rt: dict[int, np.ndarray], rt_new: dict[int, np.ndarray],
                      st: dict[int, np.ndarray] | None = None, st_new: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """Dind of spec/indirect.md §4, float64 [H, W, 3], in float64 numpy (the study's own evaluation).

    E: sid -> [T, H, W, 3]; cover: sid -> c_sigma float [H, W]; rt, rt_new: sid -> effective albedo [3]
    under the base look and the new look. ``st``, ``st_new``: a specular albedo added to the
    re-shading albedo (not to kappa): the specular reflection at p of the changed incident light."""
    kappa = {s: np.where(rt[s] > 0, rt_new[s] / np.where(rt[s] > 0, rt[s], 1.0), 1.0) for s in rt}
    w = [np.prod([kappa[s] ** e for s, e in t.items()], axis=0) if t else np.ones(3) for t in terms]
    out = None
    for s, e in E.items():
        e = e.astype(np.float64)
        new = np.einsum("tc,thwc->hwc", np.asarray(w), e)
        old = e.sum(axis=0)
        a_new = rt_new[s] + (st_new[s] if st_new is not None else 0.0)
        a_old = rt[s] + (st[s] if st is not None else 0.0)
        d = cover[s][..., None] / math.pi * (a_new * new - a_old * old)
        out = d if out is None else out + d
    return out


def _metrics(truth: np.ndarray, img: np.ndarray, mask: np.ndarray) -> dict:
    from .accuracy import masked_metrics

    t = truth[mask].astype(np.float64)
    i = img[mask].astype(np.float64)
    bias_c = i.sum(0) / t.sum(0) - 1.0
    bias_y = float((i @ _Y).sum() / (t @ _Y).sum() - 1.0)
    met, fm = masked_metrics(truth, img, mask)
    return {"bias_y": bias_y, "bias_rgb": [float(v) for v in bias_c], "bias_worst": float(bias_c[np.argmax(np.abs(bias_c))]),
            "mean_flip": met["mean_flip"], "psnr_db": met["psnr_db"]}, fm


def _interior(sid: np.ndarray, ss: int, keep: set[int]) -> np.ndarray:
    """bool [H, W]: every subsample of the pixel and of its 8 neighbours has one id, in ``keep``."""
    hs, ws = sid.shape
    H, W = hs // ss, ws // ss
    b = sid.reshape(H, ss, W, ss)
    first = b[:, 0, :, 0]
    one = (b == first[:, None, :, None]).all(axis=(1, 3)) & np.isin(first, sorted(keep))
    pad, same = np.pad(one, 1), np.pad(first, 1)
    out = one.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            win = (slice(1 + dy, 1 + dy + H), slice(1 + dx, 1 + dx + W))
            out &= pad[win] & (same[win] == first)
    return out


def _grid(mi, info, ss: int):
    """The aov pass at ss x ss: (band function for trace_pixels, surface ids uint32 [H ss, W ss],
    (1 - N^.w_o)^5 float64 [H ss, W ss], w_o the unit direction to the camera)."""
    from .bake import band_frame, shadow_offset
    from .render import AovRenderer

    rend = AovRenderer(mi, info.scene, info.camera, ss, "p:position,n:sh_normal,g:geo_normal,s:shape_index")
    c = info.camera.position
    by_reg = {s.registry_id: s.surface_id for s in info.surfaces}

    def band(r0: int, r1: int):
        p_w, n_sh, n_g, sid = band_frame(rend.rows(r0, r1), c, by_reg)
        return p_w, n_sh, n_g, sid, shadow_offset(p_w)

    sids, f5 = [], []
    for r0 in range(0, rend.height, 64):
        p_w, n_sh, _, sid, _ = band(r0, min(r0 + 64, rend.height))
        wo = c - p_w
        wo /= np.maximum(np.linalg.norm(wo, axis=-1, keepdims=True), 1e-300)
        sids.append(sid)
        f5.append((1.0 - np.clip((n_sh * wo).sum(-1), 0.0, 1.0)) ** 5)
    return band, np.concatenate(sids), np.concatenate(f5)


def _cover(sid: np.ndarray, ss: int, ids: list[int]) -> dict[int, np.ndarray]:
    hs, ws = sid.shape
    b = sid.reshape(hs // ss, ss, ws // ss, ss)
    return {s: (b == s).mean(axis=(1, 3)) for s in ids}


def _exr_bytes(terms: list[dict[int, int]], E: dict[int, np.ndarray]) -> int:
    """Size of the indirect file as a bundle stores it (HALF channels, ZIP, relight.exrio.write_exr)."""
    from relight.exrio import write_exr
    from relight.format import indirect_channel

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "indirect.exr"
        write_exr(p, {indirect_channel(s, t, c): np.ascontiguousarray(E[s][t, :, :, k].astype(np.float16))
                      for s in sorted(E) for t in range(len(terms)) for k, c in enumerate("RGB")},
                  {"relight:part": "indirect"})
        return p.stat().st_size


def _study_scene(name: str, o: StudyOptions, work: Path, bar) -> dict:
    from .bake import BakeOptions, bake
    from .indirect import (
        IndirectTracer, bounce_cap, bundle_scheme, effective_albedo, project, scene_depths, specular_albedo,
        study_scheme, trace_pixels,
    )
    from .mitsuba_env import mitsuba
    from .reference import ReferenceOptions, render_reference
    from .scene import load_scene
    from .scenes import SCENES

    mi = mitsuba()
    sc = SCENES[name]
    surfaces = list(sc.surfaces)
    look = blue_walls_look(sc.surfaces)
    info = load_scene(sc.xml, surfaces)
    md, rr = scene_depths(info)
    ids = sorted(s.surface_id for s in info.surfaces)
    by_name = {s.name: s for s in info.surfaces}
    wall_ids = {by_name[w].surface_id for w in WALLS if w in by_name}
    rt = {s.surface_id: effective_albedo(s.material.base_color, s.material.reflectivity, s.material.r0)
          for s in info.surfaces}
    rt_new = dict(rt)
    for w, entry in look["surfaces"].items():
        m = by_name[w].material
        rt_new[by_name[w].surface_id] = effective_albedo(entry["baseColor"], m.reflectivity, m.r0)
    # specular albedo r Fbar (the look changes no r or R0, so it is the same under both)
    st = {s.surface_id: np.full(3, specular_albedo(s.material.reflectivity, s.material.r0)) for s in info.surfaces}
    times: dict[str, float] = {}

    def ref(tag: str, lk, spp: int, direct: bool, seed: int) -> np.ndarray:
        t = time.perf_counter()
        bar.set_postfix_str(f"{name}: {tag}")
        img = render_reference(sc.xml, lk, ReferenceOptions(spp=spp, direct_only=direct, max_depth=md, seed=seed,
                                                            progress=False), surfaces=surfaces)
        times[tag] = time.perf_counter() - t
        bar.update()
        return img

    s0 = o.seed * 1000
    halves = [ref(f"truth half {k}", look, o.ref_spp // 2, False, s0 + 11 + k) for k in (0, 1)]
    truth = (halves[0] + halves[1]) / 2
    beauty = ref("beauty", None, o.ref_spp, False, s0 + 21)
    # common random numbers: the same seed for both direct images
    d_look = ref("direct look", look, o.direct_spp, True, s0 + 31)
    d_base = ref("direct base", None, o.direct_spp, True, s0 + 31)
    delta = beauty + d_look - d_base

    # one trace split as finely as every compared scheme needs, summed per band into each scheme's terms
    cap = bounce_cap(md)
    study = study_scheme(ids, o.max_order, cap)
    schemes = {"order 0": bundle_scheme(ids, 0)}
    for D in range(1, o.max_order + 1):
        schemes[f"order {D} truncate"] = bundle_scheme(ids, D, "truncate")
        for k in sorted({D + 1, D + 2, cap} - set(range(D + 1)) if D == 1 else {cap}):
            if k <= cap:
                schemes[f"order {D} last" + ("" if k == cap else f" cap {k}")] = bundle_scheme(ids, D, "last", k)
    schemes["exact"] = None
    maps = {k: project(study, v) for k, v in schemes.items()}
    offsets, n_all = {}, 0
    for k, (terms, _) in maps.items():
        offsets[k] = (n_all, n_all + len(terms))
        n_all += len(terms)
    outputs = np.stack([m + offsets[k][0] for k, (_, m) in maps.items()], axis=1)
    traced = {}
    for tag, ss, spp, seed in (("ideal", o.terms_ss, o.terms_spp, s0 + 41), ("bundle", 2, o.bundle_spp, s0 + 43)):
        t = time.perf_counter()
        bar.set_postfix_str(f"{name}: {tag} terms ({spp} paths per pixel, {len(study.states)} states)")
        band, sid, f5 = _grid(mi, info, ss)
        tracer = IndirectTracer(mi, info, study, md, rr, outputs, n_all)
        E = trace_pixels(band, (info.camera.width, info.camera.height), ss, tracer, spp, seed, False)
        cover = _cover(sid, ss, ids)
        # view-dependent specular albedo r F(N^.w_o), averaged over each surface's subsamples of a pixel
        hs, ws = sid.shape
        blocks, f5b = sid.reshape(hs // ss, ss, ws // ss, ss), f5.reshape(hs // ss, ss, ws // ss, ss)
        st_view = {}
        for srf in info.surfaces:
            m = blocks == srf.surface_id
            mean5 = (f5b * m).sum(axis=(1, 3)) / np.maximum(m.sum(axis=(1, 3)), 1)
            st_view[srf.surface_id] = (srf.material.reflectivity * (srf.material.r0 + (1 - srf.material.r0) * mean5))[..., None]
        traced[tag] = (E, cover, sid, ss, st_view)
        times[f"{tag} terms"] = time.perf_counter() - t
        bar.update()
    _, _, sid_x, ss_x, _ = traced["ideal"]
    masks = {"walls": _interior(sid_x, ss_x, wall_ids), "re-shadable": _interior(sid_x, ss_x, set(ids))}

    bar.set_postfix_str(f"{name}: default bake (sizes)")
    t = time.perf_counter()
    res = bake(sc.xml, surfaces, work / name / "bundle", BakeOptions(indirect=False, progress=False), overwrite=True)
    times["default bake"] = time.perf_counter() - t
    W, H = info.camera.width, info.camera.height
    files = {str(p.relative_to(res.path)): p.stat().st_size for p in sorted(res.path.rglob("*")) if p.is_file()}
    bar.update()

    rows: list[dict] = []
    images: dict[str, np.ndarray] = {"truth": truth, "delta": delta}
    flips: dict[str, np.ndarray] = {}
    noise = {}
    for mk, mask in masks.items():
        met, _ = _metrics(halves[0], halves[1], mask)
        noise[mk] = {"mean_flip_half_vs_half": met["mean_flip"], "bias_y_half_vs_half": met["bias_y"]}
    storage = {}
    variants = ["delta"] + [f"{tag}: {k}{sp}" for tag in ("ideal", "bundle") for sp in ("", " +spec", " +specv")
                            for k in schemes]
    for variant in variants:
        if variant == "delta":
            img, nterms, scheme = delta, 0, None
        else:
            tag, scheme = variant.split(": ")
            spec = scheme.rsplit(" ", 1)[-1] if scheme.endswith(("+spec", "+specv")) else ""
            scheme = scheme.removesuffix(" " + spec) if spec else scheme
            E_all, cover, _, _, st_view = traced[tag]
            a, b = offsets[scheme]
            terms = maps[scheme][0]
            E = {s: E_all[s][a:b] for s in ids}
            st_v = {"": None, "+spec": st, "+specv": st_view}[spec]
            img = delta + evaluate_indirect(terms, E, cover, rt, rt_new, st_v, st_v)
            nterms = len(terms)
            if tag == "bundle" and scheme not in storage:
                nbytes = _exr_bytes(terms, E)
                storage[scheme] = {"terms": nterms, "channels": 3 * nterms * len(ids), "file_bytes": nbytes,
                                   "bytes_per_pixel": nbytes / (W * H)}
        images[variant] = img
        for mk, mask in masks.items():
            met, fm = _metrics(truth, img, mask)
            rows.append({"scene": name, "mask": mk, "variant": variant, "scheme": scheme,
                         "specular": spec if variant != "delta" else None, "terms": nterms, **met})
            if mk == "walls":
                flips[variant] = fm
    np.savez_compressed(work / name / "images.npz",
                        **{k.replace(" ", "_").replace(":", ""): v.astype(np.float32) for k, v in images.items()},
                        mask_walls=masks["walls"], mask_reshadable=masks["re-shadable"])
    return {"scene": name, "width": W, "height": H, "max_depth": md, "rr_depth": rr, "bounce_cap": cap,
            "study_states": len(study.states), "rows": rows, "noise": noise,
            "storage": storage, "bundle_files": files, "bundle_bytes_per_pixel": {k: v / (W * H) for k, v in files.items()},
            "seconds": times, "interior_pixels": {k: int(v.sum()) for k, v in masks.items()},
            "_images": images, "_flips": flips, "_mask": masks["walls"]}


def run_study(out_dir: str | os.PathLike, scenes: list[str], options: StudyOptions | None = None) -> dict:
    """Run the study; write indirect_study.json, indirect_study.txt and indirect_study.png into
    ``out_dir`` (work files under ``out_dir/indirect_work``)."""
    from .scenes import SCENES

    o = options or StudyOptions()
    for n in scenes:
        if n not in SCENES:
            raise ValueError(f"unknown scene {n!r}: use one of {', '.join(SCENES)}")
    if min(o.ref_spp, o.direct_spp, o.terms_spp, o.bundle_spp) < 2 or o.max_order < 0 or o.terms_ss < 1:
        raise ValueError("sample counts must be >= 2, max_order >= 0 and terms_ss >= 1")
    out = Path(out_dir)
    work = out / "indirect_work"
    for n in scenes:
        (work / n).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    bar = tqdm(total=8 * len(scenes), desc="relight indirect-study", unit="step", disable=not o.progress)
    per_scene = [_study_scene(n, o, work, bar) for n in scenes]
    bar.close()
    result = {"options": asdict(o), "look": {"walls": list(WALLS), "baseColor": list(LOOK_COLOR)},
              "targets": {"bias": TARGET_BIAS, "mean_flip": TARGET_FLIP}, "seconds": time.perf_counter() - t0,
              "scenes": [{k: v for k, v in s.items() if not k.startswith("_")} for s in per_scene]}
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "indirect_study.json", json.dumps(result, indent=2, default=float) + "\n")
    text = report(result)
    write_text(out / "indirect_study.txt", text + "\n")
    _picture(out / "indirect_study.png", per_scene, o.max_order)
    return result


def report(result: dict) -> str:
    """The study's table as text."""
    lines = [f"indirect study: walls -> baseColor {result['look']['baseColor']}; bias = sum(composite)/sum(truth) - 1; "
             f"targets |bias| <= {result['targets']['bias']:.0%}, mean FLIP <= {result['targets']['mean_flip']}"]
    for s in result["scenes"]:
        lines.append("")
        lines.append(f"{s['scene']} ({s['width']}x{s['height']}, max_depth {s['max_depth']}; interior pixels "
                     + ", ".join(f"{k} {v}" for k, v in s["interior_pixels"].items()) + ")")
        for mk, nz in s["noise"].items():
            lines.append(f"  truth half vs half on {mk}: mean FLIP {nz['mean_flip_half_vs_half']:.4f}, "
                         f"bias Y {nz['bias_y_half_vs_half']:+.2%}")
        lines.append(f"  {'mask':<12} {'variant':<26} {'terms':>5} {'bias Y':>8} {'worst ch':>9} {'bias R':>8} "
                     f"{'bias G':>8} {'bias B':>8} {'FLIP':>7} {'B/px':>7}")
        for r in sorted(s["rows"], key=lambda r: r["mask"] != "walls"):
            st = s["storage"].get(r["scheme"]) if r["scheme"] else None
            bpp = f"{st['bytes_per_pixel']:7.1f}" if st else " " * 7
            R, G, B = r["bias_rgb"]
            lines.append(f"  {r['mask']:<12} {r['variant']:<26} {r['terms']:>5} {r['bias_y']:>+8.2%} "
                         f"{r['bias_worst']:>+9.2%} {R:>+8.2%} {G:>+8.2%} {B:>+8.2%} {r['mean_flip']:>7.4f} {bpp}")
        other = ", ".join(f"{k} {v:.1f}" for k, v in s["bundle_bytes_per_pixel"].items())
        lines.append(f"  default bundle's other files, bytes per pixel: {other}")
    return "\n".join(lines)


def _picture(path: Path, per_scene: list[dict], max_order: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from relight.imageio import to_srgb8

    cols = ["truth", "delta", "ideal: order 0", "ideal: order 1 last", "ideal: order 1 last +spec",
            "ideal: exact +spec", "bundle: order 1 last +spec"]
    fcols = ["delta", "ideal: order 1 last", "ideal: order 1 last +spec", "bundle: order 1 last +spec"]
    n = len(per_scene)
    fig, axes = plt.subplots(2 * n, len(cols), figsize=(2.3 * len(cols), 2 * 2.6 * n), squeeze=False)
    for i, s in enumerate(per_scene):
        imgs, mask = s["_images"], s["_mask"]
        exposure = -math.log2(max(float(np.percentile(imgs["truth"][mask], 99)), 1e-12))
        rows = {r["variant"]: r for r in s["rows"] if r["mask"] == "walls"}
        for j, c in enumerate(cols):
            ax = axes[2 * i, j]
            ax.imshow(to_srgb8(imgs[c], exposure), interpolation="nearest")
            sub = "" if c == "truth" else f"\nbias Y {rows[c]['bias_y']:+.1%}, FLIP {rows[c]['mean_flip']:.3f}"
            ax.set_title(f"{s['scene']}: {c}{sub}" if j == 0 else c + sub, fontsize=6)
            ax.axis("off")
        for j in range(len(cols)):
            ax = axes[2 * i + 1, j]
            ax.axis("off")
            if j == 0:
                ax.imshow(mask, cmap="gray", interpolation="nearest")
                ax.set_title("interior wall pixels (measured)", fontsize=6)
            elif j - 1 < len(fcols):
                c = fcols[j - 1]
                ax.imshow(s["_flips"][c], cmap="magma", vmin=0, vmax=1, interpolation="nearest")
                ax.set_title(f"HDR-FLIP, {c}", fontsize=6)
    fig.suptitle("delta mode for a diffuse colour change (walls grey -> blue) against Mitsuba path tracing", fontsize=8)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def _cmd(a: argparse.Namespace) -> int:
    from relight.files import check_output

    check_output(a.output, "-o", kind="dir")
    scenes = [s.strip() for s in a.scenes.split(",") if s.strip()]
    o = StudyOptions(ref_spp=a.ref_spp, direct_spp=a.direct_spp, terms_spp=a.terms_spp, terms_ss=a.terms_ss,
                     bundle_spp=a.bundle_spp, max_order=a.max_order, seed=a.seed, progress=not a.quiet)
    if a.quick:
        o = StudyOptions(ref_spp=256, direct_spp=128, terms_spp=128, terms_ss=2, bundle_spp=64,
                         max_order=min(a.max_order, 2), seed=a.seed, progress=not a.quiet)
    result = run_study(a.output, scenes, o)
    print(report(result))
    print(f"wrote {Path(a.output) / 'indirect_study.json'}, indirect_study.txt, indirect_study.png")
    return 0


def add_indirect_study_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("indirect-study", help="measure delta mode with and without indirect terms against Mitsuba",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", default="bathroom-small-tiny,curved-tiny,bathroom-big-tiny",
                   help="comma-separated demo scenes")
    p.add_argument("--ref-spp", type=int, default=StudyOptions.ref_spp, help="truth and beauty samples per pixel")
    p.add_argument("--direct-spp", type=int, default=StudyOptions.direct_spp, help="direct images, samples per pixel")
    p.add_argument("--terms-spp", type=int, default=StudyOptions.terms_spp, help="exact terms, paths per pixel")
    p.add_argument("--terms-ss", type=int, default=StudyOptions.terms_ss, help="exact terms, subsamples per pixel axis")
    p.add_argument("--bundle-spp", type=int, default=StudyOptions.bundle_spp, help="the default bake's paths per pixel")
    p.add_argument("--max-order", type=int, default=StudyOptions.max_order, help="largest order studied")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="small sample counts (a smoke run, not a measurement)")
    p.add_argument("-o", "--output", default="out/indirect-study", help="output folder")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(fn=_cmd)
