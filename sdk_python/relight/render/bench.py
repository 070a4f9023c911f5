"""``relight bench``: speed, memory and accuracy of the renderer, beside the seed thesis' numbers.

What it measures (a benchmark, not a test: nothing here asserts a time):

* **Table 5.1 sweep** ("small scene"): the synthetic room with its ceiling disc light, supersampling
  1x1, 4x4, 8x8, 10x10 (geometry = UV) x 16..512 light samples.
* **Table 5.2** ("big scene"): the room at the big scene's aspect with the disc light (192 samples,
  standing in for the seed's 6 discs x 32) and the window rect light (512 / 1024 samples), and all
  lights (192 + 1024 = 1216), at 8x8.
* **Scaling with pixel count**: the same setting at 3+ image sizes, fitted with t = a + b * pixels
  (and t = beta * pixels^alpha as a check of linearity), so that figures for the seed's full sizes
  (808x1080, 1874x1080) can be extrapolated from smaller bench sizes: the work is proportional to the
  pixel count, so t_full = a + (t_bench - a) * pixels_full / pixels_bench. Extrapolated figures are
  labelled as such.
* **Interactive re-renders**: after a base-colour change (no pair work) and after a one-surface
  shininess change (that surface's pair work only).

For every point: median render time over ``repeats`` full renders after a warm-up (the cache is
cleared before each, so each does all pair work), peak memory (CUDA: max_memory_allocated; CPU: peak
resident set size during the render, and the part above the resident size at its start), bytes
loaded (the bundle parts as a reader holds them, and the renderer's device tensors) and the error
against the converged ground truth.

Ground truth: the same room built with 4096 samples per light and a different seed, its visibility
cast exactly (benchscene: make_room's occluder test), rendered with the same shading model. It is the
converged estimator of the same model, so error against it is the Monte Carlo (sampling) error of N
stored samples. Error against an independent ground truth, Mitsuba's direct-light path tracing of
the baked demo scenes, is ``relight bench-scenes`` (relight_tools.accuracy: it needs Mitsuba, which
this module must not import); ``--scenes DIR/scenes.json`` adds its tables to this report.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from relight.files import atomic_output, write_text
from relight.reader import declared_bytes

from .benchscene import room_scene
from .metrics import mean_flip, psnr, rel_mse
from .renderer import Renderer

__all__ = ["Plan", "plan_for", "run_bench", "time_render", "report", "scenes_report", "delta_report", "environment",
           "write_csv", "add_bench_command", "SEED_TABLE_5_1", "SEED_TABLE_5_2"]

#: Seed thesis, Table 5.1: ms on a GTX 1080 Ti, small scene 808x1080, one disc light; None = "< 16.66"
#: (the application was capped at 60 fps).
SEED_TABLE_5_1: dict[int, dict[int, float | None]] = {
    16: {1: None, 4: None, 8: 30.7, 10: 37.1},
    32: {1: None, 4: None, 8: 41.5, 10: 66.5},
    64: {1: None, 4: 20.5, 8: 80.0, 10: 126.6},
    128: {1: None, 4: 40.0, 8: 155.5, 10: 246.9},
    256: {1: None, 4: 78.2, 8: 308.1, 10: 488.0},
    512: {1: None, 4: 156.3, 8: 618.0, 10: 989.5},
}
#: Seed thesis, Table 5.2: ms on a GTX 1080 Ti, big scene 1874x1080, 8x8.
SEED_TABLE_5_2 = {"disc 192": 548.0, "window 512": 2412.0, "window 1024": 3820.0, "all 1216": 4237.0}
SMALL_FULL = (808, 1080)
BIG_FULL = (1874, 1080)
GT_SEED = 1000  #: ground-truth samples are drawn with a different seed from the measured bundles


@dataclass
class Plan:
    """What a bench run does. Sizes are (W, H) pixels."""

    name: str
    device: str
    compile: bool
    repeats: int
    gt_samples: int
    page_size: int
    small_size: tuple[int, int]
    ss_levels: list[int]
    sample_counts: list[int]
    big_size: tuple[int, int]
    big_ss: int
    big_cases: list[tuple[str, int, int]]  # (label, disc samples, window samples)
    scaling: list[tuple[str, int, int, list[tuple[int, int]]]]  # (label, ss, samples, sizes)
    errors: bool = True
    #: SS levels of Table 5.1 whose times are measured at the seed's full size (808x1080) instead of
    #: extrapolated; their errors are still measured at ``small_size`` like the other rows.
    full_time_ss: list[int] = field(default_factory=list)
    #: (ssGeometry, ssUV) layouts timed with the geometry work shared and per shading subsample
    #: (Renderer share_geometry True / False) at ``small_size`` with 64 samples: the ratio of one run.
    sharing: list[tuple[int, int]] = field(default_factory=lambda: [(2, 4), (2, 8), (1, 4)])


def _scaled(full: tuple[int, int], div: int) -> tuple[int, int]:
    return (max(1, round(full[0] / div)), max(1, round(full[1] / div)))


def plan_for(quick: bool, device: str, compile: bool = True, errors: bool = True, scale: int | None = None) -> Plan:
    """CPU: bench sizes reduced per axis (small scene / 8, big / 16; quick: more) and the scaling
    series for extrapolation; CUDA: the seed's full sizes, or both scenes divided per axis by
    ``scale`` (the full-size ground truths need ~1e11 shadow-ray tests and ~10 GB of pools)."""
    cases = [("disc 192", 192, 0), ("window 512", 0, 512), ("window 1024", 0, 1024), ("all 1216", 192, 1024)]
    if device.startswith("cuda") and not quick:
        k = scale or 1
        return Plan("cuda-full" if k == 1 else f"cuda-div{k}", device, compile, 5, 4096, 64,
                    _scaled(SMALL_FULL, k), [1, 4, 8, 10], [16, 32, 64, 128, 256, 512], _scaled(BIG_FULL, k), 8, cases,
                    [("1x1 / 64 samples", 1, 64, [_scaled(SMALL_FULL, k * d) for d in (4, 2, 1)]),
                     ("8x8 / 128 samples", 8, 128, [_scaled(SMALL_FULL, k * d) for d in (4, 2, 1)])], errors)
    if scale is not None and not quick:
        return Plan(f"cpu-div{scale}", device, compile, 5, 4096, 64, _scaled(SMALL_FULL, scale), [1, 4, 8, 10],
                    [16, 32, 64, 128, 256, 512], _scaled(BIG_FULL, 2 * scale), 8, cases,
                    [("1x1 / 64 samples", 1, 64, [_scaled(SMALL_FULL, d) for d in (8, 4, 2, 1)]),
                     ("8x8 / 128 samples", 8, 128, [_scaled(SMALL_FULL, scale * d) for d in (4, 2, 1)])], errors, [1])
    if quick:
        return Plan(f"{device}-quick", device, compile, 3, 1024, 32, _scaled(SMALL_FULL, 20), [1, 4], [16, 64],
                    _scaled(BIG_FULL, 32), 4, [("disc 32", 32, 0), ("all 32+64", 32, 64)],
                    [("1x1 / 64 samples", 1, 64, [_scaled(SMALL_FULL, d) for d in (8, 4, 2)])], errors)
    return Plan("cpu-full", device, compile, 5, 4096, 64, _scaled(SMALL_FULL, 8), [1, 4, 8, 10],
                [16, 32, 64, 128, 256, 512], _scaled(BIG_FULL, 16), 8, cases,
                [("1x1 / 64 samples", 1, 64, [_scaled(SMALL_FULL, d) for d in (8, 4, 2, 1)]),
                 ("8x8 / 128 samples", 8, 128, [_scaled(SMALL_FULL, d) for d in (32, 16, 8)])], errors, [1])


@dataclass
class Point:
    """One measured configuration (times in ms, memory in bytes)."""

    series: str
    label: str
    width: int
    height: int
    ss: int
    samples: list[int]
    pairs: int
    vis_pairs: int
    median_ms: float
    min_ms: float
    times_ms: list[float]
    load_s: float
    peak_bytes: int | None
    work_bytes: int | None
    device_bytes: int
    bundle_bytes: int
    compiled: bool
    psnr_db: float | None = None
    rel_mse: float | None = None
    mean_flip: float | None = None
    seed_ms: float | None = None
    seed_note: str = ""
    full_size: tuple[int, int] | None = None
    full_ms_extrapolated: float | None = None
    extra: dict = field(default_factory=dict)


def time_render(r: Renderer, repeats: int, look=None, mode: str = "direct") -> tuple[np.ndarray, list[float]]:
    """Render ``look`` once to warm up (the first use compiles the kernel and caches allocator
    blocks), then ``repeats`` times from scratch (cache cleared: all pair work each time). Returns
    the last image and the times in ms (RenderStats.seconds: device-synchronised on CUDA)."""
    img = r.render(look, mode)
    times = []
    for _ in range(repeats):
        r.clear_cache()
        img = r.render(look, mode)
        times.append(r.stats.seconds * 1e3)
    return img, times


def _measure(series: str, label: str, data, plan: Plan, gt: np.ndarray | None,
             gt_top: np.ndarray | None = None, share: bool | None = None) -> Point:
    """Time one configuration; errors against ``gt`` (converged at the same SS: the Monte Carlo
    error) and ``gt_top`` (converged at the highest SS of the sweep: sampling plus aliasing)."""
    r = Renderer(data, plan.device, compile=plan.compile, share_geometry=share)
    img, times = time_render(r, plan.repeats)
    st = r.stats
    man = r.manifest
    p = Point(series=series, label=label, width=man.width, height=man.height, ss=max(man.ss_geometry, man.ss_uv),
              samples=[l.num_samples for l in man.lights], pairs=st.pairs, vis_pairs=st.vis_pairs,
              median_ms=statistics.median(times), min_ms=min(times), times_ms=times, load_s=r.load_seconds,
              peak_bytes=st.peak_bytes, work_bytes=st.work_bytes, device_bytes=r.loaded_bytes,
              bundle_bytes=int(sum(declared_bytes(man).values())), compiled=st.compiled)
    if gt is not None:
        p.psnr_db = psnr(gt, img)
        p.rel_mse = rel_mse(gt, img)
        p.mean_flip = mean_flip(gt, img)
    if gt_top is not None:
        p.extra["psnr_db_vs_top_ss"] = psnr(gt_top, img)
        p.extra["mean_flip_vs_top_ss"] = mean_flip(gt_top, img)
    return p


def _ground_truth(plan: Plan, size: tuple[int, int], ss: int, disc: bool, window: bool,
                  cache: dict) -> np.ndarray | None:
    """Converged direct image of the room with the given lights. Direct light adds over lights
    (§11 sums over l), so the image of both lights is the sum of the one-light images; each
    one-light image is computed once per (size, ss)."""
    if not plan.errors:
        return None
    parts = []
    for which, on in (("disc", disc), ("window", window)):
        if not on:
            continue
        key = (size, ss, which)
        if key not in cache:
            n = plan.gt_samples
            data = room_scene(size[0], size[1], ss, n if which == "disc" else 0, n if which == "window" else 0,
                              seed=GT_SEED, page_size=plan.page_size, device=plan.device)
            cache[key] = Renderer(data, plan.device, compile=plan.compile).render()
            del data
        parts.append(cache[key])
    return parts[0] if len(parts) == 1 else parts[0] + parts[1]


def _fit(points: list[Point]) -> dict:
    px = np.array([p.width * p.height for p in points], np.float64)
    t = np.array([p.median_ms for p in points], np.float64)
    b, a = np.polyfit(px, t, 1)
    alpha, lbeta = np.polyfit(np.log(px), np.log(t), 1)
    return {"linear_a_ms": float(a), "linear_b_ms_per_pixel": float(b), "power_alpha": float(alpha),
            "power_beta_ms": float(math.exp(lbeta)), "pixels": px.tolist(), "ms": t.tolist()}


def _extrapolate(p: Point, full: tuple[int, int], fit: dict) -> None:
    """t(full) = a + (t(bench) - a) * pixels_full / pixels_bench: the work (subsamples x samples) is
    proportional to the pixel count, ``a`` is the per-render fixed cost of the linear scaling fit.
    Where the fit gives no usable fixed cost (a < 0, or a point no slower than a) the time is scaled
    proportionally (a = 0), which over-estimates."""
    a = fit["linear_a_ms"]
    if not 0.0 <= a < p.median_ms:
        a = 0.0
    p.full_size = full
    p.full_ms_extrapolated = a + (p.median_ms - a) * (full[0] * full[1]) / (p.width * p.height)


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            names = [l.split(":", 1)[1].strip() for l in f if l.startswith("model name")]
        return f"{names[0]} x {len(names)}" if names else platform.processor()
    except OSError:
        return platform.processor()


def environment(device: str) -> dict:
    """Where a benchmark ran: CPU model and count, torch version and threads, Python, the device
    (and the GPU's name on CUDA)."""
    from relight.threads import choose_threads, openmp_wait_policy

    # the renderers' own count (relight.threads: RELIGHT_NUM_THREADS or the usable cores), fixed for the run
    env = {"cpu": _cpu_model(), "torch": torch.__version__, "threads": choose_threads(),
           "wait_policy": openmp_wait_policy(),
           "python": platform.python_version(), "device": device}
    if device.startswith("cuda"):
        env["gpu"] = torch.cuda.get_device_name(torch.device(device))
    return env


def run_bench(plan: Plan, out_dir: str | os.PathLike, progress: bool = True) -> dict:
    """Run ``plan``; write bench.json, bench.csv and bench.png into ``out_dir``; return the results."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    points: list[Point] = []
    fits: dict[str, dict] = {}
    n_steps = (len(plan.ss_levels) * len(plan.sample_counts) + len(plan.big_cases)
               + sum(len(s[3]) for s in plan.scaling) + 2 * len(plan.sharing) + 1)
    bar = tqdm(total=n_steps, desc=f"relight bench ({plan.name})", unit="point", disable=not progress)

    # scaling series first: its fits extrapolate the tables
    for label, ss, n, sizes in plan.scaling:
        series = []
        for size in sizes:
            bar.set_postfix_str(f"scaling {label} {size[0]}x{size[1]}")
            data = room_scene(size[0], size[1], ss, n, 0, seed=0, page_size=plan.page_size, device=plan.device)
            series.append(_measure(f"scaling {label}", f"{size[0]}x{size[1]}", data, plan, None))
            del data
            bar.update()
        points += series
        fits[label] = _fit(series)

    def fit_for(ss: int) -> dict:
        """The scaling fit of the nearest setting (1x1 for ss 1, else 8x8)."""
        want = "1x1" if ss == 1 else "8x8"
        for k, v in fits.items():
            if k.startswith(want):
                return v
        return next(iter(fits.values()))

    # Table 5.1
    gt_cache: dict = {}
    top = max(plan.ss_levels)
    gt_top = _ground_truth(plan, plan.small_size, top, True, False, gt_cache)
    for ss in plan.ss_levels:
        gt = _ground_truth(plan, plan.small_size, ss, True, False, gt_cache)
        for n in plan.sample_counts:
            bar.set_postfix_str(f"table 5.1 ss {ss} samples {n}")
            data = room_scene(plan.small_size[0], plan.small_size[1], ss, n, 0, seed=0, page_size=plan.page_size,
                              device=plan.device)
            if ss in plan.full_time_ss and plan.small_size != SMALL_FULL:
                img = Renderer(data, plan.device, compile=plan.compile).render()
                del data
                data = room_scene(SMALL_FULL[0], SMALL_FULL[1], ss, n, 0, seed=0, page_size=plan.page_size,
                                  device=plan.device)
                p = _measure("table 5.1", f"{ss}x{ss} / {n}", data, plan, None)
                p.extra["error_size"] = list(plan.small_size)
                if gt is not None:
                    p.psnr_db, p.rel_mse, p.mean_flip = psnr(gt, img), rel_mse(gt, img), mean_flip(gt, img)
                if gt_top is not None:
                    p.extra["psnr_db_vs_top_ss"] = psnr(gt_top, img)
                    p.extra["mean_flip_vs_top_ss"] = mean_flip(gt_top, img)
            else:
                p = _measure("table 5.1", f"{ss}x{ss} / {n}", data, plan, gt, gt_top)
            seed = SEED_TABLE_5_1.get(n, {}).get(ss, "absent") if n in SEED_TABLE_5_1 else "absent"
            if seed is None:
                p.seed_note = "< 16.66"
            elif seed != "absent":
                p.seed_ms = float(seed)
            if (p.width, p.height) != SMALL_FULL:
                _extrapolate(p, SMALL_FULL, fit_for(ss))
            points.append(p)
            del data
            bar.update()

    # Table 5.2
    for label, disc, window in plan.big_cases:
        bar.set_postfix_str(f"table 5.2 {label}")
        gt = _ground_truth(plan, plan.big_size, plan.big_ss, disc > 0, window > 0, gt_cache)
        data = room_scene(plan.big_size[0], plan.big_size[1], plan.big_ss, disc, window, seed=0,
                          page_size=plan.page_size, device=plan.device)
        p = _measure("table 5.2", label, data, plan, gt)
        p.seed_ms = SEED_TABLE_5_2.get(label)
        if (p.width, p.height) != BIG_FULL:
            _extrapolate(p, BIG_FULL, fit_for(plan.big_ss))
        points.append(p)
        del data
        bar.update()

    # interactive re-renders on the preview setting (1x1, 64 samples) at the largest scaling size
    label, ss, n, sizes = plan.scaling[0]
    size = sizes[-1]
    bar.set_postfix_str("interactive re-renders")
    data = room_scene(size[0], size[1], ss, n, 0, seed=0, page_size=plan.page_size, device=plan.device)
    r = Renderer(data, plan.device, compile=plan.compile)
    r.render()
    inter = {"size": list(size), "ss": ss, "samples": n}
    for what, look in (("base colour change (no pair work)", {"surfaces": {"Floor": {"baseColor": [0.2, 0.3, 0.8]}}}),
                       ("light multiplier change (no pair work)", {"lights": {"CeilingLight": {"intensityMultiplier": 2}}}),
                       ("one-surface shininess change", {"surfaces": {"BackWall": {"shininess": 50}}})):
        ts = []
        for i in range(plan.repeats):
            doc = json.loads(json.dumps({"relightLook": "1.0", **look}))
            if "shininess" in json.dumps(look):  # a new value each time so that it is not cached
                doc["surfaces"]["BackWall"]["shininess"] = 50 + i
            r.render(doc)
            ts.append(r.stats.seconds * 1e3)
        inter[what] = {"median_ms": statistics.median(ts), "recomputed": r.stats.recomputed}
    del data, r
    bar.update()

    # shared geometry work (ssUV > ssGeometry): the same bundle both ways, ratio from this run
    sharing = []
    for sg, su in plan.sharing:
        data = room_scene(plan.small_size[0], plan.small_size[1], sg, 64, 0, seed=0, page_size=plan.page_size,
                          device=plan.device, ss_uv=su)
        pair = {}
        for share in (False, True):
            bar.set_postfix_str(f"sharing {sg}/{su} {'shared' if share else 'per subsample'}")
            p = _measure("sharing", f"{sg}x{sg}/{su}x{su} {'shared' if share else 'per subsample'}", data, plan, None,
                         share=share)
            points.append(p)
            pair[share] = p
            bar.update()
        sharing.append({"ss_geometry": sg, "ss_uv": su, "per_subsample_ms": pair[False].median_ms,
                        "shared_ms": pair[True].median_ms, "speedup": pair[False].median_ms / pair[True].median_ms})
        del data
    bar.close()

    result = {"plan": asdict(plan), "environment": environment(plan.device), "fits": fits, "interactive": inter,
              "sharing": sharing,
              "points": [asdict(p) for p in points], "seconds": time.perf_counter() - t_start,
              "ground_truth": (f"make_room scene with {plan.gt_samples} samples per light, seed {GT_SEED}, exact "
                               "visibility, same shading model: the converged estimator of the same model "
                               "(Monte Carlo error only); for error against Mitsuba on the baked demo scenes see "
                               "relight bench-scenes (--scenes)")}
    write_text(out / "bench.json", json.dumps(result, indent=2, default=float))
    write_csv(out / "bench.csv", points, _CSV_FIELDS)
    _plot(out / "bench.png", points, plan)
    return result


_CSV_FIELDS = ["series", "label", "width", "height", "ss", "samples", "pairs", "median_ms", "min_ms", "load_s",
               "peak_bytes", "work_bytes", "device_bytes", "bundle_bytes", "psnr_db", "rel_mse", "mean_flip",
               "seed_ms", "seed_note", "full_size", "full_ms_extrapolated", "compiled"]


def write_csv(path: Path, points: list, fields: list[str]) -> None:
    """One row per dataclass point, the columns ``fields``: lists (samples per light) written as
    ``a+b``, tuples (sizes) as ``WxH``, None as empty."""
    def cell(v):
        if isinstance(v, list):
            return "+".join(map(str, v))
        if isinstance(v, tuple):
            return "x".join(map(str, v))
        return "" if v is None else v

    f = io.StringIO(newline="")
    w = csv.DictWriter(f, fieldnames=fields)
    w.writeheader()
    for p in points:
        d = asdict(p)
        w.writerow({k: cell(d[k]) for k in fields})
    write_text(path, f.getvalue())


def _plot(path: Path, points: list[Point], plan: Plan) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(18, 4.8))
    small = [p for p in points if p.series == "table 5.1" and p.psnr_db is not None]
    top = max(plan.ss_levels)

    def val(p: Point, key: str) -> float | None:
        return p.extra.get(key) if key.endswith("_top_ss") else getattr(p, key)

    for ax, key, name in ((axes[0], "psnr_db", "PSNR vs converged, same SS (dB): sampling error"),
                          (axes[1], "mean_flip", "mean HDR-FLIP vs converged, same SS: sampling error"),
                          (axes[2], "psnr_db_vs_top_ss", f"PSNR vs converged {top}x{top} SS (dB): sampling + aliasing")):
        for ss in plan.ss_levels:
            ps = [p for p in small if p.ss == ss and val(p, key) is not None]
            if not ps:
                continue
            ax.plot([p.median_ms for p in ps], [val(p, key) for p in ps], "o-", label=f"{ss}x{ss} SS")
            for p in ps:
                ax.annotate(str(p.samples[0]), (p.median_ms, val(p, key)), fontsize=7,
                            textcoords="offset points", xytext=(3, 3))
        big = [p for p in points if p.series == "table 5.2" and val(p, key) is not None]
        if big:
            ax.plot([p.median_ms for p in big], [val(p, key) for p in big], "s", color="k",
                    label=f"big scene {plan.big_ss}x{plan.big_ss}")
            for p in big:
                ax.annotate(p.label, (p.median_ms, val(p, key)), fontsize=7, textcoords="offset points", xytext=(3, -9))
        ax.set_xscale("log")
        ax.set_xlabel(f"median render time (ms, {plan.device}, at the measured size)")
        ax.set_title(name, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    w, h = plan.small_size
    sizes = "1x1 timed at 808x1080, " if plan.full_time_ss else ""
    fig.suptitle(f"relight bench {plan.name}: speed / accuracy (small scene {w}x{h}, {sizes}numbers = light samples)")
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _fmt(v: float | None, spec: str = ".1f") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def report(result: dict) -> str:
    """The tables as text: ours (measured at bench size, extrapolated to full size) beside the seed's."""
    env = result["environment"]
    lines = [f"relight bench {result['plan']['name']} on {env.get('gpu', env['cpu'])} (torch {env['torch']}, "
             f"{env['threads']} threads), {result['seconds']:.0f} s"]
    lines.append("ground truth: " + result["ground_truth"])
    lines.append("PSNR/FLIP/relMSE: against the converged image at the same SS (the sampling error of N stored "
                 "samples; one sample seed per point, so neighbouring N can swap); 'PSNR top': against the converged "
                 "image at the sweep's highest SS (sampling + aliasing). 'peak MB': peak resident memory of the whole "
                 "process during the render (CPU) or torch.cuda.max_memory_allocated; 'dev MB': the renderer's device "
                 "tensors; 'bundle MB': the bundle's parts as a reader holds them.")
    for label, fit in result["fits"].items():
        lines.append(f"scaling {label}: t = {fit['linear_a_ms']:.2f} ms + {fit['linear_b_ms_per_pixel'] * 1e3:.4f} ms"
                     f" per 1000 px; power law exponent alpha = {fit['power_alpha']:.3f} "
                     f"(sizes {', '.join(str(int(p)) for p in fit['pixels'])} px: "
                     f"{', '.join(f'{t:.1f}' for t in fit['ms'])} ms)")
    pts = result["points"]
    scal = [p for p in pts if p["series"].startswith("scaling")]
    if scal:
        lines.append("")
        lines.append(f"{'series':<28}{'size':>11}{'ms (median)':>13}{'peak MB':>9}{'work MB':>9}{'pairs M':>9}")
        for p in scal:
            lines.append(f"{p['series']:<28}{p['label']:>11}{p['median_ms']:>13.1f}"
                         f"{_fmt(None if p['peak_bytes'] is None else p['peak_bytes'] / 2**20, '.0f'):>9}"
                         f"{_fmt(None if p['work_bytes'] is None else p['work_bytes'] / 2**20, '.0f'):>9}"
                         f"{p['pairs'] / 1e6:>9.1f}")
    for table, title in (("table 5.1", "Table 5.1 (small scene)"), ("table 5.2", "Table 5.2 (big scene)")):
        rows = [p for p in pts if p["series"] == table]
        if not rows:
            continue
        lines.append("")
        full = SMALL_FULL if table == "table 5.1" else BIG_FULL
        lines.append(f"{title}: 'ms' measured at 'size'; 'full* ms' = extrapolated to {full[0]}x{full[1]} with the "
                     "scaling fit (t = a + (t_size - a) * pixels_full / pixels_size; a = 0 where t_size <= a), "
                     "'-' where measured at full size")
        lines.append(f"{'setting':<15}{'size':>10}{'ms':>9}{'full* ms':>10}{'seed ms':>10}{'PSNR dB':>9}{'FLIP':>8}"
                     f"{'relMSE':>10}{'PSNR top':>9}{'peak MB':>9}{'dev MB':>8}{'bundle MB':>10}")
        for p in rows:
            seed = p["seed_note"] or _fmt(p["seed_ms"])
            size = f"{p['width']}x{p['height']}"
            lines.append(f"{p['label']:<15}{size:>10}{p['median_ms']:>9.1f}{_fmt(p['full_ms_extrapolated']):>10}{seed:>10}"
                         f"{_fmt(p['psnr_db'], '.2f'):>9}{_fmt(p['mean_flip'], '.4f'):>8}{_fmt(p['rel_mse'], '.2e'):>10}"
                         f"{_fmt(p['extra'].get('psnr_db_vs_top_ss'), '.2f'):>9}"
                         f"{_fmt(None if p['peak_bytes'] is None else p['peak_bytes'] / 2**20, '.0f'):>9}"
                         f"{p['device_bytes'] / 2**20:>8.1f}{p['bundle_bytes'] / 2**20:>10.1f}")
    if result.get("sharing"):
        lines.append("")
        lines.append("shared geometry work (ssUV > ssGeometry; 64 samples, at the small bench size): "
                     "per shading subsample vs shared, same bundle, this run")
        for s in result["sharing"]:
            lines.append(f"  {s['ss_geometry']}x{s['ss_geometry']}/{s['ss_uv']}x{s['ss_uv']}: "
                         f"{s['per_subsample_ms']:.1f} ms -> {s['shared_ms']:.1f} ms ({s['speedup']:.2f}x)")
    inter = result["interactive"]
    lines.append("")
    lines.append(f"interactive re-renders ({inter['size'][0]}x{inter['size'][1]}, {inter['ss']}x{inter['ss']}, "
                 f"{inter['samples']} samples):")
    for k, v in inter.items():
        if isinstance(v, dict):
            lines.append(f"  {k}: {v['median_ms']:.1f} ms (recomputed: {', '.join(v['recomputed']) or 'nothing'})")
    return "\n".join(lines)


def scenes_report(result: dict) -> str:
    """The result of ``relight bench-scenes`` (relight_tools.accuracy: the renderer against Mitsuba
    ground truth on baked demo scenes) as text, one table per (scene, Look)."""
    env = result["environment"]
    lines = [f"relight bench-scenes on {env.get('gpu', env['cpu'])} (torch {env['torch']}, {env['threads']} threads), "
             f"{result['seconds']:.0f} s; ground truth: {result['reference']['integrator']}, "
             "spp per scene " + ", ".join(f"{k} {v}" for k, v in result["reference"]["spp"].items())
             + "; errors on interior pixels (all subsamples of the pixel and its neighbours on one re-shadable "
             "surface); 'PSNR corr': with the reference's own noise taken out ('-': not resolved)"]
    pts = result["points"]
    for g in sorted({(p["scene"], p["look"]) for p in pts}):
        rows = [p for p in pts if (p["scene"], p["look"]) == g]
        lines.append("")
        lines.append(f"{g[0]} ({rows[0]['width']}x{rows[0]['height']}), look '{g[1]}': reference noise "
                     f"{_fmt(rows[0]['reference_noise_psnr_db'], '.1f')} dB, interior {rows[0]['interior_fraction']:.0%} "
                     "of the pixels")
        lines.append(f"{'setting (geometry/UV SS, samples)':<38}{'ms':>9}{'pairs M':>9}{'PSNR dB':>9}{'PSNR corr':>10}{'FLIP':>8}"
                     f"{'relMSE':>10}{'bundle MB':>10}")
        for p in rows:
            lines.append(f"{p['setting']:<38}{p['median_ms']:>9.1f}{p['pairs'] / 1e6:>9.1f}{_fmt(p['psnr_db'], '.2f'):>9}"
                         f"{_fmt(p['psnr_corrected_db'], '.2f'):>10}{p['mean_flip']:>8.4f}{p['rel_mse']:>10.2e}{p['bundle_bytes'] / 2**20:>10.2f}")
    if result.get("delta"):
        lines += ["", delta_report(result["delta"])]
    return "\n".join(lines)


def delta_report(result: dict) -> str:
    """The delta bench's result as text: one row per (scene, Look, variant)."""
    env = result["environment"]
    lines = [f"delta mode against Mitsuba full path tracing ({result['reference']['spp']} spp, "
             f"{result['reference']['integrator']}) on {env.get('gpu', env['cpu'])}, {result['seconds']:.0f} s; "
             "bias = sum(img - ref) / sum(ref) on interior pixels",
             f"{'scene':<22}{'look':<10}{'variant':<16}{'bias':>8}{'changed':>9}{'FLIP':>8}{'PSNR dB':>9}"
             f"{'ref FLIP':>9}{'terms':>6}{'ind B/px':>9}{'rest B/px':>10}"]
    for p in result["points"]:
        lines.append(f"{p['scene']:<22}{p['look']:<10}{p['variant']:<16}{p['bias']:>+8.1%}{p['bias_changed']:>+9.1%}"
                     f"{p['mean_flip']:>8.3f}{p['psnr_db']:>9.2f}{p['reference_noise_flip']:>9.3f}"
                     f"{p['indirect_terms']:>6}{p['indirect_bytes_per_pixel']:>9.1f}{p['other_bytes_per_pixel']:>10.1f}")
    return "\n".join(lines)


def cmd_bench(a: argparse.Namespace) -> int:
    from relight.files import check_output

    from .renderer import _resolve_device

    check_output(a.output, "-o", kind="dir")
    _resolve_device(a.device)
    compile_ = {"on": True, "off": False}[a.compile]
    plan = plan_for(a.quick, a.device, compile=compile_, errors=not a.no_error, scale=a.scale)
    if a.repeats:
        plan.repeats = a.repeats
    scenes = None
    if a.scenes:
        try:
            scenes = json.loads(Path(a.scenes).read_text())
            scenes_report(scenes)
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{a.scenes}: not a result of relight bench-scenes ({type(e).__name__}: {e}); "
                             "run `relight bench-scenes -o DIR` and pass DIR/scenes.json") from None
    result = run_bench(plan, a.output, progress=not a.quiet)
    text = report(result)
    if scenes is not None:
        result["scenes"] = scenes
        write_text(Path(a.output) / "bench.json", json.dumps(result, indent=2, default=float))
        text += "\n\nAccuracy against Mitsuba on the baked demo scenes (from " + a.scenes + "):\n" + scenes_report(scenes)
    write_text(Path(a.output, "bench.txt"), text + "\n")
    print(text)
    print(f"wrote {Path(a.output) / 'bench.json'}, bench.csv, bench.png, bench.txt")
    return 0


