"""``relight bench-estimators``: the ``mc`` and ``analytic`` estimators against Mitsuba ground truth.

A benchmark, not a test: nothing here asserts a time (issue 12, "Measured trade"). For one baked demo
scene it measures two things in one run:

1. **Time against error.** Every bake setting of the plan (geometry SS, UV SS, stored light samples)
   is rendered in ``direct`` mode with every variant (estimator ``mc`` or ``analytic``, prefilter
   off or on, shading rate k: k x k shading cells per pixel, k | S, S = max(ssGeometry, ssUV)) and
   every thread count of the plan; each point's median time is compared with its error against
   Mitsuba's direct-light path tracing of the same scene and Look (mean HDR-FLIP and PSNR on the
   interior pixels, as ``relight bench-scenes``: :mod:`relight_tools.accuracy`). Per estimator the
   points that no other point beats in both time and error form its **Pareto front**
   (:func:`pareto_front`); both fronts go on one plot. The **ratio of times at equal error**
   (:func:`time_at_error`) is the mc front's time over the analytic front's time for the same or
   a better error, both measured in this run with the same thread count.
2. **Stored samples the analytic estimator still needs.** The ratio estimator uses the stored
   samples in penumbra pages only, so at a fixed SS the plan's sample counts are *re-baked*
   (several seeds) and the error is measured on the *penumbra pixels* (a subsample of the pixel sees
   part of a light: 0 < visible fraction < 1 in the densest bake), with the visibility bytes of each
   bake. Re-baking, not subsampling the stored samples, because a bake that stores k samples draws
   k stratified samples (one per equal-area cell, :mod:`relight_tools.sampling`) and classifies its
   pages with them: a prefix of N stored samples covers only the first rows of cells (biased), a
   random subset is unbiased but not stratified (a noisier estimator than the bake would give), and
   neither tells the page classes or pool bytes of the smaller bake (a page mixed at N samples can
   be lit or occluded at k).

Ground truth and bakes are cached (``--cache``, default ``out/cache``) under a SHA-256 key of
everything they depend on: the scene XML and the files it names, the Look and its maps, the
reference spp and seeds, the Mitsuba version and variant, and the source of the converter modules
that make them (:func:`reference_key`, :func:`bake_key`), so a re-run re-renders nothing that is
unchanged and a change to any input misses the cache.

Variants the renderer does not offer (a checkout without the analytic estimator, prefiltering or
shading rates) are skipped and listed under ``unsupported`` with the reason, not failed.

Outputs (``-o``): ``estimators.json`` (plan, environment with load averages and niceness, every
point with its per-render wall and CPU times, fronts, ratios, the samples sweep), ``estimators.csv``,
``estimators.txt`` (the report), ``estimators_<scene>.png`` (time against FLIP and PSNR, both fronts),
``estimators_samples_<scene>.png`` (penumbra error and visibility bytes against stored samples) and
``estimators_<scene>_<look>.png`` (Mitsuba, mc, analytic and where analytic's error exceeds mc's).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import inspect
import json
import logging
import math
import os
import re
import statistics
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from relight.files import atomic_output, write_text

from .accuracy import Setting, interior_mask, masked_metrics

__all__ = ["Variant", "EstimatorPlan", "PLANS", "pareto_front", "pareto_front_reference", "time_at_error",
           "run_estimator_bench", "add_bench_estimators_command"]

ESTIMATORS = ("mc", "analytic")
#: Mitsuba reference seeds of the two independent halves (the values relight bench-scenes uses).
REF_SEEDS = (7919, 7920)
#: The Look ``glossy``: the walls' shininess raised to this (scene default 300), a near-mirror lobe
#: where the LTC fit is least accurate (s -> large: the lobe is narrower than the fit's grid step).
GLOSSY_SHININESS = 2000.0
#: Preview quality of issue 12 ("a preview (FLIP <= 0.02)"): the report gives each estimator's time
#: to reach it.
PREVIEW_FLIP = 0.02
#: The samples sweep's plateau: the fewest samples whose seed-mean penumbra FLIP is within this
#: fraction of the variant's own at the most samples (more samples buy less than this).
PLATEAU_MARGIN = 0.10
#: torch._dynamo's recompile limit while the bench runs (torch's default: 8). A compiled kernel is
#: guarded on the intra-op thread count and its input sizes, so alternating thread counts over many
#: bundle sizes needs more than 8 variants of one kernel; past the limit dynamo runs the kernel eagerly
#: (measured: the tiny plan hit 8 after ~40 min, the small plan after 6 points), and the point's time
#: would not be the compiled renderer's. Recompiles happen in the warm-up render, outside the timing.
#: Any fallback that still happens is listed in the result (``dynamo_fallbacks``).
RECOMPILE_LIMIT = 64
#: Converter modules whose source is part of a cache key (a change to any of them misses the cache).
_REFERENCE_SOURCES = ("reference.py", "bsdf.py", "scene.py", "render.py", "mitsuba_env.py")
_BAKE_SOURCES = ("bake.py", "sampling.py", "bsdf.py", "scene.py", "render.py", "mitsuba_env.py")


@dataclass(frozen=True)
class Variant:
    """How a bundle is rendered: the estimator, the normal-map prefilter and the shading rate k
    (None: k = S, every shading subsample)."""

    estimator: str
    prefilter: bool
    shading_rate: int | None = None

    def rate(self, s: int) -> int:
        return s if self.shading_rate is None else self.shading_rate

    def label(self, s: int) -> str:
        return f"{self.estimator}{' prefilter' if self.prefilter else ''} k={self.rate(s)}"


@dataclass
class EstimatorPlan:
    """What a run measures on one scene. ``settings``: bake settings of the time/error sweep;
    ``grid``: per estimator, (prefilter, shading rates) pairs, a rate 0 meaning k = S (rates that do
    not divide S are dropped); ``samples_ss``: (ssGeometry, ssUV) of the samples sweep, which re-bakes
    ``sample_counts`` with each of ``sample_seeds`` and renders ``samples_variants``; ``threads``:
    thread counts: an integer, ``default`` (the renderer's own default, relight.threads.default_threads)
    or ``all`` (the usable cores); counts that resolve to the same number are timed once;
    ``max_timed_s``: a point stops repeating once its timed renders add up to this."""

    name: str
    scene: str
    looks: tuple[str, ...]
    settings: list[Setting]
    grid: dict[str, list[tuple[bool, tuple[int, ...]]]]
    samples_ss: tuple[int, int] | None
    sample_counts: list[int]
    sample_seeds: list[int]
    samples_variants: list[Variant]
    ref_spp: dict[str, int]
    repeats: int = 5
    max_timed_s: float = 10.0
    threads: tuple[str, ...] = ("1", "default")
    bake_seed: int = 0

    def variants(self, s: int) -> list[Variant]:
        out: list[Variant] = []
        for est, rows in self.grid.items():
            for pf, rates in rows:
                for k in rates:
                    k = s if k == 0 else k
                    if 1 <= k <= s and s % k == 0:
                        v = Variant(est, pf, None if k == s else k)
                        if v not in out:
                            out.append(v)
        return out


_FULL_GRID = {e: [(False, (1, 2, 4, 0)), (True, (1, 2, 4, 0))] for e in ESTIMATORS}
_TINY_SETTINGS = [Setting(g, u, n) for g, u in ((1, 1), (1, 2), (2, 2), (2, 4), (4, 4), (4, 8)) for n in ("16", "64", "256")]
_SAMPLE_VARIANTS = [Variant("analytic", True), Variant("analytic", False), Variant("mc", False)]
PLANS: dict[str, EstimatorPlan] = {
    "tiny": EstimatorPlan("tiny", "bathroom-small-tiny", ("base", "hexagon", "glossy"), _TINY_SETTINGS, _FULL_GRID,
                          (4, 4), [1, 2, 4, 8, 16, 32, 64, 128, 256], [0, 1, 2], _SAMPLE_VARIANTS,
                          {"base": 4096, "hexagon": 4096, "glossy": 65536}),
    # 808x1080: mc at 4x8 SS and 256 samples takes ~1 min a render on the 2-core CPU, so its grid is
    # the 1.0 estimator (prefilter off, k = S) at fewer settings; the analytic grid is full.
    # 808x1080, 64x the pixels of tiny: a render costs 64x (mc at 4x4/8x8 SS and 256 samples ~2.5 min
    # on the 2-core CPU), so the grid stops at 4x4 SS and k = S only without prefilter (the cheap
    # shading rates, where the issue's <= 1 s and <= 100 ms targets could be met, keep both); no
    # samples sweep (the tiny plan's answers it: the penumbra error depends on the samples, not the size)
    "small": EstimatorPlan("small", "bathroom-small", ("base",),
                           [Setting(1, 1, "64"), Setting(2, 2, "64"), Setting(2, 4, "64"), Setting(4, 4, "256")],
                           {e: [(False, (1, 2, 0)), (True, (1, 2))] for e in ESTIMATORS},
                           None, [], [], [], {"base": 4096, "hexagon": 4096}, repeats=3, max_timed_s=20.0),
    "quick": EstimatorPlan("quick", "bathroom-small-tiny", ("base",), [Setting(1, 1, "16"), Setting(2, 4, "64")],
                           _FULL_GRID, (2, 2), [4, 16], [0], _SAMPLE_VARIANTS[:1] + _SAMPLE_VARIANTS[2:],
                           {"base": 512}, repeats=2, max_timed_s=5.0),
}


# ------------------------------------------------------------------------------------------------
# Pareto fronts and equal-error times


def pareto_front(times: list[float], errors: list[float]) -> list[int]:
    """Indices of the points that no other point dominates (lower time and lower error both better;
    q dominates p when q is no worse in both and better in one), sorted by time, then error, then
    index. Points with a non-finite time or error take no part. O(n log n): sorted by (time, error),
    a point is on the front iff its error is the lowest of its time and below every error of a
    strictly smaller time. :func:`pareto_front_reference` is the definition, checked against this."""
    idx = [i for i in range(len(times)) if math.isfinite(times[i]) and math.isfinite(errors[i])]
    idx.sort(key=lambda i: (times[i], errors[i], i))
    out: list[int] = []
    best = math.inf  # the lowest error of all strictly smaller times
    j = 0
    while j < len(idx):
        t = times[idx[j]]
        group = []
        while j < len(idx) and times[idx[j]] == t:
            group.append(idx[j])
            j += 1
        lo = errors[group[0]]
        if lo < best:
            out += [i for i in group if errors[i] == lo]
            best = lo
    return out


def pareto_front_reference(times: list[float], errors: list[float]) -> list[int]:
    """The definition of :func:`pareto_front`, O(n^2): every finite point that no finite point dominates."""
    ok = [i for i in range(len(times)) if math.isfinite(times[i]) and math.isfinite(errors[i])]
    front = [p for p in ok if not any(times[q] <= times[p] and errors[q] <= errors[p]
                                      and (times[q] < times[p] or errors[q] < errors[p]) for q in ok)]
    return sorted(front, key=lambda i: (times[i], errors[i], i))


def time_at_error(times: list[float], errors: list[float], target: float) -> int | None:
    """The fastest point whose error is ``target`` or better (lower), or None if none reaches it:
    the time an estimator needs for that error (a step function of the target; no interpolation).
    It always lies on the Pareto front of the points."""
    ok = [i for i in range(len(times)) if math.isfinite(times[i]) and math.isfinite(errors[i]) and errors[i] <= target]
    return min(ok, key=lambda i: (times[i], errors[i], i)) if ok else None


# ------------------------------------------------------------------------------------------------
# cache keys


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _scene_inputs(xml: Path) -> dict[str, str]:
    """SHA-256 of the scene XML and of every file it names (meshes, maps), by path relative to it."""
    text = xml.read_bytes()
    out = {xml.name: _sha(text)}
    for rel in sorted(set(re.findall(rb'name="(?:filename|normal_map|height_map)"\s+value="([^"]+)"', text))):
        p = xml.parent / rel.decode()
        out[rel.decode()] = _sha(p.read_bytes()) if p.is_file() else "missing"
    return out


def _sources(names: tuple[str, ...]) -> dict[str, str]:
    here = Path(__file__).resolve().parent
    return {n: _sha((here / n).read_bytes()) for n in names}


def _look_inputs(look: dict) -> str:
    """The Look as canonical JSON with every map path replaced by the SHA-256 of the file."""
    def walk(v):
        if isinstance(v, dict):
            return {k: (("sha256:" + _sha(Path(x).read_bytes())) if k in ("normalMap", "heightMap") and isinstance(x, str)
                        else walk(x)) for k, x in v.items()}
        return v
    return json.dumps(walk(look), sort_keys=True)


def _mitsuba_id() -> str:
    from .mitsuba_env import mitsuba

    mi = mitsuba()
    return f"mitsuba {mi.__version__} {mi.variant()}"


def reference_key(xml: Path, look: dict, spp: int) -> tuple[str, dict]:
    """Cache key (SHA-256 hex) of a direct-only Mitsuba reference and what it is made of."""
    ing = {"kind": "reference direct", "scene": _scene_inputs(xml), "look": _look_inputs(look), "spp_half": spp // 2,
           "seeds": list(REF_SEEDS), "mitsuba": _mitsuba_id(), "sources": _sources(_REFERENCE_SOURCES)}
    return _sha(json.dumps(ing, sort_keys=True).encode()), ing


def bake_key(xml: Path, surfaces: tuple[str, ...], st: Setting, seed: int) -> tuple[str, dict]:
    """Cache key of a bake (no beauty) and what it is made of (the SDK writer's source included:
    it decides the bundle's files)."""
    import relight

    sdk = Path(relight.__file__).resolve().parent
    ing = {"kind": "bake", "scene": _scene_inputs(xml), "surfaces": list(surfaces), "ss_geometry": st.ss_geometry,
           "ss_uv": st.ss_uv, "samples": st.samples, "seed": seed, "mitsuba": _mitsuba_id(),
           "sources": _sources(_BAKE_SOURCES),
           "sdk": {n: _sha((sdk / n).read_bytes()) for n in ("writer.py", "format.py", "visibility.py", "model.py")}}
    return _sha(json.dumps(ing, sort_keys=True).encode()), ing


def cached_reference(cache: Path, xml: Path, surfaces: tuple[str, ...], look: dict, spp: int, maps_dir: Path,
                     ) -> tuple[np.ndarray, np.ndarray, bool, str]:
    """The two independent halves of the reference (each float32 [H, W, 3], as the cache's EXRs
    hold them, so a cached and a fresh run give the same figures), whether they came from the cache,
    and the key."""
    from relight.imageio import write_exr_rgb

    from .compare import read_rgb_exr
    from .reference import ReferenceOptions, render_reference

    key, ing = reference_key(xml, look, spp)
    d = cache / "references" / key
    files = [d / f"half{k}.exr" for k in (0, 1)]
    if all(f.is_file() for f in files) and (d / "key.json").is_file():
        return read_rgb_exr(files[0]), read_rgb_exr(files[1]), True, key
    d.mkdir(parents=True, exist_ok=True)
    for f, seed in zip(files, REF_SEEDS):
        img = render_reference(xml, look, ReferenceOptions(spp=spp // 2, direct_only=True, seed=seed, progress=False),
                               surfaces=list(surfaces), look_dir=str(maps_dir))
        write_exr_rgb(f, img.astype(np.float32))
    write_text(d / "key.json", json.dumps(ing, indent=2, sort_keys=True) + "\n")  # last: marks the entry complete
    return read_rgb_exr(files[0]), read_rgb_exr(files[1]), False, key


def cached_bake(cache: Path, scene, st: Setting, seed: int) -> tuple[Path, float, bool]:
    """The bundle of ``st`` (from the cache or baked into it), the bake's seconds (as recorded when
    it was baked) and whether it came from the cache."""
    from .bake import BakeOptions, bake, parse_samples

    xml = Path(scene.xml)
    key, ing = bake_key(xml, scene.surfaces, st, seed)
    d = cache / "bakes" / f"{scene.name}_{st.key}_s{seed}_{key[:16]}"
    done = d / "key.json"
    if done.is_file():
        return d / "bundle", float(json.loads(done.read_text())["bake_s"]), True
    t0 = time.perf_counter()
    res = bake(xml, list(scene.surfaces), d / "bundle",
               BakeOptions(ss_geometry=st.ss_geometry, ss_uv=st.ss_uv, samples=parse_samples(st.samples),
                           beauty_spp=0, seed=seed, progress=False), overwrite=True)
    bake_s = time.perf_counter() - t0
    write_text(done, json.dumps({**ing, "bake_s": bake_s}, indent=2, sort_keys=True) + "\n")
    return res.path, bake_s, False


# ------------------------------------------------------------------------------------------------
# masks and bytes


def visible_fraction(bundle) -> np.ndarray:
    """float64 [L, Hg, Wg]: per light, the fraction of its stored samples each geometry subsample
    sees (lit page 1, occluded page 0, mixed page: the popcount of its bits / N)."""
    from relight.model import PAGE_LIT, PAGE_MIXED

    man = bundle.manifest
    W, H = man.resolution
    hg, wg = H * man.ss_geometry, W * man.ss_geometry
    P = man.page_size
    out = np.zeros((len(man.lights), hg, wg))
    for li, light in enumerate(man.lights):
        vis = bundle.visibility(li)
        py_n, px_n = vis.page_class.shape
        frac = np.zeros((py_n * P, px_n * P))
        cls = np.repeat(np.repeat(vis.page_class, P, axis=0), P, axis=1)
        frac[cls == PAGE_LIT] = 1.0
        n = light.num_samples
        last = np.uint32((1 << (n % 32)) - 1) if n % 32 else np.uint32(0xFFFFFFFF)
        for py, px in zip(*np.nonzero(vis.page_class == PAGE_MIXED)):
            words = vis.pool[int(vis.page_index[py, px])].copy()  # [P, P, words]
            words[..., -1] &= last
            cnt = np.unpackbits(words.view(np.uint8), axis=-1).sum(axis=-1)
            frac[py * P:(py + 1) * P, px * P:(px + 1) * P] = cnt / n
        out[li] = frac[:hg, :wg]
    return out


def penumbra_mask(bundle) -> np.ndarray:
    """bool [H, W]: pixels with a geometry subsample that sees part of a light (0 < fraction < 1)."""
    man = bundle.manifest
    W, H = man.resolution
    s = man.ss_geometry
    f = visible_fraction(bundle)
    part = ((f > 0) & (f < 1)).any(axis=0)
    return part.reshape(H, s, W, s).any(axis=(1, 3))


def surface_masks(bundle) -> dict[str, np.ndarray]:
    """bool [H, W] per surface name: pixels whose first geometry subsample lies on it."""
    man = bundle.manifest
    W, H = man.resolution
    s = man.ss_geometry
    first = bundle.geometry().surface_id.reshape(H, s, W, s)[:, 0, :, 0]
    return {sf.name: first == sf.surface_id for sf in man.surfaces}


def visibility_bytes(bundle) -> dict[str, int]:
    """The visibility's bytes: ``loaded`` (page tables + pools as a reader holds them,
    relight.reader.declared_bytes), ``pool`` (the pools alone) and ``file`` (its files on disk)."""
    from relight.reader import declared_bytes

    man = bundle.manifest
    dec = declared_bytes(man)
    pool = sum(v for k, v in dec.items() if k.startswith("pool:"))
    root = Path(bundle.path)
    root = root.parent if root.is_file() else root
    files = [man.files["pageTable"], *man.light_pool_files.values()]
    return {"loaded": pool + dec["pageTable"], "pool": pool, "mixed_pages": int(sum(man.mixed_pages.values())),
            "file": int(sum((root / f).stat().st_size for f in files if (root / f).is_file()))}


def region_metrics(ref: np.ndarray, img: np.ndarray, flip_map: np.ndarray, region: np.ndarray, peak: float) -> dict:
    """PSNR (the interior's ``peak``, so that regions compare), relative MSE and mean FLIP (of the
    interior's FLIP map, :func:`relight_tools.accuracy.masked_metrics`) over ``region`` (bool [H, W])."""
    if not region.any():
        return {"psnr_db": None, "mean_flip": None, "rel_mse": None, "pixels": 0}
    d = (np.asarray(img, np.float64) - np.asarray(ref, np.float64))[region]
    mse = float(np.mean(d * d))
    r2 = float(np.sum(np.asarray(ref, np.float64)[region] ** 2))
    return {"psnr_db": math.inf if mse == 0 else 10.0 * math.log10(peak * peak / mse),
            "mean_flip": float(flip_map[region].mean()), "rel_mse": float(np.sum(d * d) / r2) if r2 > 0 else None,
            "pixels": int(region.sum())}


# ------------------------------------------------------------------------------------------------
# the sweep


@dataclass
class EstimatorPoint:
    """One (bake, variant, Look, thread count): median wall time in ms of the timed renders after a
    warm-up, their CPU times, the 1-minute load average when the point started; errors on the interior
    and penumbra pixels against the reference (the same for every thread count)."""

    scene: str
    look: str
    setting: str
    ss_geometry: int
    ss_uv: int
    samples: list[int]
    estimator: str
    prefilter: bool
    shading_rate: int
    s: int
    variant: str
    threads: int
    median_ms: float
    times_ms: list[float]
    median_cpu_ms: float
    cpu_ms: list[float]
    load_1min: float
    pairs: int
    width: int
    height: int
    bundle_bytes: int
    visibility_bytes: int
    psnr_db: float
    mean_flip: float
    rel_mse: float
    penumbra_psnr_db: float | None
    penumbra_flip: float | None
    extra: dict = field(default_factory=dict)


def _renderer_options() -> set[str]:
    from relight.render import Renderer

    return set(inspect.signature(Renderer.__init__).parameters)


def _kwargs(v: Variant, s: int, options: set[str]) -> tuple[dict | None, str]:
    """Renderer keyword arguments of ``v``, or None and the reason where this renderer lacks one."""
    kw: dict = {}
    if v.estimator != "mc":
        kw["estimator"] = v.estimator
    if v.prefilter:
        kw["prefilter"] = True
    if v.shading_rate is not None and v.shading_rate != s:
        kw["shading_rate"] = v.shading_rate
    missing = sorted(set(kw) - options)
    if missing:
        return None, f"Renderer has no {', '.join(missing)} argument in this checkout"
    return kw, ""


def _resolve_threads(labels: tuple[str, ...]) -> dict[str, int]:
    from relight.threads import default_threads, parse_threads, usable_cpus

    out = {}
    for lab in labels:
        out[lab] = default_threads() if lab == "default" else usable_cpus() if lab == "all" else parse_threads(lab, "--threads")
    return out


def _time(r, look, repeats: int, max_s: float) -> tuple[np.ndarray, list[float], list[float]]:
    """Warm-up render (compiles, fills the allocator), then up to ``repeats`` from scratch (cache
    cleared) until their wall times add up to ``max_s`` (at least one). Wall: RenderStats.seconds;
    CPU: the process's CPU time over the same call (above the wall time: more than one busy thread;
    below it at one thread: the machine took the core away)."""
    img = r.render(look, "direct")
    wall, cpu = [], []
    for _ in range(repeats):
        r.clear_cache()
        c0 = time.process_time()
        img = r.render(look, "direct")
        cpu.append((time.process_time() - c0) * 1e3)
        wall.append(r.stats.seconds * 1e3)
        if sum(wall) >= max_s * 1e3:
            break
    return img, wall, cpu


def _look_doc(name: str, surfaces: tuple[str, ...], maps_dir: Path) -> dict:
    from .accuracy import _look
    from .demo import WALLS

    if name == "glossy":
        return {"relightLook": "1.0", "surfaces": {w: {"shininess": GLOSSY_SHININESS} for w in WALLS if w in surfaces}}
    try:
        return _look(name, surfaces, maps_dir)
    except ValueError as e:
        raise ValueError(f"{e}, glossy") from None


def _env() -> dict:
    from relight.render.bench import environment

    env = environment("cpu")
    env["nice"] = os.nice(0)
    env["load_avg_start"] = list(os.getloadavg())
    # the renderer's code and data as measured (the working tree need not be committed)
    import relight

    sdk = Path(relight.__file__).resolve().parent
    env["renderer_sources"] = {str(f.relative_to(sdk)): _sha(f.read_bytes())[:16]
                               for f in sorted([*sdk.glob("render/*.py"), sdk / "ltc.py", *sdk.glob("data/*")]) if f.is_file()}
    env["RELIGHT_NUM_THREADS"] = os.environ.get("RELIGHT_NUM_THREADS")
    env["OMP_NUM_THREADS"] = os.environ.get("OMP_NUM_THREADS")
    return env


class _DynamoFallbacks(logging.Handler):
    """Collects torch._dynamo's warnings that a kernel hit the recompile limit (it then runs eagerly),
    each with the point being measured when it came."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.where = ""
        self.seen: list[dict] = []

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        if "recompile_limit" in msg or "cache_size_limit" in msg:
            self.seen.append({"while": self.where, "message": msg.splitlines()[0]})


@contextmanager
def _dynamo_watch():
    import torch._dynamo.config as cfg

    log = logging.getLogger("torch._dynamo")
    h = _DynamoFallbacks()
    old = cfg.recompile_limit
    cfg.recompile_limit = max(old, RECOMPILE_LIMIT)
    log.addHandler(h)
    try:
        yield h
    finally:
        log.removeHandler(h)
        cfg.recompile_limit = old


def run_estimator_bench(plan: EstimatorPlan, out_dir: str | os.PathLike, cache_dir: str | os.PathLike | None = None,
                        compile: bool | None = True, progress: bool = True) -> dict:
    """Run ``plan``; write the outputs of the module docstring into ``out_dir``; return the result
    (the JSON document). ``cache_dir``: references and bakes (default ``out_dir/cache``). torch's
    recompile limit is RECOMPILE_LIMIT meanwhile."""
    with _dynamo_watch() as watch:
        return _run(plan, out_dir, cache_dir, compile, progress, watch)


def _run(plan: EstimatorPlan, out_dir, cache_dir, compile: bool | None, progress: bool, watch: _DynamoFallbacks) -> dict:
    from relight import open_bundle
    from relight.render import Renderer

    from .mapgen import write_maps
    from .scenes import SCENES

    if plan.scene not in SCENES:
        raise ValueError(f"unknown scene {plan.scene!r}: use one of {', '.join(SCENES)}")
    if plan.repeats < 1 or min(plan.ref_spp.get(lk, 2) for lk in plan.looks) < 2:
        raise ValueError("repeats must be >= 1 and every reference spp >= 2")
    sc = SCENES[plan.scene]
    xml = Path(sc.xml)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(cache_dir) if cache_dir is not None else out / "cache"
    maps_dir = (cache / "maps").resolve()
    write_maps(maps_dir, sorted({k for k in plan.looks if k not in ("base", "glossy")}), size=256, formats=("png",))
    looks = {lk: _look_doc(lk, sc.surfaces, maps_dir) for lk in plan.looks}
    threads = _resolve_threads(plan.threads)
    counts = list(dict.fromkeys(threads.values()))
    options = _renderer_options()
    env = _env()
    t_start = time.perf_counter()

    samples_settings = ([Setting(plan.samples_ss[0], plan.samples_ss[1], str(n)) for n in plan.sample_counts]
                        if plan.samples_ss else [])
    jobs = [(st, plan.bake_seed) for st in plan.settings]
    jobs += [(st, seed) for st in samples_settings for seed in plan.sample_seeds if (st, seed) not in jobs]
    bar = tqdm(total=len(jobs) + len(looks), desc=f"relight bench-estimators ({plan.name})", unit="step",
               disable=not progress)
    bakes: dict[tuple[Setting, int], dict] = {}
    for st, seed in jobs:
        bar.set_postfix_str(f"bake {st.label} seed {seed}")
        path, bake_s, hit = cached_bake(cache, sc, st, seed)
        b = open_bundle(path)
        bakes[(st, seed)] = {"path": path, "bake_s": bake_s, "cached": hit, "bundle": b,
                             "vis": visibility_bytes(b)}
        bar.update()
    first = next(iter(bakes.values()))["bundle"]
    mask = np.logical_and.reduce([interior_mask(v["bundle"]) for v in bakes.values()])
    densest = max(bakes.values(), key=lambda v: (min(l.num_samples for l in v["bundle"].manifest.lights),
                                                 v["bundle"].manifest.ss_geometry))["bundle"]
    pen = penumbra_mask(densest) & mask
    surf = {k: m & mask for k, m in surface_masks(first).items()}
    regions = {"penumbra": pen, "unshadowed or fully shadowed": mask & ~pen, **surf}

    refs: dict[str, dict] = {}
    for lk, doc in looks.items():
        spp = plan.ref_spp.get(lk, 4096)
        bar.set_postfix_str(f"{lk}: Mitsuba reference, {spp} spp")
        h0, h1, hit, key = cached_reference(cache, xml, sc.surfaces, doc, spp, maps_dir)
        ref = (h0.astype(np.float64) + h1) / 2
        noise_mse = float(np.mean(((h0.astype(np.float64) - h1) ** 2)[mask])) / 4
        peak = float(ref[mask].max())
        refs[lk] = {"ref": ref, "peak": peak, "spp": spp, "cached": hit, "key": key,
                    "noise_psnr_db": 10.0 * math.log10(peak * peak / noise_mse) if noise_mse > 0 else math.inf,
                    "noise_psnr_penumbra_db": _noise_psnr(h0, h1, pen, peak)}
        bar.update()

    n_render = sum(len(plan.variants(max(st.ss_geometry, st.ss_uv))) for st in plan.settings) * len(looks)
    n_render += len(samples_settings) * len(plan.sample_seeds) * len(plan.samples_variants) * len(looks)
    bar.total += n_render
    bar.refresh()
    points: list[EstimatorPoint] = []
    unsupported: list[dict] = []
    keep: dict[str, dict] = {lk: {} for lk in looks}  # images for the comparison picture
    for st in plan.settings:
        b = bakes[(st, plan.bake_seed)]
        s = max(st.ss_geometry, st.ss_uv)
        validated = False
        for v in plan.variants(s):
            kw, why = _kwargs(v, s, options)
            if kw is None:
                unsupported.append({"setting": st.label, "variant": v.label(s), "reason": why})
                bar.update(len(looks))
                continue
            try:
                r = Renderer(b["path"], "cpu", compile=compile, validate=not validated, threads=counts[0], **kw)
            except (ValueError, NotImplementedError) as e:  # the renderer refuses this variant
                unsupported.append({"setting": st.label, "variant": v.label(s), "reason": f"{type(e).__name__}: {e}"})
                bar.update(len(looks))
                continue
            validated = True
            for lk, doc in looks.items():
                bar.set_postfix_str(f"{st.label} {v.label(s)} {lk}")
                watch.where = f"{st.label} {v.label(s)} {lk}"
                img = None
                first_point = None
                for n in counts:
                    r.threads = n
                    load = os.getloadavg()[0]
                    im, wall, cpu = _time(r, doc, plan.repeats, plan.max_timed_s)
                    if r.stats.threads != n:
                        raise RuntimeError(f"the renderer ran {r.stats.threads} threads, {n} were asked for")
                    if img is None:
                        img = im
                        met, fm = masked_metrics(refs[lk]["ref"], img, mask)
                        pm = region_metrics(refs[lk]["ref"], img, fm, pen, refs[lk]["peak"])
                    man = r.manifest
                    points.append(EstimatorPoint(
                        scene=plan.scene, look=lk, setting=st.label, ss_geometry=st.ss_geometry, ss_uv=st.ss_uv,
                        samples=[l.num_samples for l in man.lights], estimator=v.estimator, prefilter=v.prefilter,
                        shading_rate=v.rate(s), s=s, variant=v.label(s), threads=n,
                        median_ms=statistics.median(wall), times_ms=wall, median_cpu_ms=statistics.median(cpu),
                        cpu_ms=cpu, load_1min=load,
                        pairs=r.stats.pairs, width=man.width, height=man.height,
                        bundle_bytes=int(sum(_declared(man).values())), visibility_bytes=b["vis"]["loaded"],
                        psnr_db=met["psnr_db"], mean_flip=met["mean_flip"], rel_mse=met["rel_mse"],
                        penumbra_psnr_db=pm["psnr_db"], penumbra_flip=pm["mean_flip"],
                        extra={k: getattr(r.stats, k) for k in ("vis_pairs", "analytic_rows", "ratio_rows", "compiled")
                               if hasattr(r.stats, k)}))
                    first_point = first_point or points[-1]
                _keep(keep[lk], st, v, s, img, fm, first_point)
                bar.update()
            del r

    samples_rows = []
    for st in samples_settings:
        s = max(st.ss_geometry, st.ss_uv)
        for seed in plan.sample_seeds:
            b = bakes[(st, seed)]
            for v in plan.samples_variants:
                kw, why = _kwargs(v, s, options)
                try:
                    r = None if kw is None else Renderer(b["path"], "cpu", compile=compile, threads=counts[0], **kw)
                except (ValueError, NotImplementedError) as e:
                    r, why = None, f"{type(e).__name__}: {e}"
                for lk, doc in looks.items():
                    bar.set_postfix_str(f"samples {st.samples} seed {seed} {v.label(s)} {lk}")
                    watch.where = f"samples sweep {st.label} seed {seed} {v.label(s)} {lk} (untimed)"
                    if r is None:
                        unsupported.append({"setting": st.label, "variant": v.label(s), "reason": why, "sweep": "samples"})
                        bar.update()
                        continue
                    img = r.render(doc, "direct")
                    met, fm = masked_metrics(refs[lk]["ref"], img, mask)
                    pm = region_metrics(refs[lk]["ref"], img, fm, pen, refs[lk]["peak"])
                    samples_rows.append({"look": lk, "samples": int(st.samples), "seed": seed, "variant": v.label(s),
                                         "estimator": v.estimator, "prefilter": v.prefilter,
                                         "penumbra_psnr_db": pm["psnr_db"], "penumbra_flip": pm["mean_flip"],
                                         "penumbra_rel_mse": pm["rel_mse"], "psnr_db": met["psnr_db"],
                                         "mean_flip": met["mean_flip"], "visibility": b["vis"],
                                         "pairs": r.stats.pairs, "vis_pairs": r.stats.vis_pairs})
                    bar.update()
                del r
    bar.close()

    result = {
        "plan": _plan_doc(plan), "environment": env, "threads": threads, "compiled": compile,
        "renderer_options": sorted(options & {"estimator", "prefilter", "shading_rate"}),
        "reference": {lk: {k: v for k, v in d.items() if k != "ref"} for lk, d in refs.items()},
        "reference_integrator": "Mitsuba direct, emitter sampling only, relight BSDF, two independent halves",
        "interior_pixels": int(mask.sum()), "penumbra_pixels": int(pen.sum()),
        "bakes": [{"setting": st.label, "seed": seed, "bake_s": v["bake_s"], "cached": v["cached"], "visibility": v["vis"]}
                  for (st, seed), v in bakes.items()],
        "points": [asdict(p) for p in points], "unsupported": unsupported,
        "recompile_limit": RECOMPILE_LIMIT, "dynamo_fallbacks": watch.seen,
    }
    result["fronts"] = fronts(result["points"])
    result["ratios"] = ratios(result["points"])
    # one thread: the process's CPU time is the work done, less disturbed than the wall time by other
    # processes on a loaded machine (its wall time waits for the core; its CPU time does not)
    result["ratios_cpu_1_thread"] = ratios(result["points"], "median_cpu_ms", threads=1)
    result["samples_sweep"] = {"ss": list(plan.samples_ss) if plan.samples_ss else None, "seeds": plan.sample_seeds,
                               "rows": samples_rows, "needed": samples_needed(samples_rows)}
    result["regions"] = {lk: _compare_regions(keep[lk], refs[lk], regions) for lk in looks}
    env["load_avg_end"] = list(os.getloadavg())
    result["seconds"] = time.perf_counter() - t_start
    pictures = [_picture(out / f"estimators_{plan.scene}_{lk}.png", plan.scene, lk, refs[lk], mask, keep[lk])
                for lk in looks if keep[lk].get("mc_best") is not None]
    result["pictures"] = [p.name for p in pictures if p is not None]
    write_text(out / "estimators.json", json.dumps(result, indent=2, default=_json_default) + "\n")
    _write_csv(out / "estimators.csv", points)
    _plot_fronts(out / f"estimators_{plan.scene}.png", result)
    if samples_rows:
        _plot_samples(out / f"estimators_samples_{plan.scene}.png", result)
    write_text(out / "estimators.txt", report(result) + "\n")
    return result


def _declared(man) -> dict[str, int]:
    from relight.reader import declared_bytes

    return declared_bytes(man)


def _noise_psnr(h0: np.ndarray, h1: np.ndarray, region: np.ndarray, peak: float) -> float | None:
    if not region.any():
        return None
    mse = float(np.mean(((h0.astype(np.float64) - h1) ** 2)[region])) / 4
    return 10.0 * math.log10(peak * peak / mse) if mse > 0 else math.inf


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"not JSON: {type(v).__name__}")


def _plan_doc(plan: EstimatorPlan) -> dict:
    d = asdict(plan)
    d["settings"] = [st.label for st in plan.settings]
    d["samples_variants"] = [asdict(v) for v in plan.samples_variants]
    return d


def _keep(k: dict, st: Setting, v: Variant, s: int, img, fm, p: EstimatorPoint) -> None:
    """Keep what the comparison picture shows: the most accurate mc point (by FLIP), the analytic
    render of every bake at k = S without and with prefilter, and the most accurate analytic point."""
    entry = {"setting": st.label, "variant": v.label(s), "img": img, "flip": fm, "point": p}
    if v.estimator == "mc" and (k.get("mc_best") is None or p.mean_flip < k["mc_best"]["point"].mean_flip):
        k["mc_best"] = entry
    if v.estimator == "analytic":
        if v.shading_rate is None:
            k.setdefault("analytic_full", {})[(st.label, v.prefilter)] = entry
        if k.get("analytic_best") is None or p.mean_flip < k["analytic_best"]["point"].mean_flip:
            k["analytic_best"] = entry


def _pairs_for_picture(k: dict) -> list[tuple[str, dict]]:
    """(title, entry): mc's most accurate point, analytic on the same bake at k = S (prefilter off,
    on) where measured, analytic's most accurate point."""
    out = [("mc, most accurate", k["mc_best"])]
    full = k.get("analytic_full", {})
    for pf in (False, True):
        e = full.get((k["mc_best"]["setting"], pf))
        if e is not None:
            out.append((f"analytic, same bake{', prefilter' if pf else ''}", e))
    if k.get("analytic_best") is not None and all(e is not k["analytic_best"] for _, e in out):
        out.append(("analytic, most accurate", k["analytic_best"]))
    return out


def _compare_regions(k: dict, ref: dict, regions: dict[str, np.ndarray]) -> list[dict]:
    """Error per region (penumbra, the rest, each surface) of the picture's renders: where analytic
    is less accurate than mc."""
    if k.get("mc_best") is None:
        return []
    rows = []
    for title, e in _pairs_for_picture(k):
        rows.append({"render": title, "setting": e["setting"], "variant": e["variant"],
                     "regions": {name: region_metrics(ref["ref"], e["img"], e["flip"], m, ref["peak"])
                                 for name, m in regions.items()}})
    return rows


# ------------------------------------------------------------------------------------------------
# fronts, ratios, samples needed


def _groups(points: list[dict]) -> list[tuple[str, str, int]]:
    return sorted({(p["scene"], p["look"], p["threads"]) for p in points})


#: Error metrics of the fronts: (point key, lower is better).
METRICS = (("mean_flip", True), ("psnr_db", False))


def _err(p: dict, key: str, lower: bool) -> float:
    v = p[key]
    return math.nan if v is None else (v if lower else -v)


def fronts(points: list[dict]) -> list[dict]:
    """Per (scene, Look, threads, estimator, metric): the indices (into ``points``) of its Pareto front."""
    out = []
    for scene, look, n in _groups(points):
        for est in ESTIMATORS:
            idx = [i for i, p in enumerate(points) if (p["scene"], p["look"], p["threads"], p["estimator"]) == (scene, look, n, est)]
            if not idx:
                continue
            for key, lower in METRICS:
                f = pareto_front([points[i]["median_ms"] for i in idx], [_err(points[i], key, lower) for i in idx])
                out.append({"scene": scene, "look": look, "threads": n, "estimator": est, "metric": key,
                            "points": [idx[j] for j in f]})
    return out


def ratios(points: list[dict], time_key: str = "median_ms", threads: int | None = None) -> list[dict]:
    """Per (scene, Look, threads, metric), at the error of every point of the mc front (and of the
    analytic front): the fastest mc and analytic points with that error or better and mc's time over
    analytic's (None where one estimator never reaches it); times are the points' ``time_key``, point
    numbers index ``points``; ``threads``: only that thread count. ``at_mc_best``: at mc's most
    accurate point; ``preview``: each estimator's fastest point with FLIP <= PREVIEW_FLIP."""
    out = []
    for scene, look, n in [g for g in _groups(points) if threads is None or g[2] == threads]:
        sel = {e: [i for i, p in enumerate(points) if (p["scene"], p["look"], p["threads"], p["estimator"]) == (scene, look, n, e)]
               for e in ESTIMATORS}
        if not sel["mc"] or not sel["analytic"]:
            continue
        for key, lower in METRICS:
            t = {e: [points[i][time_key] for i in sel[e]] for e in ESTIMATORS}
            err = {e: [_err(points[i], key, lower) for i in sel[e]] for e in ESTIMATORS}
            levels = []
            for src in ESTIMATORS:
                for j in pareto_front(t[src], err[src]):
                    target = err[src][j]
                    at = {e: time_at_error(t[e], err[e], target) for e in ESTIMATORS}
                    row = {"from": src, "error": target if lower else -target}
                    for e in ESTIMATORS:
                        row[f"{e}_point"] = None if at[e] is None else sel[e][at[e]]
                        row[f"{e}_ms"] = None if at[e] is None else t[e][at[e]]
                    row["ratio"] = (row["mc_ms"] / row["analytic_ms"]) if at["mc"] is not None and at["analytic"] is not None else None
                    levels.append(row)
            best = [r for r in levels if r["from"] == "mc"]
            best = min(best, key=lambda r: (r["error"] if lower else -r["error"])) if best else None
            out.append({"scene": scene, "look": look, "threads": n, "metric": key, "time_key": time_key, "levels": levels,
                        "at_mc_best": best})
        pv = {}
        for e in ESTIMATORS:
            j = time_at_error([points[i][time_key] for i in sel[e]], [points[i]["mean_flip"] for i in sel[e]], PREVIEW_FLIP)
            pv[e] = None if j is None else sel[e][j]
        out.append({"scene": scene, "look": look, "threads": n, "metric": "preview", "flip_max": PREVIEW_FLIP,
                    "mc_point": pv["mc"], "analytic_point": pv["analytic"],
                    "time_key": time_key, "ratio": (points[pv["mc"]][time_key] / points[pv["analytic"]][time_key])
                    if pv["mc"] is not None and pv["analytic"] is not None else None})
    return out


def samples_needed(rows: list[dict]) -> list[dict]:
    """Per Look and variant, the seed-mean penumbra FLIP at each sample count; and, per Look, for
    the mc estimator's penumbra FLIP at each count N (1.0's error with N stored samples), the fewest
    samples with which each other variant's seed-mean penumbra FLIP is as low or lower, with their
    visibility bytes (seed mean); ``plateau``: per variant, the fewest samples within
    PLATEAU_MARGIN of its own error at the most samples."""
    out = []
    for look in sorted({r["look"] for r in rows}):
        by: dict[str, dict[int, list[dict]]] = {}
        for r in rows:
            if r["look"] == look and r["penumbra_flip"] is not None:
                by.setdefault(r["variant"], {}).setdefault(r["samples"], []).append(r)
        mean = {v: {n: {"penumbra_flip": statistics.fmean(x["penumbra_flip"] for x in rs),
                        "penumbra_psnr_db": statistics.fmean(x["penumbra_psnr_db"] for x in rs),
                        "visibility_loaded": statistics.fmean(x["visibility"]["loaded"] for x in rs),
                        "visibility_file": statistics.fmean(x["visibility"]["file"] for x in rs), "seeds": len(rs)}
                    for n, rs in sorted(d.items())} for v, d in by.items()}
        mc = next((v for v in mean if v.startswith("mc ") and "prefilter" not in v), None)
        matches = []
        if mc is not None:
            for n_mc, m in mean[mc].items():
                row = {"mc_samples": n_mc, "mc_penumbra_flip": m["penumbra_flip"], "mc_visibility_loaded": m["visibility_loaded"]}
                for v, d in mean.items():
                    if v == mc:
                        continue
                    ok = [n for n, x in d.items() if x["penumbra_flip"] <= m["penumbra_flip"]]
                    n_v = min(ok) if ok else None
                    row[v] = None if n_v is None else {"samples": n_v, "penumbra_flip": d[n_v]["penumbra_flip"],
                                                       "visibility_loaded": d[n_v]["visibility_loaded"],
                                                       "visibility_file": d[n_v]["visibility_file"]}
                matches.append(row)
        plateau = {}
        for v, d in mean.items():
            top = d[max(d)]["penumbra_flip"]
            n_p = min(n for n, x in d.items() if x["penumbra_flip"] <= (1 + PLATEAU_MARGIN) * top)
            plateau[v] = {"samples": n_p, "penumbra_flip": d[n_p]["penumbra_flip"], "at_most_samples": top,
                          "most_samples": max(d), "visibility_loaded": d[n_p]["visibility_loaded"]}
        out.append({"look": look, "mean": {v: {str(n): x for n, x in d.items()} for v, d in mean.items()},
                    "mc_variant": mc, "equal_penumbra_error": matches, "plateau": plateau,
                    "plateau_margin": PLATEAU_MARGIN})
    return out


# ------------------------------------------------------------------------------------------------
# outputs


_CSV_FIELDS = ["scene", "look", "setting", "estimator", "prefilter", "shading_rate", "s", "threads", "samples",
               "median_ms", "load_1min", "pairs", "psnr_db", "mean_flip", "rel_mse", "penumbra_psnr_db",
               "penumbra_flip", "visibility_bytes", "bundle_bytes"]


def _write_csv(path: Path, points: list[EstimatorPoint]) -> None:
    from relight.render.bench import write_csv

    write_csv(path, points, _CSV_FIELDS)


_COLORS = {"mc": "tab:blue", "analytic": "tab:orange"}


def _plot_fronts(path: Path, result: dict) -> None:
    """Rows: Looks; columns: FLIP and PSNR against time; every point faint (filled: prefilter on;
    size: shading rate), each estimator's front a step line (solid: the first thread count, dashed:
    the others), the equal-error ratio at mc's most accurate point in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = result["points"]
    looks = list(dict.fromkeys(p["look"] for p in pts)) or ["(none)"]
    counts = list(dict.fromkeys(result["threads"].values()))
    fig, axes = plt.subplots(len(looks), 2, figsize=(14, 4.6 * len(looks)), squeeze=False)
    for row, look in enumerate(looks):
        for col, (key, lower) in enumerate(METRICS):
            ax = axes[row][col]
            for est in ESTIMATORS:
                mine = [p for p in pts if p["look"] == look and p["estimator"] == est and p["threads"] == counts[0]]
                for pf in (False, True):
                    sel = [p for p in mine if p["prefilter"] == pf]
                    if sel:
                        ax.scatter([p["median_ms"] for p in sel], [p[key] for p in sel],
                                   s=[12 + 36 * p["shading_rate"] / p["s"] for p in sel],
                                   facecolors=_COLORS[est] if pf else "none", edgecolors=_COLORS[est], alpha=0.45,
                                   lw=0.8, label=f"{est}, prefilter {'on' if pf else 'off'}")
            for f in result["fronts"]:
                if f["look"] != look or f["metric"] != key:
                    continue
                fp = [pts[i] for i in f["points"]]
                style = "-" if f["threads"] == counts[0] else "--"
                ax.step([p["median_ms"] for p in fp], [p[key] for p in fp], where="post", ls=style,
                        color=_COLORS[f["estimator"]], lw=1.6 if style == "-" else 0.9,
                        label=f"{f['estimator']} front, {f['threads']} thread{'s' if f['threads'] > 1 else ''}")
                if style == "-":
                    for p in fp:
                        ax.annotate(f"{p['ss_geometry']}/{p['ss_uv']} {p['samples'][0]} k{p['shading_rate']}"
                                    f"{' pf' if p['prefilter'] else ''}", (p["median_ms"], p[key]), fontsize=5.5,
                                    textcoords="offset points", xytext=(3, 3 if lower else -8), color=_COLORS[f["estimator"]])
            ref = result["reference"].get(look)
            if key == "psnr_db" and ref:
                ax.axhline(ref["noise_psnr_db"], color="gray", ls=":", lw=0.8, label="reference's own noise")
            r = next((x for x in result["ratios"] if x["look"] == look and x["metric"] == key and x["threads"] == counts[0]), None)
            note = ""
            if r and r["at_mc_best"]:
                b = r["at_mc_best"]
                note = (f"; at mc's best ({_fmt(b['error'], key)}): mc {b['mc_ms']:.1f} ms, "
                        + (f"analytic {b['analytic_ms']:.1f} ms = {b['ratio']:.1f}x" if b["ratio"] else "analytic does not reach it"))
            ax.set_xscale("log")
            if key == "mean_flip":
                ax.set_yscale("log")
            ax.set_xlabel(f"median render time, ms (CPU, {counts[0]} thread{'s' if counts[0] > 1 else ''} "
                          f"solid{', ' + ', '.join(map(str, counts[1:])) + ' dashed' if len(counts) > 1 else ''})")
            ax.set_ylabel("mean HDR-FLIP (lower is better)" if key == "mean_flip" else "PSNR, dB (higher is better)")
            ax.set_title(f"{look}{note}", fontsize=8)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=6, loc="upper right" if lower else "lower right")
    scene = pts[0]["scene"] if pts else result["plan"]["scene"]
    fig.suptitle(f"relight bench-estimators: {scene}, time against error vs Mitsuba, both Pareto fronts "
                 "(labels: geometry/UV SS, samples, shading rate k, pf = prefilter)", fontsize=10)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _plot_samples(path: Path, result: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["samples_sweep"]["rows"]
    looks = list(dict.fromkeys(r["look"] for r in rows))
    fig, axes = plt.subplots(1, len(looks) + 1, figsize=(5.2 * (len(looks) + 1), 4.4), squeeze=False)
    for ax, look in zip(axes[0], looks):
        for v in dict.fromkeys(r["variant"] for r in rows):
            sel = [r for r in rows if r["look"] == look and r["variant"] == v and r["penumbra_flip"] is not None]
            ns = sorted({r["samples"] for r in sel})
            vals = [[r["penumbra_flip"] for r in sel if r["samples"] == n] for n in ns]
            est = v.split()[0]
            ax.plot(ns, [statistics.fmean(x) for x in vals], "o-" if "prefilter" in v else "s--", color=_COLORS[est],
                    label=v, ms=4)
            ax.fill_between(ns, [min(x) for x in vals], [max(x) for x in vals], color=_COLORS[est], alpha=0.12)
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel("stored light samples (re-baked; band: min..max over seeds)")
        ax.set_ylabel("mean HDR-FLIP on penumbra pixels")
        ax.set_title(f"{look}: penumbra error vs stored samples", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    ax = axes[0][-1]
    bakes = [b for b in result["bakes"] if b["setting"].startswith("{0}x{0}/{1}x{1} SS,".format(*result["samples_sweep"]["ss"]))]
    for key, style in (("loaded", "o-"), ("file", "s--")):
        ns = sorted({int(b["setting"].rsplit(", ", 1)[1]) for b in bakes})
        ax.plot(ns, [statistics.fmean(b["visibility"][key] / 1024 for b in bakes
                                      if int(b["setting"].rsplit(", ", 1)[1]) == n) for n in ns], style,
                label={"loaded": "as loaded (page tables + pools)", "file": "files on disk (EXR)"}[key])
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("stored light samples")
    ax.set_ylabel("visibility KiB")
    ax.set_title("visibility bytes of the bake", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ss = result["samples_sweep"]["ss"]
    fig.suptitle(f"relight bench-estimators: stored samples, {result['plan']['scene']} at {ss[0]}x{ss[0]}/{ss[1]}x{ss[1]} SS "
                 f"({result['penumbra_pixels']} penumbra pixels)", fontsize=10)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _picture(path: Path, scene: str, look: str, ref: dict, mask: np.ndarray, k: dict) -> Path | None:
    """Top: Mitsuba and the renders of :func:`_pairs_for_picture`; bottom: their FLIP maps and
    FLIP(analytic, same bake) - FLIP(mc, most accurate): red where analytic's error is larger."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from relight.imageio import to_srgb8

    pairs = _pairs_for_picture(k)
    r = ref["ref"]
    exposure = -math.log2(max(float(np.percentile(r[mask], 99)), 1e-12))
    h, w = mask.shape
    ncol = 1 + len(pairs)
    fig, axes = plt.subplots(2, ncol, figsize=(ncol * 2.7 * max(w / h, 0.6), 2 * 3.5), squeeze=False)
    axes[0][0].imshow(to_srgb8(np.where(mask[..., None], r, 0), exposure), interpolation="nearest")
    axes[0][0].set_title(f"Mitsuba direct ({ref['spp']} spp)", fontsize=7)
    # FLIP maps on one scale that shows them: 0 .. the 99.5th percentile of all shown (at least 0.05)
    vmax = max(0.05, float(np.percentile(np.concatenate([e["flip"][mask] for _, e in pairs]), 99.5)))
    for j, (title, e) in enumerate(pairs, start=1):
        p = e["point"]
        axes[0][j].imshow(to_srgb8(np.where(mask[..., None], e["img"], 0), exposure), interpolation="nearest")
        axes[0][j].set_title(f"{title}\n{e['setting']}, {e['variant']}\n{p.median_ms:.1f} ms, {p.psnr_db:.1f} dB, "
                             f"FLIP {p.mean_flip:.4f}", fontsize=6)
        axes[1][j].imshow(e["flip"], cmap="magma", vmin=0, vmax=vmax, interpolation="nearest")
        axes[1][j].set_title(f"HDR-FLIP (mean {p.mean_flip:.4f}), 0..{vmax:.2f}", fontsize=7)
    same = pairs[1][1] if len(pairs) > 1 else None
    if same is not None:
        d = np.where(mask, same["flip"] - pairs[0][1]["flip"], 0.0)
        lim = max(float(np.percentile(np.abs(d[mask]), 99.5)), 1e-6)
        axes[1][0].imshow(d, cmap="coolwarm", vmin=-lim, vmax=lim, interpolation="nearest")
        axes[1][0].set_title(f"FLIP(analytic) - FLIP(mc), +-{lim:.3f}\nred: analytic worse", fontsize=6)
    for ax in np.ravel(axes):
        ax.axis("off")
    fig.suptitle(f"{scene}, look '{look}': interior pixels (others black)", fontsize=9)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path


def _fmt(v, key: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"FLIP {v:.4f}" if key == "mean_flip" else f"{v:.2f} dB" if key == "psnr_db" else f"{v:.4g}"


def report(result: dict) -> str:
    """The result as text: environment, unsupported variants, both fronts, the equal-error ratios,
    the samples sweep and the regions where analytic's error differs from mc's."""
    env = result["environment"]
    pts = result["points"]
    lines = [f"relight bench-estimators {result['plan']['name']} ({result['plan']['scene']}) on {env['cpu']}, torch "
             f"{env['torch']}, nice {env['nice']}, load average {', '.join(f'{x:.2f}' for x in env['load_avg_start'])} "
             f"at the start, {', '.join(f'{x:.2f}' for x in env.get('load_avg_end', []))} at the end; "
             f"{result['seconds']:.0f} s; threads {result['threads']}",
             f"reference: {result['reference_integrator']}; " + ", ".join(
                 f"{lk} {r['spp']} spp ({'cached' if r['cached'] else 'rendered'}, own noise {r['noise_psnr_db']:.1f} dB, "
                 f"penumbra {_fmt(r['noise_psnr_penumbra_db'])} dB)" for lk, r in result["reference"].items()),
             f"errors on {result['interior_pixels']} interior pixels, penumbra figures on {result['penumbra_pixels']} of them"]
    if result.get("dynamo_fallbacks"):
        lines.append(f"WARNING: {len(result['dynamo_fallbacks'])} kernel(s) hit torch's recompile limit and ran eagerly from: "
                     + "; ".join(f["while"] for f in result["dynamo_fallbacks"]))
    if result["unsupported"]:
        why = sorted({u["reason"] for u in result["unsupported"]})
        lines.append(f"skipped {len(result['unsupported'])} (setting, variant) combinations the renderer does not offer: "
                     + "; ".join(why))
    for f in result["fronts"]:
        lines.append("")
        lines.append(f"{f['estimator']} front, {f['look']}, {f['threads']} thread(s), {f['metric']}:")
        for i in f["points"]:
            p = pts[i]
            lines.append(f"  {p['setting']:<28}{p['variant']:<24}{p['median_ms']:>9.1f} ms  PSNR {p['psnr_db']:6.2f} dB  "
                         f"FLIP {p['mean_flip']:.4f}  penumbra FLIP {_fmt(p['penumbra_flip'])}")
    for r in result["ratios"]:
        lines.append("")
        if r["metric"] == "preview":
            a = "-" if r["analytic_point"] is None else f"{pts[r['analytic_point']]['median_ms']:.1f} ms"
            m = "-" if r["mc_point"] is None else f"{pts[r['mc_point']]['median_ms']:.1f} ms"
            lines.append(f"preview (FLIP <= {r['flip_max']}), {r['look']}, {r['threads']} thread(s): mc {m}, analytic {a}"
                         + (f", ratio {r['ratio']:.1f}x" if r["ratio"] else ""))
            continue
        lines.append(f"time at equal or better {r['metric']}, {r['look']}, {r['threads']} thread(s) (mc ms / analytic ms):")
        for lv in r["levels"]:
            lines.append(f"  at {lv['from']} front's {_fmt(lv['error'], r['metric'])}: mc {_fmt(lv['mc_ms'])} ms, "
                         f"analytic {_fmt(lv['analytic_ms'])} ms, ratio {_fmt(lv['ratio'])}")
    cpu = [r for r in result.get("ratios_cpu_1_thread", []) if r["metric"] != "preview" and r["at_mc_best"]]
    if cpu:
        lines.append("")
        lines.append("the same at mc's most accurate point with CPU times (1 thread; the work, whatever the load):")
        for r in cpu:
            b = r["at_mc_best"]
            lines.append(f"  {r['look']}, {_fmt(b['error'], r['metric'])}: mc {_fmt(b['mc_ms'])} ms, analytic "
                         f"{_fmt(b['analytic_ms'])} ms, ratio {_fmt(b['ratio'])}")
    ss = result["samples_sweep"]
    for n in ss["needed"]:
        lines.append("")
        lines.append(f"stored samples at equal penumbra error, {n['look']} (re-baked at {ss['ss']} SS, seeds {ss['seeds']}; "
                     "seed-mean penumbra FLIP; visibility KiB as loaded):")
        for v, d in n["mean"].items():
            lines.append(f"  {v:<24}" + "  ".join(f"N={k}: {x['penumbra_flip']:.4f} ({x['visibility_loaded'] / 1024:.0f} KiB)"
                                                  for k, x in d.items()))
        for row in n["equal_penumbra_error"]:
            parts = [f"{v}: {'-' if x is None else str(x['samples']) + ' samples, ' + format(x['visibility_loaded'] / 1024, '.0f') + ' KiB'}"
                     for v, x in row.items() if v.startswith(("analytic", "mc ")) and isinstance(x, (dict, type(None)))]
            lines.append(f"  mc with N={row['mc_samples']} (penumbra FLIP {row['mc_penumbra_flip']:.4f}, "
                         f"{row['mc_visibility_loaded'] / 1024:.0f} KiB) is matched by " + "; ".join(parts))
        for v, x in n["plateau"].items():
            lines.append(f"  {v}: within {n['plateau_margin']:.0%} of its penumbra FLIP at N={x['most_samples']} "
                         f"({x['at_most_samples']:.4f}) from N={x['samples']} ({x['visibility_loaded'] / 1024:.0f} KiB)")
    for look, rows in result["regions"].items():
        if not rows:
            continue
        lines.append("")
        lines.append(f"error per region, {look} (PSNR dB / mean FLIP):")
        names = list(rows[0]["regions"])
        lines.append(f"  {'render':<34}" + "".join(f"{n[:24]:>26}" for n in names))
        for row in rows:
            cells = "".join(f"{_fmt(m['psnr_db']):>12} / {_fmt(m['mean_flip']):<11}" for m in row["regions"].values())
            lines.append(f"  {(row['render'] + ': ' + row['variant'])[:34]:<34}{cells}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------
# CLI


def _cmd_bench_estimators(a: argparse.Namespace) -> int:
    from relight.files import check_output

    check_output(a.output, "-o", kind="dir")
    plan = dataclasses.replace(PLANS[a.plan])
    if a.looks:
        plan.looks = tuple(s.strip() for s in a.looks.split(",") if s.strip())
    if a.threads:
        plan.threads = tuple(s.strip() for s in a.threads.split(",") if s.strip())
    if a.repeats:
        plan.repeats = a.repeats
    if a.ref_spp:
        plan.ref_spp = {lk: a.ref_spp for lk in plan.looks}
    for lk in plan.looks:  # refuse an unknown look or thread count before any work
        _look_doc(lk, (), Path(a.output))
    _resolve_threads(plan.threads)
    result = run_estimator_bench(plan, a.output, a.cache, compile={"on": True, "off": False}[a.compile],
                                 progress=not a.quiet)
    print(report(result))
    print(f"wrote {Path(a.output) / 'estimators.json'}, estimators.csv, estimators.txt, estimators_{plan.scene}.png"
          + ("" if not result["samples_sweep"]["rows"] else f", estimators_samples_{plan.scene}.png")
          + "".join(", " + p for p in result["pictures"]))
    return 0


def add_bench_estimators_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench-estimators",
                       help="benchmark: mc vs analytic estimator, time against error vs Mitsuba, both Pareto fronts",
                       description=__doc__.split("\n\n")[0] + " Plans: " + "; ".join(
                           f"{k}: {v.scene}, {len(v.settings)} bake settings" for k, v in PLANS.items()) + ".")
    p.add_argument("--plan", choices=sorted(PLANS), default="tiny", help="what to sweep (default tiny)")
    p.add_argument("--looks", default=None, help="comma-separated looks: base, glossy and/or a demo map kind")
    p.add_argument("--threads", default=None,
                   help="comma-separated thread counts: N, default (the renderer's), all (usable cores); default 1,default")
    p.add_argument("--repeats", type=int, default=0, help="timed renders per point at most (default per plan)")
    p.add_argument("--ref-spp", type=int, default=0, help="reference samples per pixel for every look (default per plan)")
    p.add_argument("--cache", default="out/cache", help="references and bakes, reused across runs (default out/cache)")
    p.add_argument("--compile", choices=("on", "off"), default="on", help="torch.compile the kernels")
    p.add_argument("-o", "--output", default="out/bench-estimators", help="output folder")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(fn=_cmd_bench_estimators)
