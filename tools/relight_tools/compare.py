"""``relight compare``: image error between a reference A and a test image B (linear HDR EXR).

Metrics (over all pixels and the three channels, float64):

* ``psnr``: 10 log10(peak² / MSE) with peak = the largest value of A (HDR images have no fixed white);
  infinite for identical images;
* ``rel_mse``: mean of (A - B)² / (A² + 0.01), the relative MSE of the rendering literature: the
  0.01 keeps dark pixels from dominating (:data:`REL_MSE_EPSILON`);
* ``flip``: mean HDR-FLIP (NVIDIA ``flip_evaluator``; negative values, e.g. from a delta composite,
  are clipped to 0 first, as HDR-FLIP requires), with its per-pixel error map for the heat map;
* ``mae`` and ``max_abs``: mean and largest absolute difference.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

__all__ = ["read_rgb_exr", "compare_images", "write_heatmap", "REL_MSE_EPSILON"]

#: Denominator offset of the relative MSE (Rousselle et al.'s convention for HDR renders in [0, ~1]).
REL_MSE_EPSILON = 0.01


def read_rgb_exr(path: str | os.PathLike) -> np.ndarray:
    """float32 [H, W, 3] from an EXR with R, G, B (or a single Y) channel."""
    from relight.exrio import ExrFormatError, read_channels

    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"{p}: image not found") from None
    try:
        ch = read_channels(data)
    except ExrFormatError as e:
        raise ValueError(f"{p}: not a readable OpenEXR image: {e}") from None
    if all(c in ch for c in "RGB"):
        return np.stack([ch[c].astype(np.float32) for c in "RGB"], -1)
    if "Y" in ch:
        return np.repeat(ch["Y"].astype(np.float32)[..., None], 3, -1)
    raise ValueError(f"{p}: needs channels R, G, B (or Y); has {sorted(ch)}")


def compare_images(a: np.ndarray, b: np.ndarray, with_flip: bool = True) -> tuple[dict, np.ndarray | None]:
    """Metrics of test ``b`` against reference ``a`` (float [H, W, 3]); returns (metrics, FLIP
    heat map float32 [H, W, 3] in [0, 1] (magma) or None)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"images differ in size: {a.shape[1]}x{a.shape[0]} vs {b.shape[1]}x{b.shape[0]}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("an image holds NaN or Inf values")
    d = a - b
    mse = float(np.mean(d * d))
    peak = float(a.max())
    psnr = math.inf if mse == 0 else (10.0 * math.log10(peak * peak / mse) if peak > 0 else -math.inf)
    out = {
        "psnr": psnr,
        "rel_mse": float(np.mean(d * d / (a * a + REL_MSE_EPSILON))),
        "mse": mse,
        "mae": float(np.mean(np.abs(d))),
        "max_abs": float(np.abs(d).max()),
        "width": int(a.shape[1]),
        "height": int(a.shape[0]),
    }
    heat = None
    if with_flip:
        import flip_evaluator as flip

        ref = np.ascontiguousarray(np.clip(a, 0, None), np.float32)
        tst = np.ascontiguousarray(np.clip(b, 0, None), np.float32)
        heat, mean, _ = flip.evaluate(ref, tst, "HDR", applyMagma=True)
        out["flip"] = float(mean)
        heat = np.asarray(heat, np.float32)
    return out, heat


def write_heatmap(path: str | os.PathLike, heat: np.ndarray) -> None:
    from relight.imageio import write_png

    write_png(path, np.round(np.clip(heat, 0, 1) * 255).astype(np.uint8))


def format_metrics(m: dict) -> str:
    lines = [f"PSNR      {m['psnr']:.2f} dB", f"relMSE    {m['rel_mse']:.6g}", f"MAE       {m['mae']:.6g}",
             f"max |A-B| {m['max_abs']:.6g}"]
    if "flip" in m:
        lines.append(f"HDR-FLIP  {m['flip']:.6f}")
    return "\n".join(lines)


def metrics_json(m: dict) -> str:
    return json.dumps({k: (v if not (isinstance(v, float) and math.isinf(v)) else ("inf" if v > 0 else "-inf"))
                       for k, v in m.items()}, indent=2)
