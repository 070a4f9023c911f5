"""Image error metrics for renders against a converged reference (tests and ``relight bench``).

All take linear float images [H, W, 3] of the same shape; the reference comes first.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["psnr", "rel_mse", "mean_flip", "flip_available"]


def psnr(ref: np.ndarray, img: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB, peak = the reference's maximum over all channels,
    MSE over all pixels and channels (inf for identical images)."""
    ref = np.asarray(ref, np.float64)
    mse = float(np.mean((np.asarray(img, np.float64) - ref) ** 2))
    peak = float(ref.max())
    return math.inf if mse == 0 else 10.0 * math.log10(peak * peak / mse)


def rel_mse(ref: np.ndarray, img: np.ndarray) -> float:
    """Relative mean squared error: sum (img - ref)^2 / sum ref^2."""
    ref = np.asarray(ref, np.float64)
    return float(np.sum((np.asarray(img, np.float64) - ref) ** 2) / np.sum(ref * ref))


def flip_available() -> bool:
    """Whether the ``flip_evaluator`` package (NVIDIA FLIP) can be imported."""
    import importlib.util

    return importlib.util.find_spec("flip_evaluator") is not None


def mean_flip(ref: np.ndarray, img: np.ndarray) -> float | None:
    """Mean HDR-FLIP error (NVIDIA FLIP, ``flip_evaluator`` package) of linear images; None when
    the package is missing or fails. HDR-FLIP tone maps over an automatically chosen exposure
    range, so it scores what a viewer sees without picking one exposure."""
    try:
        import flip_evaluator
    except Exception:
        return None
    try:
        r = np.ascontiguousarray(np.clip(ref, 0.0, None), np.float32)
        t = np.ascontiguousarray(np.clip(img, 0.0, None), np.float32)
        return float(flip_evaluator.evaluate(r, t, "HDR", applyMagma=False)[1])
    except Exception:
        return None
