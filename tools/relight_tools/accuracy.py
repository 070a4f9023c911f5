"""``relight bench-scenes``: the renderer against Mitsuba ground truth on the baked demo scenes.

For every demo scene and Look, and every bake setting (geometry SS, UV SS, light samples):

1. bake the scene (:func:`relight_tools.bake.bake`, no beauty: the ``direct`` mode needs none);
2. render the Look with :class:`relight.render.Renderer` in ``direct`` mode: the median time of
   ``repeats`` full renders after a warm-up (cache cleared before each);
3. compare with the ground truth: Mitsuba's ``direct`` integrator with the ``relight`` BSDF and the
   same Look (:func:`relight_tools.reference.render_reference`, direct only), ``ref_spp`` samples
   per pixel, rendered as two independent halves so that its own noise is measured too.

The error is measured on the *interior* pixels only: every geometry subsample of the pixel and of its
8 neighbours, in every bake of the scene, lies on the same re-shadable surface. Elsewhere the ``direct`` mode is not the
whole image (other surfaces, visible emitters) and the two images are not comparable. PSNR uses the
reference's maximum over those pixels as the peak; mean HDR-FLIP is taken over those pixels with
every other pixel set to 0 in both images, so that visible emitters do not set FLIP's exposure range.

The error of a setting has two parts that the sweep separates: the Monte Carlo error of N stored
light samples (the same samples for every pixel: a smooth, structured error), and the aliasing of
S x S shading subsamples against the pixel-area integral that the reference estimates (dominant
with tiled normal maps). ``reference noise`` is the PSNR of the reference itself (its MSE is
mean((R1 - R2)^2) / 4 for the mean of two independent halves): errors close to it are not resolved.

**Delta mode** (:func:`run_delta_bench`, ``relight bench-scenes`` unless ``--no-delta``): per scene one
bake with a path-traced beauty and the indirect terms (``relight bake --indirect``), and per changed
Look (:data:`DELTA_LOOKS`: a diffuse colour change of the walls, a new tile relief) the delta image
without and with indirect re-shading (spec/indirect.md) against Mitsuba's *full* path tracing of the
changed Look (the ``path`` integrator at the scene's ``max_depth``, the relight BSDF, two
independent halves). Figures on the interior pixels: the bias sum(img - ref) / sum(ref) (all
channels; also per channel and on the changed surfaces alone), mean HDR-FLIP and PSNR, with the
reference's own noise (FLIP and PSNR of one half against the other). The bytes per pixel of the
indirect file against the rest of the bundle are reported with them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from relight.files import atomic_output, write_text

__all__ = ["Setting", "ScenePoint", "DEFAULT_SETTINGS", "QUICK_SETTINGS", "DEFAULT_REF_SPP", "LOOKS", "interior_mask",
           "masked_metrics", "run_scene_bench", "add_bench_scenes_command", "DeltaSetting", "DeltaPoint",
           "DEFAULT_DELTA", "QUICK_DELTA", "DELTA_LOOKS", "delta_bias", "run_delta_bench"]


@dataclass(frozen=True)
class Setting:
    """One bake setting: SS per axis and the light samples in ``relight bake --samples`` syntax."""

    ss_geometry: int
    ss_uv: int
    samples: str

    @property
    def label(self) -> str:
        return f"{self.ss_geometry}x{self.ss_geometry}/{self.ss_uv}x{self.ss_uv} SS, {self.samples}"

    @property
    def key(self) -> str:
        return f"g{self.ss_geometry}_u{self.ss_uv}_" + self.samples.replace(",", "_").replace("=", "-")


_SWEEP_ONE_LIGHT = [Setting(1, 1, "16"), Setting(1, 1, "64"), Setting(2, 2, "64"), Setting(2, 4, "64"),
                    Setting(4, 4, "64"), Setting(4, 4, "256"), Setting(4, 8, "128"), Setting(4, 8, "256")]
#: The seed's Table 5.2 light split at the tiny size: 6 discs x 32 and the window at 128..1024.
_SWEEP_BIG = [Setting(1, 1, "32,Window=128"), Setting(2, 2, "32,Window=512"), Setting(2, 4, "32,Window=512"),
              Setting(4, 4, "32,Window=1024"), Setting(4, 8, "32,Window=1024")]
DEFAULT_SETTINGS: dict[str, list[Setting]] = {
    "bathroom-small-tiny": _SWEEP_ONE_LIGHT,
    "bathroom-big-tiny": _SWEEP_BIG,
    "curved-tiny": _SWEEP_ONE_LIGHT,
}
QUICK_SETTINGS: dict[str, list[Setting]] = {
    "bathroom-small-tiny": [Setting(1, 1, "16"), Setting(2, 4, "64")],
    "bathroom-big-tiny": [Setting(1, 1, "16,Window=64")],
    "curved-tiny": [Setting(1, 1, "16"), Setting(2, 4, "64")],
}
#: Reference samples per pixel: enough for the reference's own noise to sit >= 6 dB under the best
#: setting's error (measured: 4096 spp gives 61 dB on the one-light scenes; Mitsuba's direct
#: integrator picks one of the big scene's 7 emitters per sample, 16384 spp gave 47.5 dB there
#: against 47.4 dB of error, so it gets 4x that: +6 dB).
DEFAULT_REF_SPP = {"bathroom-small-tiny": 4096, "bathroom-big-tiny": 65536, "curved-tiny": 4096}
#: ``base``: the scene's own materials (its tile normal maps); ``hexagon``: a new tile pattern on
#: the walls, the demo's first configurator choice (relight_tools.demo.DEMO_LOOKS[0]).
LOOKS = ("base", "hexagon")


@dataclass
class ScenePoint:
    """One (scene, Look, setting): time in ms at the scene's size, errors on the interior pixels."""

    scene: str
    look: str
    setting: str
    ss_geometry: int
    ss_uv: int
    samples: list[int]
    width: int
    height: int
    median_ms: float
    times_ms: list[float]
    pairs: int
    bundle_bytes: int
    bake_s: float
    psnr_db: float
    mean_flip: float
    rel_mse: float
    interior_fraction: float
    reference_spp: int
    reference_noise_psnr_db: float
    #: PSNR with the reference's own noise MSE taken out (E|img - ref|^2 = |img - truth|^2 + var ref);
    #: inf where the measured error does not exceed the reference noise (not resolved).
    psnr_corrected_db: float
    extra: dict = field(default_factory=dict)


