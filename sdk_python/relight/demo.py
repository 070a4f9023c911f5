"""``relight demo``: build the built-in synthetic bundle, validate it, pack it, and write a page of
pictures (beauty and G-buffer views) so a person can look at what a bundle holds."""

from __future__ import annotations

import html
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .files import write_text
from .imageio import to_srgb8, write_png
from .info import bundle_info, format_info
from .model import PAGE_LIT, PAGE_MIXED
from .package import pack
from .reader import open_bundle
from .validate import validate
from .writer import write_bundle

__all__ = ["run_demo", "DEMO_SIZES"]

DEMO_SIZES = {
    "tiny": dict(width=96, height=128, ss_geometry=1, ss_uv=2, samples=64, page_size=16),
    "small": dict(width=202, height=270, ss_geometry=2, ss_uv=2, samples=64, page_size=32),
}


def _views(b) -> dict[str, tuple[np.ndarray, str]]:
    """Pictures of a bundle's parts, each uint8 [H, W, 3] at G-buffer resolution, with a caption."""
    g, u = b.geometry(), b.uv()
    cov = g.surface_id != 0
    n = np.where(cov[..., None], (g.N * 0.5 + 0.5), 0.0)
    uvv = np.where((u.surface_id != 0)[..., None],
                   np.concatenate([np.mod(u.uv, 1.0), np.zeros_like(u.uv[..., :1])], axis=-1), 0.0)
    rng = np.random.default_rng(3)
    palette = np.concatenate([[[0, 0, 0]], rng.integers(60, 255, size=(int(g.surface_id.max()) + 1, 3))]).astype(np.uint8)
    ids = palette[np.minimum(g.surface_id, len(palette) - 1)]
    m = b.manifest
    p = m.page_size
    hs, ws = cov.shape
    cls_img = np.zeros((hs, ws, 3), np.uint8)
    colors = {0: (0, 0, 0), PAGE_LIT: (255, 255, 255), PAGE_MIXED: (128, 128, 128)}
    vis = b.visibility(0)
    for c, col in colors.items():
        mask = np.kron(vis.page_class == c, np.ones((p, p), bool))[:hs, :ws]
        cls_img[mask] = col
    views = {
        "normals": ((n * 255).round().astype(np.uint8), "shading normal N (world, 0.5 + 0.5 N)"),
        "uv": ((uvv * 255).round().astype(np.uint8), "UV (fractional part; R = u, G = v)"),
        "surfaces": (ids, "surface id (black: not re-shadable)"),
        "pages": (cls_img, f"page classes of light '{m.lights[0].name}': white lit, grey mixed (stored), black occluded"),
    }
    beauty = b.beauty()
    if beauty is not None:
        views = {"beauty": (to_srgb8(beauty), "beauty (synthetic: direct light + constant ambient)"), **views}
    return views


def run_demo(out: Path, size: str = "tiny") -> Path:
    """Build, validate, pack and preview the demo bundle under ``out``. Returns the HTML page path."""
    from .synthetic import make_room

    out.mkdir(parents=True, exist_ok=True)
    steps = tqdm(total=5, desc="relight demo", unit="step")
    t0 = time.perf_counter()
    steps.set_postfix_str("ray casting the synthetic room")
    data = make_room(**DEMO_SIZES[size])
    steps.update()
    bundle_dir = out / f"room-{size}"
    steps.set_postfix_str("writing the bundle")
    write_bundle(bundle_dir, data, overwrite=True)
    steps.update()
    steps.set_postfix_str("validating")
    rep = validate(bundle_dir)
    write_text(out / "validation.json", rep.to_json())
    if not rep.ok:
        steps.close()
        raise RuntimeError("the demo bundle does not validate:\n" + rep.to_text())
    steps.update()
    steps.set_postfix_str("packing .usdz")
    usdz = pack(bundle_dir, out / f"room-{size}.usdz")
    rep_z = validate(usdz)
    steps.update()
    steps.set_postfix_str("pictures")
    b = open_bundle(bundle_dir)
    info = bundle_info(b)
    write_text(out / "info.json", json.dumps(info, indent=2))
    figures = []
    for name, (img, caption) in _views(b).items():
        write_png(out / f"{name}.png", img)
        figures.append((name, caption))
    steps.update()
    steps.close()
    page = out / "index.html"
    write_text(page, _html(size, figures, format_info(info), rep.to_text(), rep_z.to_text(), time.perf_counter() - t0))
    print(format_info(info))
    print(rep.to_text())
    print(f"wrote {bundle_dir}, {usdz} and {page}")
    return page


def _html(size: str, figures: list[tuple[str, str]], info: str, rep: str, rep_z: str, seconds: float) -> str:
    figs = "\n".join(
        f'<figure><img src="{n}.png" alt="{html.escape(c)}" style="image-rendering: pixelated; height: 384px">'
        f"<figcaption>{html.escape(c)}</figcaption></figure>" for n, c in figures)
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>relight demo ({size})</title>
<style>body{{font-family:sans-serif;margin:2em}} figure{{display:inline-block;margin:0 1em 1em 0;vertical-align:top}}
figcaption{{max-width:300px;font-size:90%}} pre{{background:#f4f4f4;padding:1em;overflow:auto}}</style></head><body>
<h1>relight demo bundle: room-{size}</h1>
<p>A synthetic room ray cast in numpy, stored as a Relight Bundle 1.0 (USD manifest, OpenEXR G-buffers,
sparse bit-packed visibility pages), validated and packed as .usdz in {seconds:.1f} s.</p>
{figs}
<h2>relight info</h2><pre>{html.escape(info)}</pre>
<h2>relight validate (directory)</h2><pre>{html.escape(rep)}</pre>
<h2>relight validate (.usdz)</h2><pre>{html.escape(rep_z)}</pre>
</body></html>
"""