def add_bench_command(sub: argparse._SubParsersAction) -> None:
    from relight.cli import device_arg

    p = sub.add_parser("bench", help="benchmark: the seed's Table 5.1/5.2 sweeps, scaling fits, error vs converged",
                       description=__doc__.split("\n\n")[0] + " CPU: bench sizes are reduced (reported as such) and "
                       "full-size figures are extrapolated with a fit over several sizes; CUDA: full size.")
    p.add_argument("--quick", action="store_true", help="a 1-2 minute smoke run (tiny sizes, fewer points)")
    p.add_argument("--device", default="cpu", type=device_arg, help="cpu, cuda or cuda:N (default cpu)")
    p.add_argument("-o", "--output", default="out/bench", help="output folder (default out/bench)")
    p.add_argument("--compile", choices=("on", "off"), default="on", help="torch.compile the kernel (default on)")
    p.add_argument("--repeats", type=int, default=0, help="timed renders per point (default 5; quick 3)")
    p.add_argument("--no-error", action="store_true", help="skip the ground truth and error metrics")
    p.add_argument("--scale", type=int, default=None, metavar="DIV",
                   help="divide the seed's image sizes by DIV per axis (default: CPU 8 for the small scene and "
                        "16 for the big one, CUDA 1 = full size)")
    p.add_argument("--scenes", default=None, metavar="SCENES_JSON",
                   help="add the result of `relight bench-scenes` (error against Mitsuba ground truth on the baked "
                        "demo scenes) to the report and bench.json")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(fn=cmd_bench)
