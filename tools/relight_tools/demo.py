"""``relight demo``: the main job end to end on the built-in demo scene.

Bake the tiny bathroom with Mitsuba (G-buffers, light samples, visibility pages, a path-traced
beauty), validate and pack it, generate tile normal maps, re-shade several configurator looks in
delta mode with the torch renderer (and the ONNX runtime as a cross-check), and write PNGs and an
HTML page side by side.
"""

from __future__ import annotations

import html
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from relight.files import write_text

__all__ = ["run_demo", "demo_look", "DEMO_LOOKS", "SCENES", "WALLS"]

ROOT = Path(__file__).resolve().parents[1]
SCENES = {"tiny": "bathroom-small-tiny", "small": "bathroom-small"}
WALLS = ("BackWall", "LeftWall", "RightWall")
#: The configurator choices shown: (title, map kind or None, per-surface overrides).
DEMO_LOOKS: list[tuple[str, str | None, dict]] = [
    ("hexagon tiles, glossy", "hexagon", {"baseColor": [0.80, 0.82, 0.84], "shininess": 400.0}),
    ("subway tiles, blue", "subway", {"baseColor": [0.25, 0.40, 0.62], "reflectivity": 0.7}),
    ("pyramid relief, matte", "pyramid", {"baseColor": [0.75, 0.72, 0.66], "reflectivity": 0.15, "shininess": 30.0}),
    ("wood panels", "wood", {"baseColor": [0.55, 0.38, 0.24], "reflectivity": 0.3, "shininess": 60.0}),
]


def demo_look(kind: str | None, overrides: dict, maps_dir: Path, scale: float) -> dict:
    """The Look of one configurator choice: ``overrides`` (and the map ``kind``, tiled ``scale`` times
    per UV unit) on the three walls."""
    surf = dict(overrides)
    if kind is not None:
        surf["normalMap"] = str(maps_dir / f"{kind}_normal.png")
        surf["heightMap"] = None
        surf["uvTransform"] = {"scale": [scale, scale]}
    return {"relightLook": "1.0", "surfaces": {w: surf for w in WALLS}}


def run_demo(out: Path, size: str = "tiny", beauty_spp: int = 1024) -> Path:
    """Run the demo into ``out``; returns the HTML page. Raises on any failure."""
    from relight.imageio import to_srgb8, write_png
    from relight.info import bundle_info, format_info
    from relight.onnx.runtime import OnnxRenderer
    from relight.package import pack
    from relight.render import Renderer
    from relight.validate import validate

    from .bake import BakeOptions, bake
    from .mapgen import write_maps

    out.mkdir(parents=True, exist_ok=True)
    scene = ROOT / "scenes" / f"{SCENES[size]}.xml"
    bundle = out / SCENES[size]
    timings: dict[str, float] = {}
    t = time.perf_counter()
    res = bake(scene, ["Floor", *WALLS], bundle, BakeOptions(beauty_spp=beauty_spp), overwrite=True)
    timings["bake (Mitsuba)"] = time.perf_counter() - t
    rep = validate(bundle)
    write_text(out / "validation.txt", rep.to_text() + "\n")
    if not rep.ok:
        raise RuntimeError("the demo bundle does not validate:\n" + rep.to_text())
    usdz = pack(bundle, out / f"{SCENES[size]}.usdz")
    t = time.perf_counter()
    maps_dir = out / "maps"
    write_maps(maps_dir, sorted({k for _, k, _ in DEMO_LOOKS if k}), size=256, formats=("png",))
    timings["normal maps"] = time.perf_counter() - t

    t = time.perf_counter()
    r = Renderer(bundle, device="cpu")
    timings["renderer load"] = time.perf_counter() - t
    onnx = OnnxRenderer(bundle)
    beauty = r.bundle.beauty()
    exposure = 0.0
    figures = [("beauty.png", "path-traced beauty (the base look)", None)]
    write_png(out / "beauty.png", to_srgb8(beauty, exposure))
    rows = []
    for i, (title, kind, over) in enumerate(tqdm(DEMO_LOOKS, desc="looks", unit="look")):
        look = demo_look(kind, over, maps_dir.resolve(), scale=2.0)
        write_text(out / f"look{i}.json", json.dumps(look, indent=2) + "\n")
        t0 = time.perf_counter()
        img = r.render(look, "delta")
        ms = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        img_onnx = onnx.render(look, "delta")
        ms_onnx = (time.perf_counter() - t0) * 1e3
        diff = float(np.abs(img - img_onnx).max())
        name = f"look{i}.png"
        write_png(out / name, to_srgb8(img, exposure))
        write_png(out / f"look{i}_direct.png", to_srgb8(r.render(look, "direct"), exposure))
        figures.append((name, f"{title}: torch {ms:.0f} ms, onnx {ms_onnx:.0f} ms, max |torch - onnx| {diff:.1e}", kind))
        rows.append({"look": title, "map": kind, "torch_ms": ms, "onnx_ms": ms_onnx, "max_abs_torch_minus_onnx": diff})
    info = bundle_info(r.bundle)
    write_text(out / "demo.json", json.dumps({"bundle": str(bundle), "timings_s": timings, "looks": rows,
                                              "bake": res.timings}, indent=2) + "\n")
    page = out / "index.html"
    write_text(page, _html(SCENES[size], figures, format_info(info), rep.to_text(), timings, str(usdz.name)))
    print(format_info(info))
    for row in rows:
        print(f"  {row['look']:<26} torch {row['torch_ms']:7.0f} ms   onnx {row['onnx_ms']:7.0f} ms   "
              f"max|diff| {row['max_abs_torch_minus_onnx']:.1e}")
    print(f"wrote {bundle}, {usdz} and {page}")
    return page


def _html(name: str, figures: list[tuple[str, str, str | None]], info: str, rep: str, timings: dict, usdz: str) -> str:
    figs = "\n".join(
        f'<figure><img src="{f}" alt="{html.escape(c)}">'
        + (f'<img src="{f[:-4]}_direct.png" alt="direct light only">' if k else "")
        + f"<figcaption>{html.escape(c)}"
        + (f'<br>left: delta mode; right: direct mode (direct light on re-shadable surfaces only)'
           f'<br><img class="map" src="maps/{k}_normal.png" alt="{k} normal map">' if k else "")
        + "</figcaption></figure>" for f, c, k in figures)
    t = "".join(f"<tr><td>{html.escape(k)}</td><td>{v:.2f} s</td></tr>" for k, v in timings.items())
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>relight demo: {name}</title>
<style>body{{font-family:sans-serif;margin:2em}} figure{{display:inline-block;margin:0 1em 1em 0;vertical-align:top}}
figure img{{height:405px;image-rendering:pixelated}} img.map{{height:64px;margin-top:4px}}
figcaption{{max-width:640px;font-size:90%}} pre{{background:#f4f4f4;padding:1em;overflow:auto}}</style></head><body>
<h1>relight demo: {name}</h1>
<p>Baked once with Mitsuba 3 (bundle also packed as <code>{html.escape(usdz)}</code>); each look below
re-shades the three walls in <em>delta</em> mode (beauty + direct(new look) &minus; direct(base look)),
keeping the path tracer's indirect light, with no 3D scene at run time.</p>
{figs}
<h2>Timings</h2><table>{t}</table>
<h2>relight info</h2><pre>{html.escape(info)}</pre>
<h2>relight validate</h2><pre>{html.escape(rep)}</pre>
</body></html>
"""