def interior_mask(bundle, erode: bool = True) -> np.ndarray:
    """bool [H, W]: pixels whose geometry subsamples all lie on one re-shadable surface and, with
    ``erode``, whose 8 neighbours do too, on the same surface. S x S subsamples can all miss a sliver
    of another object inside the pixel that the reference's pixel-area integral sees (measured on
    bathroom-small-tiny: a 1-pixel strip of wall between the toilet's bowl and tank, where 3 cm of
    the reference's mean hit position lay on the bowl); erosion drops such silhouette pixels."""
    m = bundle.manifest
    W, H = m.resolution
    s = m.ss_geometry
    sid = bundle.geometry().surface_id.reshape(H, s, W, s)
    first = sid[:, 0, :, 0]
    one = (sid == sid[:, :1, :, :1]).all(axis=(1, 3)) & (first != 0)
    if not erode:
        return one
    pad = np.pad(one, 1)
    same = np.pad(first, 1)
    keep = one.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            win = (slice(1 + dy, 1 + dy + H), slice(1 + dx, 1 + dx + W))
            keep &= pad[win] & (same[win] == first)
    return keep


def masked_metrics(ref: np.ndarray, img: np.ndarray, mask: np.ndarray) -> tuple[dict, np.ndarray]:
    """PSNR (peak: the reference's maximum on ``mask``), relative MSE and mean HDR-FLIP of ``img``
    against ``ref`` (float [H, W, 3]) over the pixels of ``mask`` (bool [H, W]); both images are set
    to 0 outside it. Returns (metrics, FLIP error map float32 [H, W] with 0 outside the mask)."""
    import flip_evaluator

    if not mask.any():
        raise ValueError("no interior pixel to compare")
    r = np.where(mask[..., None], np.asarray(ref, np.float64), 0.0)
    t = np.where(mask[..., None], np.asarray(img, np.float64), 0.0)
    d = (t - r)[mask]
    mse = float(np.mean(d * d))
    peak = float(r[mask].max())
    flip_map, _, _ = flip_evaluator.evaluate(np.ascontiguousarray(np.clip(r, 0, None), np.float32),
                                             np.ascontiguousarray(np.clip(t, 0, None), np.float32),
                                             "HDR", applyMagma=False)
    fm = np.where(mask, np.asarray(flip_map, np.float32).reshape(mask.shape), 0.0).astype(np.float32)
    out = {"psnr_db": math.inf if mse == 0 else 10.0 * math.log10(peak * peak / mse),
           "rel_mse": float(np.sum(d * d) / np.sum(r[mask] ** 2)), "mean_flip": float(fm[mask].mean())}
    return out, fm


def _look(name: str, surfaces: tuple[str, ...], maps_dir: Path) -> dict:
    from .demo import DEMO_LOOKS, WALLS, demo_look

    if name == "base":
        return {"relightLook": "1.0"}
    for title, kind, over in DEMO_LOOKS:
        if kind == name:
            doc = demo_look(kind, over, maps_dir, scale=2.0)
            doc["surfaces"] = {k: v for k, v in doc["surfaces"].items() if k in surfaces and k in WALLS}
            return doc
    raise ValueError(f"unknown look {name!r}: use one of base, " + ", ".join(k for _, k, _ in DEMO_LOOKS if k))


