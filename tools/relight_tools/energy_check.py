"""Energy at grazing angles against Mitsuba (issue 13 §2, spec/shading.md §10.1-§10.2): both BRDF models.

Two measurements, each for the 1.0 model and the energy-compensated variant:

1. **White furnace sphere.** A unit sphere with the relight BSDF (rho = 1, r = 0.5, R0 = 0.04,
   s = 200) under a constant environment of radiance 1, orthographic view, Mitsuba ``path`` with
   max_depth 2 (direct light only, BSDF and emitter sampling). Each pixel is the directional albedo
   a(mu_o) averaged over the pixel; the prediction is the conformance oracle's furnace integral of
   its own f_cos_i (fp64 quadrature over w_i), averaged over 4 x 4 points per pixel. A model that
   conserves energy shows <= 1 everywhere; the 1.0 model's rim is bright.
2. **Grazing floor.** A 4 x 30 floor seen from 0.25 above at 76..89 degrees from its normal under an
   overhead rect light, baked to a bundle; relight's direct image of each model against Mitsuba's
   direct-only reference of the same model (two independent halves, so the reference's own noise
   is known), on the floor's interior pixels.

    python -m relight_tools.energy_check -o out/energy [--spp 1024] [--furnace-spp 1024]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["FURNACE_MATERIAL", "furnace_albedo_table", "run_furnace", "run_grazing", "main"]

#: The issue's material (r = 0.5, s = 200) with the SDK's usual R0 = 0.04, white.
FURNACE_MATERIAL = dict(base_color=(1.0, 1.0, 1.0), reflectivity=0.5, r0=0.04, shininess=200.0)
GRAZING_MATERIAL = dict(base_color=(0.8, 0.8, 0.8), reflectivity=0.5, r0=0.04, shininess=200.0)


def furnace_albedo_table(compensated: bool, n_theta: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """(view angle theta_o [n], a(theta_o) [n]) of FURNACE_MATERIAL by the oracle: Gauss product rule
    over w_i (480 x 960 nodes, the furnace test's rule, error < 2e-5) of oracle.f_cos_i."""
    from relight_conformance import oracle

    m = FURNACE_MATERIAL
    mat = oracle.ShadingMaterial(np.array(m["base_color"], np.float64), m["reflectivity"], m["r0"], m["shininess"],
                                 None, np.ones(2), 0.0, np.zeros(2), energy_compensation=compensated)
    x, w = np.polynomial.legendre.leggauss(480)
    th, wth = (x + 1) * math.pi / 4, w * math.pi / 4
    x, w = np.polynomial.legendre.leggauss(960)
    ph, wph = (x + 1) * math.pi / 2, w * math.pi / 2
    TH, PH = np.meshgrid(th, ph, indexing="ij")
    weight = (2.0 * wth[:, None] * wph[None, :] * np.sin(TH)).reshape(-1)
    wi = np.stack([np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH)], -1).reshape(-1, 3)
    n = np.array([0.0, 0.0, 1.0])
    views = np.concatenate([np.linspace(0.0, 80.0, n_theta // 2, endpoint=False), np.linspace(80.0, 89.999, n_theta // 2)])
    out = []
    for v in views:
        mu = math.cos(math.radians(v))
        wo = np.array([math.sqrt((1 - mu) * (1 + mu)), 0.0, mu])
        out.append(float((oracle.f_cos_i(mat, n, wo, wi, wi @ n)[:, 0] * weight).sum()))
    return views, np.array(out)


def _furnace_scene(mi, compensated: bool, res: int):
    from .bsdf import RelightMaterial

    m = RelightMaterial(**FURNACE_MATERIAL, energy_compensation=compensated)
    half = 1.05
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 2},
        "sensor": {"type": "orthographic",
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
                   @ mi.ScalarTransform4f().scale([half, half, 1.0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent"}},
        "sphere": {"type": "sphere", "radius": 1.0, "bsdf": m.to_dict(mi)},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}},
    }), half


def run_furnace(res: int = 96, spp: int = 1024, seed: int = 0, n_theta: int = 48) -> dict:
    """Mitsuba furnace sphere of both models against the oracle's a(mu_o) (module docstring, 1)."""
    from .mitsuba_env import mitsuba

    mi = mitsuba()
    out = {}
    for compensated in (False, True):
        scene, half = _furnace_scene(mi, compensated, res)
        img = np.zeros((res, res, 3))
        per = 256
        for k in range(0, spp, per):
            img += np.asarray(mi.render(scene, spp=min(per, spp - k), seed=seed * 7919 + k), np.float64)[..., :3] * min(per, spp - k)
        img /= spp
        views, a = furnace_albedo_table(compensated, n_theta)
        # prediction: 4 x 4 points per pixel; x right, y up (the film's row 0 is the top)
        sub = (np.arange(4) + 0.5) / 4
        px = (np.arange(res)[:, None] + sub[None, :]).reshape(-1) / res * 2 * half - half
        X, Y = np.meshgrid(px, -px)
        R2 = X * X + Y * Y
        inside = R2 < 1.0
        theta = np.degrees(np.arccos(np.sqrt(np.clip(1.0 - R2, 0.0, 1.0))))
        pred = np.where(inside, np.interp(theta, views, a), 1.0).reshape(res, 4, res, 4).mean(axis=(1, 3))
        cov = inside.reshape(res, 4, res, 4).mean(axis=(1, 3))
        full = cov == 1.0  # pixels entirely on the sphere
        lum = img.mean(axis=2)
        diff = (lum - pred)[full]
        # view angle of each pixel's centre, for bins from the centre to the rim
        c = (np.arange(res) + 0.5) / res * 2 * half - half
        CX, CY = np.meshgrid(c, c)
        ang = np.degrees(np.arccos(np.sqrt(np.clip(1.0 - CX * CX - CY * CY, 0.0, 1.0))))
        bins = {}
        for lo, hi in ((0, 45), (45, 75), (75, 90)):
            sel = full & (ang >= lo) & (ang < hi)
            if sel.any():  # at low resolution no pixel lies wholly within the outer band
                bins[f"{lo}-{hi}deg"] = {"mitsuba": float(lum[sel].mean()), "predicted": float(pred[sel].mean()),
                                         "pixels": int(sel.sum())}
        edge = (cov > 0) & (cov < 1)  # the silhouette: partly sphere (views up to 90 degrees), partly background 1
        bins["silhouette pixels"] = {"mitsuba": float(lum[edge].mean()), "predicted": float(pred[edge].mean()),
                                     "pixels": int(edge.sum()), "max_mitsuba": float(lum[edge].max()),
                                     "max_predicted": float(pred[edge].max())}
        out["compensated" if compensated else "1.0"] = {
            "max_pixel_mitsuba": float(lum[full].max()), "max_pixel_predicted": float(pred[full].max()),
            "by_view_angle": bins, "noise_per_pixel": float(np.abs(diff).mean()),
            "mean_abs_diff": float(np.abs(diff).mean()), "bias": float(diff.mean()),
            "albedo_max_oracle": float(a.max()), "pixels": int(full.sum()),
            "image": img.astype(np.float32), "predicted": pred.astype(np.float32)}
    return out


def _grazing_xml(folder: Path, compensated: bool) -> Path:
    m = GRAZING_MATERIAL
    bsdf = (f'<bsdf type="relight"><rgb name="base_color" value="{", ".join(map(str, m["base_color"]))}"/>'
            f'<float name="reflectivity" value="{m["reflectivity"]}"/><float name="r0" value="{m["r0"]}"/>'
            f'<float name="shininess" value="{m["shininess"]}"/>'
            f'<boolean name="energy_compensation" value="{"true" if compensated else "false"}"/></bsdf>')
    body = (
        '<sensor type="perspective"><float name="fov" value="40"/><string name="fov_axis" value="x"/>'
        '<transform name="to_world"><lookat origin="0, 0.25, 1" target="0, 0, -10" up="0, 1, 0"/></transform>'
        '<film type="hdrfilm"><integer name="width" value="96"/><integer name="height" value="48"/>'
        '<rfilter type="box"/></film></sensor>'
        f'<shape type="rectangle" id="Floor"><transform name="to_world"><scale x="2" y="15"/>'
        f'<rotate x="1" angle="-90"/><translate z="-14"/></transform>{bsdf}</shape>'
        '<shape type="rectangle" id="Panel"><transform name="to_world"><scale x="1.5" y="1.5"/>'
        '<rotate x="1" angle="90"/><translate x="0" y="3" z="-6"/></transform>'
        '<emitter type="area"><rgb name="radiance" value="10, 10, 10"/></emitter></shape>')
    p = folder / f"grazing_{'comp' if compensated else '10'}.xml"
    p.write_text('<?xml version="1.0"?>\n<scene version="3.0.0">\n' + body + "\n</scene>\n")
    return p


def run_grazing(out: Path, spp: int = 1024, samples: int = 256, seed: int = 0, ss: int = 2) -> dict:
    """relight against Mitsuba on the grazing floor, both models (module docstring, 2)."""
    from relight import open_bundle
    from relight.render import Renderer

    from .accuracy import interior_mask
    from .bake import BakeOptions, bake
    from .reference import ReferenceOptions, render_reference

    out.mkdir(parents=True, exist_ok=True)
    xml10 = _grazing_xml(out, False)
    res = bake(str(xml10), ["Floor"], out / "grazing_bundle",
               BakeOptions(ss_geometry=ss, ss_uv=ss, samples={"*": samples}, beauty_spp=0, seed=seed, progress=False),
               overwrite=True)
    b = open_bundle(res.path)
    mask = interior_mask(b)
    r = Renderer(res.path, "cpu", compile=False)
    rows = {}
    images = {}
    for name, on in (("1.0", False), ("compensated", True)):
        look = {"relightLook": "1.0", "surfaces": {"Floor": {"energyCompensation": on}}}
        img = r.render(look, "direct").astype(np.float64)
        xml = _grazing_xml(out, on)
        halves = [render_reference(str(xml), None, ReferenceOptions(spp=spp // 2, direct_only=True, seed=101 + k,
                                                                     progress=False), surfaces=["Floor"]) for k in (0, 1)]
        ref = (halves[0] + halves[1]) / 2
        m3 = np.repeat(mask[..., None], 3, axis=2)
        d = (img - ref)[m3]
        noise_rms = float(np.sqrt(np.mean(((halves[0] - halves[1]) ** 2)[m3]) / 4))
        far = m3 & (np.arange(mask.shape[0])[:, None, None] < mask.shape[0] // 2)  # upper half: the far floor
        rows[name] = {"bias_rel": float(d.mean() / ref[m3].mean()), "rmse_rel": float(np.sqrt(np.mean(d * d)) / ref[m3].mean()),
                      "reference_noise_rms_rel": noise_rms / float(ref[m3].mean()),
                      "mean_relight": float(img[m3].mean()), "mean_mitsuba": float(ref[m3].mean()),
                      "far_mean_relight": float(img[far].mean()), "far_mean_mitsuba": float(ref[far].mean()),
                      "far_bias_rel": float(img[far].mean() / ref[far].mean() - 1.0),
                      "near_bias_rel": float(img[m3 & ~far].mean() / ref[m3 & ~far].mean() - 1.0)}
        images[name] = (img, ref)
    rows["compensated_over_1.0_far"] = rows["compensated"]["far_mean_mitsuba"] / rows["1.0"]["far_mean_mitsuba"]
    rows["pixels"] = int(mask.sum())
    rows["_images"] = images
    return rows


def _plot(path: Path, furnace: dict, grazing: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 4, figsize=(14, 6))
    for i, k in enumerate(("1.0", "compensated")):
        f = furnace[k]
        ax[i, 0].imshow(f["image"].mean(axis=2), vmin=0.9, vmax=1.35, cmap="magma")
        ax[i, 0].set_title(f"furnace, {k} (Mitsuba)\nmax {f['max_pixel_mitsuba']:.3f}", fontsize=9)
        res = f["image"].shape[0]
        row = f["image"][res // 2].mean(axis=1)
        ax[i, 1].plot(row, label="Mitsuba")
        ax[i, 1].plot(f["predicted"][res // 2], "--", label="oracle a(mu_o)")
        ax[i, 1].set_ylim(0.9, 1.4)
        ax[i, 1].legend(fontsize=7)
        ax[i, 1].set_title("middle row", fontsize=9)
        img, ref = grazing["_images"][k]
        ax[i, 2].imshow(np.clip(ref / max(ref.max(), 1e-9), 0, 1) ** (1 / 2.2))
        ax[i, 2].set_title(f"grazing floor, {k}: Mitsuba", fontsize=9)
        ax[i, 3].imshow(np.clip(img / max(ref.max(), 1e-9), 0, 1) ** (1 / 2.2))
        g = grazing[k]
        ax[i, 3].set_title(f"relight, bias {g['bias_rel'] * 100:+.2f}%, rmse {g['rmse_rel'] * 100:.2f}%", fontsize=9)
    for a in ax.flat:
        if a.images:
            a.set_xticks([])
            a.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, required=True)
    ap.add_argument("--spp", type=int, default=1024, help="Mitsuba reference spp of the grazing floor")
    ap.add_argument("--furnace-spp", type=int, default=1024)
    ap.add_argument("--samples", type=int, default=256, help="light samples of the grazing bundle")
    ap.add_argument("--ss", type=int, default=2, help="ssGeometry = ssUV of the grazing bundle")
    a = ap.parse_args(argv)
    t0 = time.time()
    furnace = run_furnace(spp=a.furnace_spp)
    grazing = run_grazing(a.output, a.spp, a.samples, ss=a.ss)
    _plot(a.output / "energy_check.png", furnace, grazing)
    summary = {"furnace": {k: {kk: vv for kk, vv in v.items() if kk not in ("image", "predicted")} for k, v in furnace.items()},
               "grazing": {k: v for k, v in grazing.items() if k != "_images"}, "seconds": time.time() - t0,
               "material_furnace": FURNACE_MATERIAL, "material_grazing": GRAZING_MATERIAL}
    (a.output / "energy_check.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