def run_scene_bench(out_dir: str | os.PathLike, scenes: list[str] | None = None,
                    settings: dict[str, list[Setting]] | None = None, looks: tuple[str, ...] = LOOKS,
                    ref_spp: int | dict[str, int] | None = None, device: str = "cpu", repeats: int = 3, seed: int = 0,
                    progress: bool = True, compile: bool | None = True) -> dict:
    """Run the sweep; write scenes.json, scenes.csv, scenes.png and one comparison picture per
    (scene, Look) into ``out_dir``; the bundles and references go to ``out_dir/scenes_work``.
    ``compile``: the Renderer's (True, as ``relight bench``: the warm-up render compiles)."""
    from relight import open_bundle
    from relight.imageio import write_exr_rgb
    from relight.reader import declared_bytes
    from relight.render import Renderer
    from relight.render.bench import environment, time_render, write_csv

    from .bake import BakeOptions, bake, parse_samples
    from .mapgen import write_maps
    from .reference import ReferenceOptions, render_reference
    from .scenes import SCENES

    settings = settings or DEFAULT_SETTINGS
    scenes = scenes or list(settings)
    for name in scenes:
        if name not in SCENES:
            raise ValueError(f"unknown scene {name!r}: use one of {', '.join(SCENES)}")
        if name not in settings:
            raise ValueError(f"no settings for scene {name!r}")
    out = Path(out_dir)
    work = out / "scenes_work"
    maps_dir = (work / "maps").resolve()
    for lk in looks:  # refuse an unknown look before any work
        _look(lk, (), maps_dir)
    spp_of = {n: (ref_spp if isinstance(ref_spp, int) else (ref_spp or {}).get(n, DEFAULT_REF_SPP.get(n, 4096)))
              for n in scenes}
    if min(spp_of.values()) < 2 or repeats < 1:
        raise ValueError("ref_spp must be >= 2 and repeats >= 1")
    write_maps(maps_dir, [k for k in looks if k != "base"], size=256, formats=("png",))
    t_start = time.perf_counter()
    total = sum(len(settings[s]) * (1 + len(looks)) + len(looks) for s in scenes)
    bar = tqdm(total=total, desc="relight bench-scenes", unit="step", disable=not progress)
    points: list[ScenePoint] = []
    pictures: list[str] = []
    for name in scenes:
        sc = SCENES[name]
        bundles = []
        for st in settings[name]:
            bar.set_postfix_str(f"{name}: bake {st.label}")
            t0 = time.perf_counter()
            res = bake(sc.xml, list(sc.surfaces), work / name / st.key,
                       BakeOptions(ss_geometry=st.ss_geometry, ss_uv=st.ss_uv, samples=parse_samples(st.samples),
                                   beauty_spp=0, seed=seed, progress=False), overwrite=True)
            bundles.append((st, res.path, time.perf_counter() - t0))
            bar.update()
        mask = np.logical_and.reduce([interior_mask(open_bundle(p)) for _, p, _ in bundles])
        spp = spp_of[name]
        for look_name in looks:
            look = _look(look_name, sc.surfaces, maps_dir)
            bar.set_postfix_str(f"{name}/{look_name}: Mitsuba reference, {spp} spp")
            halves = [render_reference(sc.xml, look, ReferenceOptions(spp=spp // 2, direct_only=True,
                                                                      seed=7919 + k, progress=False),
                                       surfaces=list(sc.surfaces), look_dir=str(maps_dir)) for k in (0, 1)]
            ref = (halves[0] + halves[1]) / 2
            write_exr_rgb(work / name / f"reference_{look_name}.exr", ref.astype(np.float32))
            noise_mse = float(np.mean(((halves[0] - halves[1]) ** 2)[mask])) / 4
            peak2 = float(ref[mask].max()) ** 2
            noise_psnr = 10.0 * math.log10(peak2 / noise_mse) if noise_mse > 0 else math.inf
            bar.update()
            images = []
            for st, path, bake_s in bundles:
                bar.set_postfix_str(f"{name}/{look_name}: render {st.label}")
                r = Renderer(path, device, compile=compile)
                img, times = time_render(r, repeats, look, "direct")
                met, fm = masked_metrics(ref, img, mask)
                man = r.manifest
                points.append(ScenePoint(
                    scene=name, look=look_name, setting=st.label, ss_geometry=st.ss_geometry, ss_uv=st.ss_uv,
                    samples=[l.num_samples for l in man.lights], width=man.width, height=man.height,
                    median_ms=statistics.median(times), times_ms=times, pairs=r.stats.pairs,
                    bundle_bytes=int(sum(declared_bytes(man).values())), bake_s=bake_s, psnr_db=met["psnr_db"],
                    mean_flip=met["mean_flip"], rel_mse=met["rel_mse"], interior_fraction=float(mask.mean()),
                    reference_spp=spp, reference_noise_psnr_db=noise_psnr,
                    psnr_corrected_db=_corrected(met["psnr_db"], peak2, noise_mse)))
                images.append((st, img, fm))
                del r
                bar.update()
            pic = out / f"scenes_{name}_{look_name}.png"
            _picture(pic, name, look_name, ref, mask, images, [p for p in points if p.scene == name and p.look == look_name])
            pictures.append(pic.name)
    bar.close()
    result = {"environment": environment(device), "reference": {"spp": spp_of, "integrator": "Mitsuba direct, "
              "emitter sampling only, relight BSDF, two independent halves"}, "seconds": time.perf_counter() - t_start,
              "points": [asdict(p) for p in points], "pictures": pictures, "compiled": compile}
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "scenes.json", json.dumps(result, indent=2, default=float) + "\n")
    write_csv(out / "scenes.csv", points, _CSV_FIELDS)
    _plot(out / "scenes.png", points, device)
    return result


def _corrected(psnr_db: float, peak2: float, noise_mse: float) -> float:
    mse = peak2 / 10.0 ** (psnr_db / 10.0)
    left = mse - noise_mse
    return 10.0 * math.log10(peak2 / left) if left > 0 else math.inf


_CSV_FIELDS = ["scene", "look", "setting", "ss_geometry", "ss_uv", "samples", "width", "height", "median_ms", "pairs",
               "bundle_bytes", "bake_s", "psnr_db", "mean_flip", "rel_mse", "interior_fraction", "reference_spp",
               "reference_noise_psnr_db", "psnr_corrected_db"]


def _plot(path: Path, points: list[ScenePoint], device: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(14, 5))
    groups = sorted({(p.scene, p.look) for p in points})
    for ax, key, title in ((axes[0], "mean_flip", "mean HDR-FLIP vs Mitsuba (lower is better)"),
                           (axes[1], "psnr_db", "PSNR vs Mitsuba, dB (higher is better)")):
        for g in groups:
            ps = sorted((p for p in points if (p.scene, p.look) == g), key=lambda p: p.median_ms)
            line, = ax.plot([p.median_ms for p in ps], [getattr(p, key) for p in ps], "o-", label=f"{g[0]} / {g[1]}")
            for p in ps if g[1] == "base" else []:  # one label set per scene keeps the plot legible
                ax.annotate(p.setting.replace(" SS, ", "\n"), (p.median_ms, getattr(p, key)), fontsize=6,
                            textcoords="offset points", xytext=(3, 3))
            if key == "psnr_db":
                ax.axhline(ps[0].reference_noise_psnr_db, color=line.get_color(), ls=":", lw=0.8)
        ax.set_xscale("log")
        if key == "mean_flip":
            ax.set_yscale("log")
        ax.set_xlabel(f"median render time, ms ({device}, at the scene's size)")
        ax.set_title(title + ("; dotted: the reference's own noise" if key == "psnr_db" else ""), fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("relight bench-scenes: time against error on the baked demo scenes "
                 "(labels: geometry/UV SS, light samples)")
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _picture(path: Path, scene: str, look: str, ref: np.ndarray, mask: np.ndarray, images: list, pts: list) -> None:
    """Reference | cheapest setting | best setting, and their FLIP maps, for a person to look at."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from relight.imageio import to_srgb8

    lo = min(range(len(pts)), key=lambda i: pts[i].median_ms)
    hi = max(range(len(pts)), key=lambda i: pts[i].psnr_db)
    exposure = -math.log2(max(float(np.percentile(ref[mask], 99)), 1e-12))
    h, w = mask.shape
    panels = [(to_srgb8(np.where(mask[..., None], ref, 0), exposure), f"Mitsuba direct ({pts[0].reference_spp} spp)")]
    for i, tag in ((lo, "fastest"), (hi, "most accurate")):
        st, img, _ = images[i]
        panels.append((to_srgb8(np.where(mask[..., None], img, 0), exposure),
                       f"relight, {tag}: {st.label}\n{pts[i].median_ms:.0f} ms, {pts[i].psnr_db:.1f} dB"))
    flips = [(images[i][2], f"HDR-FLIP, {tag}: mean {pts[i].mean_flip:.4f}") for i, tag in ((lo, "fastest"),
                                                                                          (hi, "most accurate"))]
    if w > h:  # wide images: two rows of three, the mask first in the second
        panels += [(mask.astype(np.float32), "interior pixels (compared)")] + flips
        fig, axes = plt.subplots(2, 3, figsize=(3 * 3.2 * w / h, 2 * 3.4))
    else:
        panels += flips
        fig, axes = plt.subplots(1, 5, figsize=(5 * 2.6 * w / h, 3.2))
    for ax, (im, title) in zip(np.ravel(axes), panels):
        if im.ndim == 2:
            ax.imshow(im, cmap="gray" if title.startswith("interior") else "magma", vmin=0, vmax=1,
                      interpolation="nearest")
        else:
            ax.imshow(im, interpolation="nearest")
        ax.set_title(title, fontsize=7)
        ax.axis("off")
    fig.suptitle(f"{scene}, look '{look}': interior pixels (others black)", fontsize=9)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------
# Delta mode against full path tracing (module docstring, "Delta mode")


@dataclass(frozen=True)
class DeltaSetting:
    """The bake of a delta point: SS, light samples (``relight bake --samples`` syntax), beauty
    samples per pixel, and the indirect terms' order and hemisphere paths per pixel (None: the
    bake's defaults, relight_tools.indirect.DEFAULT_ORDER / DEFAULT_SPP)."""

    ss_geometry: int = 2
    ss_uv: int = 4
    samples: str = "64"
    beauty_spp: int = 1024
    indirect_order: int | None = None
    indirect_spp: int | None = None

    @property
    def label(self) -> str:
        order = "default" if self.indirect_order is None else self.indirect_order
        spp = "default" if self.indirect_spp is None else self.indirect_spp
        return (f"{self.ss_geometry}x{self.ss_geometry}/{self.ss_uv}x{self.ss_uv} SS, {self.samples}, beauty "
                f"{self.beauty_spp} spp, indirect order {order}, {spp} paths/pixel")


#: Changed Looks of the delta bench: ``blue`` re-colours the three walls (the demo's blue,
#: relight_tools.demo.DEMO_LOOKS[1], maps and gloss unchanged: a pure diffuse colour change, the
#: issue's grey -> blue wall); ``hexagon`` is the demo's first choice (a new tile relief, glossier,
#: nearly the same colour). ``base`` (the bundle's base look: delta = the beauty exactly) may be
#: added: it measures how well the beauty agrees with the reference (noise, and any mismatch).
DELTA_LOOKS = ("blue", "hexagon")
DEFAULT_DELTA: dict[str, DeltaSetting] = {
    "bathroom-small-tiny": DeltaSetting(),
    "curved-tiny": DeltaSetting(),
    "bathroom-big-tiny": DeltaSetting(samples="32,Window=512"),
}
QUICK_DELTA: dict[str, DeltaSetting] = {n: DeltaSetting(1, 2, s.samples, 256, None, 64) for n, s in DEFAULT_DELTA.items()}
#: Full path-traced reference samples per pixel (two halves): the reference's own noise must sit
#: below the errors being compared; FLIP of one half against the other is reported with each point.
DEFAULT_DELTA_REF_SPP = 4096


@dataclass
class DeltaPoint:
    """One (scene, Look, variant) of the delta bench. ``variant``: ``delta`` (spec 1.0: beauty +
    D(look) - D(base)) or ``delta+indirect`` (plus Dind, spec/indirect.md). ``bias``: sum(img - ref) /
    sum(ref) over the interior pixels and the three channels; ``bias_rgb`` per channel;
    ``bias_changed``: the same over the interior pixels of the surfaces the Look changes."""

    scene: str
    look: str
    variant: str
    setting: str
    width: int
    height: int
    bias: float
    bias_rgb: list[float]
    bias_changed: float
    mean_flip: float
    psnr_db: float
    interior_fraction: float
    reference_spp: int
    reference_max_depth: int
    reference_noise_flip: float
    reference_noise_psnr_db: float
    #: bias of one reference half against the other: the measurement noise of ``bias``
    reference_noise_bias: float
    indirect_terms: int
    indirect_bytes_per_pixel: float
    other_bytes_per_pixel: float
    #: this render's time (the renderer's caches hold the earlier renders' sums: the second variant
    #: of a Look costs Dind alone)
    render_ms: float


def delta_bias(ref: np.ndarray, img: np.ndarray, mask: np.ndarray) -> tuple[float, list[float]]:
    """(sum(img - ref) / sum(ref) over ``mask`` and the channels, the same per channel)."""
    r = np.asarray(ref, np.float64)[mask]
    t = np.asarray(img, np.float64)[mask]
    if r.size == 0:
        raise ValueError("no pixel to measure the bias on")
    return float((t - r).sum() / r.sum()), [float(v) for v in (t - r).sum(0) / r.sum(0)]


def _delta_look(name: str, maps_dir: Path) -> dict | None:
    """The Look document of a delta-bench look; ``base`` is None: the bundle's base look for the
    renderer (delta = the beauty exactly) and the scene's own materials for Mitsuba."""
    from .demo import WALLS

    if name == "base":
        return None
    if name == "blue":
        from .indirect_study import LOOK_COLOR

        return {"relightLook": "1.0", "surfaces": {w: {"baseColor": list(LOOK_COLOR)} for w in WALLS}}
    return _look(name, WALLS, maps_dir)


def _file_bytes(root: Path) -> tuple[int, int]:
    """(bytes of the indirect folder, bytes of every other file) of a bundle directory."""
    ind = other = 0
    for f in root.rglob("*"):
        if f.is_file():
            if f.relative_to(root).parts[0] == "indirect":
                ind += f.stat().st_size
            else:
                other += f.stat().st_size
    return ind, other


def run_delta_bench(out_dir: str | os.PathLike, scenes: list[str] | None = None,
                    settings: dict[str, DeltaSetting] | None = None, looks: tuple[str, ...] = DELTA_LOOKS,
                    ref_spp: int = DEFAULT_DELTA_REF_SPP, device: str = "cpu", seed: int = 0,
                    progress: bool = True) -> dict:
    """The delta bench (module docstring); writes delta.json and one picture per (scene, Look),
    ``delta_<scene>_<look>.png``, into ``out_dir`` (bundles and references in ``out_dir/delta_work``).
    Returns the result dict (``points``: :class:`DeltaPoint` dicts)."""
    from relight import open_bundle
    from relight.imageio import write_exr_rgb
    from relight.render import Renderer
    from relight.render.bench import environment

    from .bake import BakeOptions, bake, parse_samples
    from .mapgen import write_maps
    from .reference import ReferenceOptions, render_reference
    from .scenes import SCENES

    settings = settings or DEFAULT_DELTA
    scenes = scenes or list(settings)
    _check_delta_args(scenes, settings, looks, ref_spp)
    out = Path(out_dir)
    work = out / "delta_work"
    maps_dir = (work / "maps").resolve()
    write_maps(maps_dir, [k for k in looks if k not in ("base", "blue")], size=256, formats=("png",))
    t_start = time.perf_counter()
    bar = tqdm(total=len(scenes) * (1 + len(looks)), desc="relight bench-scenes (delta)", unit="step",
               disable=not progress)
    points: list[DeltaPoint] = []
    pictures: list[str] = []
    for name in scenes:
        sc, st = SCENES[name], settings[name]
        bar.set_postfix_str(f"{name}: bake {st.label}")
        extra = {}
        if st.indirect_order is not None:
            extra["indirect_order"] = st.indirect_order
        if st.indirect_spp is not None:
            extra["indirect_spp"] = st.indirect_spp
        res = bake(sc.xml, list(sc.surfaces), work / name / "bundle",
                   BakeOptions(ss_geometry=st.ss_geometry, ss_uv=st.ss_uv, samples=parse_samples(st.samples),
                               beauty_spp=st.beauty_spp, seed=seed, progress=False, indirect=True, **extra),
                   overwrite=True)
        bar.update()
        depth = res.max_depth  # the scene's integrator max_depth, which the beauty and the terms used
        if depth < 1:
            raise ValueError(f"{sc.xml}: an unbounded max_depth; the reference needs a finite one")
        b = open_bundle(res.path)
        man = b.manifest
        mask = interior_mask(b)
        sid = b.geometry().surface_id.reshape(man.height, man.ss_geometry, man.width, man.ss_geometry)[:, 0, :, 0]
        names = {s.name: s.surface_id for s in man.surfaces}
        ind_bytes, other_bytes = _file_bytes(Path(res.path))
        n_pix = man.width * man.height
        r = Renderer(res.path, device)
        for look_name in looks:
            look = _delta_look(look_name, maps_dir)
            changed = [names[k] for k in ((look or {}).get("surfaces") or {})] or list(names.values())
            cmask = mask & np.isin(sid, changed)
            bar.set_postfix_str(f"{name}/{look_name}: Mitsuba full path tracing, {ref_spp} spp")
            halves = [render_reference(sc.xml, look, ReferenceOptions(spp=ref_spp // 2, max_depth=depth, seed=104729 + k,
                                                                      progress=False),
                                       surfaces=list(sc.surfaces), look_dir=str(maps_dir)) for k in (0, 1)]
            ref = (halves[0] + halves[1]) / 2
            write_exr_rgb(work / name / f"reference_full_{look_name}.exr", ref.astype(np.float32))
            noise_met, _ = masked_metrics(halves[0], halves[1], mask)
            noise_bias = delta_bias(halves[0], halves[1], mask)[0]
            images = []
            for variant, indirect in (("delta", False), ("delta+indirect", True)):
                img = r.render(look, "delta", indirect=indirect)
                ms = r.stats.seconds * 1e3
                write_exr_rgb(work / name / f"{variant}_{look_name}.exr", img)
                met, fm = masked_metrics(ref, img, mask)
                bias, bias_rgb = delta_bias(ref, img, mask)
                points.append(DeltaPoint(
                    scene=name, look=look_name, variant=variant, setting=st.label, width=man.width, height=man.height,
                    bias=bias, bias_rgb=bias_rgb, bias_changed=delta_bias(ref, img, cmask)[0], mean_flip=met["mean_flip"],
                    psnr_db=met["psnr_db"], interior_fraction=float(mask.mean()), reference_spp=ref_spp,
                    reference_max_depth=depth, reference_noise_flip=noise_met["mean_flip"],
                    reference_noise_psnr_db=noise_met["psnr_db"], reference_noise_bias=noise_bias,
                    indirect_terms=len(man.indirect_terms or []),
                    indirect_bytes_per_pixel=ind_bytes / n_pix, other_bytes_per_pixel=other_bytes / n_pix,
                    render_ms=ms))
                images.append((variant, img, fm))
            pic = out / f"delta_{name}_{look_name}.png"
            _delta_picture(pic, name, look_name, ref, mask, images, points[-2:])
            pictures.append(pic.name)
            bar.update()
        del r
    bar.close()
    result = {"environment": environment(device),
              "reference": {"spp": ref_spp, "integrator": "Mitsuba path (the scene's max_depth), relight BSDF, "
                            "two independent halves"},
              "seconds": time.perf_counter() - t_start, "points": [asdict(p) for p in points], "pictures": pictures}
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "delta.json", json.dumps(result, indent=2, default=float) + "\n")
    return result


def _check_delta_args(scenes: list[str], settings: dict[str, DeltaSetting], looks: tuple[str, ...], ref_spp: int) -> None:
    """ValueError naming the first unknown scene or look, or a bad sample count, before any work."""
    from .scenes import SCENES

    for name in scenes:
        if name not in SCENES:
            raise ValueError(f"unknown scene {name!r}: use one of {', '.join(SCENES)}")
        if name not in settings:
            raise ValueError(f"no delta setting for scene {name!r}")
    from .demo import DEMO_LOOKS

    kinds = ["base", "blue"] + [k for _, k, _ in DEMO_LOOKS if k]
    for lk in looks:
        if lk not in kinds:
            raise ValueError(f"unknown delta look {lk!r}: use one of {', '.join(kinds)}")
    if ref_spp < 2:
        raise ValueError("ref_spp must be >= 2")


def _delta_picture(path: Path, scene: str, look: str, ref: np.ndarray, mask: np.ndarray, images: list,
                   pts: list[DeltaPoint]) -> None:
    """Full path tracing | delta | delta + indirect, their signed relative error and FLIP maps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from relight.imageio import to_srgb8

    exposure = -math.log2(max(float(np.percentile(ref[mask], 99)), 1e-12))
    h, w = mask.shape
    fig, axes = plt.subplots(3, 3, figsize=(3 * 3.2 * max(w / h, 0.75), 3 * 3.1))
    axes[0, 0].imshow(to_srgb8(ref, exposure), interpolation="nearest")
    axes[0, 0].set_title(f"Mitsuba full path tracing\n({pts[0].reference_spp} spp, max_depth {pts[0].reference_max_depth})",
                         fontsize=7)
    axes[1, 0].imshow(mask, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    axes[1, 0].set_title("interior pixels (measured)", fontsize=7)
    rel_ref = np.maximum(ref.mean(-1), 1e-6)
    for col, ((variant, img, fm), p) in enumerate(zip(images, pts), start=1):
        axes[0, col].imshow(to_srgb8(img, exposure), interpolation="nearest")
        axes[0, col].set_title(f"{variant}\nbias {p.bias:+.1%} (changed surfaces: {p.bias_changed:+.1%})", fontsize=7)
        rel = np.where(mask, (img.mean(-1) - ref.mean(-1)) / rel_ref, 0.0)
        axes[1, col].imshow(rel, cmap="coolwarm", vmin=-0.3, vmax=0.3, interpolation="nearest")
        axes[1, col].set_title(f"{variant}\n(img - ref) / ref: blue -30 % .. red +30 %", fontsize=7)
        axes[2, col].imshow(fm, cmap="magma", vmin=0, vmax=1, interpolation="nearest")
        axes[2, col].set_title(f"{variant}: HDR-FLIP, mean {p.mean_flip:.3f}", fontsize=7)
    axes[2, 0].axis("off")
    axes[2, 0].text(0.0, 0.5, f"reference noise (half vs half):\nFLIP {pts[0].reference_noise_flip:.3f}, "
                    f"PSNR {pts[0].reference_noise_psnr_db:.1f} dB\nindirect terms: {pts[0].indirect_terms}, "
                    f"{pts[0].indirect_bytes_per_pixel:.1f} B/pixel\n(rest of the bundle "
                    f"{pts[0].other_bytes_per_pixel:.1f} B/pixel)", fontsize=7, va="center")
    for ax in np.ravel(axes):
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"{scene}, look '{look}': delta mode against full path tracing", fontsize=9)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def _cmd_bench_scenes(a: argparse.Namespace) -> int:
    from relight.files import check_output
    from relight.render.renderer import _resolve_device

    check_output(a.output, "-o", kind="dir")
    _resolve_device(a.device)
    if a.no_delta and a.delta_only:
        raise ValueError("--no-delta and --delta-only exclude each other")
    table = QUICK_SETTINGS if a.quick else DEFAULT_SETTINGS
    scenes = [s.strip() for s in a.scenes.split(",") if s.strip()] if a.scenes else list(table)
    looks = tuple(s.strip() for s in a.looks.split(",") if s.strip())
    delta_looks = tuple(s.strip() for s in a.delta_looks.split(",") if s.strip())
    ref_spp = a.ref_spp or (512 if a.quick else None)
    dtable = QUICK_DELTA if a.quick else DEFAULT_DELTA
    delta_spp = a.delta_ref_spp or (512 if a.quick else DEFAULT_DELTA_REF_SPP)
    # every argument is checked before the first (long) bake
    if not a.delta_only:
        for name in scenes:
            if name not in table:
                raise ValueError(f"unknown scene {name!r}: use one of {', '.join(table)}")
        for lk in looks:
            _look(lk, (), Path("."))
    if not a.no_delta:
        _check_delta_args(scenes, dtable, delta_looks, delta_spp)
    delta = None
    if not a.no_delta:
        delta = run_delta_bench(a.output, scenes, dtable, delta_looks, delta_spp, a.device, progress=not a.quiet)
    if a.delta_only:
        from relight.render.bench import delta_report

        text = delta_report(delta)
        write_text(Path(a.output, "delta.txt"), text + "\n")
        print(text)
        print(f"wrote {Path(a.output) / 'delta.json'}, delta.txt, " + ", ".join(delta["pictures"]))
        return 0
    result = run_scene_bench(a.output, scenes, table, looks, ref_spp, a.device, a.repeats, progress=not a.quiet,
                             compile={"on": True, "off": False}[a.compile])
    if delta is not None:  # one file for `relight bench --scenes`: the delta result beside the sweep
        result["delta"] = delta
        write_text(Path(a.output) / "scenes.json", json.dumps(result, indent=2, default=float) + "\n")
    from relight.render.bench import scenes_report

    text = scenes_report(result)
    write_text(Path(a.output, "scenes.txt"), text + "\n")
    print(text)
    print(f"wrote {Path(a.output) / 'scenes.json'}, scenes.csv, scenes.txt, scenes.png, "
          + ", ".join(result["pictures"] + (delta["pictures"] if delta else [])))
    return 0


def add_bench_scenes_command(sub: argparse._SubParsersAction) -> None:
    from relight.cli import device_arg

    p = sub.add_parser("bench-scenes", help="benchmark: renderer time and error against Mitsuba on the baked demo scenes",
                       description=__doc__.split("\n\n")[0] + " Writes scenes.json/csv/txt/png; "
                       "`relight bench --scenes DIR/scenes.json` adds them to the bench report.")
    p.add_argument("--scenes", default=None, help=f"comma-separated demo scenes (default: {', '.join(DEFAULT_SETTINGS)})")
    p.add_argument("--looks", default=",".join(LOOKS), help="comma-separated looks: base and/or a demo map kind")
    p.add_argument("--ref-spp", type=int, default=0, help="reference samples per pixel (default per scene: "
                   + ", ".join(f"{k} {v}" for k, v in DEFAULT_REF_SPP.items()) + "; quick 512)")
    p.add_argument("--repeats", type=int, default=3, help="timed renders per point")
    p.add_argument("--device", default="cpu", type=device_arg, help="cpu, cuda or cuda:N")
    p.add_argument("--delta-looks", default=",".join(DELTA_LOOKS),
                   help="comma-separated changed looks of the delta bench: blue (a diffuse colour change of the walls), "
                        "base, and/or a demo map kind (default: " + ",".join(DELTA_LOOKS) + ")")
    p.add_argument("--delta-ref-spp", type=int, default=0,
                   help=f"full path-traced reference samples per pixel of the delta bench (default "
                        f"{DEFAULT_DELTA_REF_SPP}; quick 512)")
    p.add_argument("--no-delta", action="store_true", help="skip the delta bench (delta mode with and without "
                   "indirect re-shading against full path tracing)")
    p.add_argument("--delta-only", action="store_true", help="run only the delta bench")
    p.add_argument("--quick", action="store_true", help="two settings per scene (a smoke run)")
    p.add_argument("--compile", choices=("on", "off"), default="on", help="torch.compile the kernels")
    p.add_argument("-o", "--output", default="out/bench", help="output folder")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(fn=_cmd_bench_scenes)
