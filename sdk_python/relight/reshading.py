"""Indirect re-shading in delta mode (spec/indirect.md): the host-side numbers and a numpy Dind.

A bundle declaring ``composite:indirect`` stores, per re-shadable surface sigma and term t, the
irradiance E_{sigma,t}(p) arriving at sigma's part of pixel p by indirect paths whose bounces off
re-shadable surfaces are the term's (a dict surface id -> exponent; the empty dict is the constant
term). A runtime re-weights it with the Look's albedos:

    rt       = rho (1 - r Fbar),  Fbar = R0 + (1 - R0) / 21     (effective diffuse albedo, per channel)
    a        = rt + r Fbar                                       (re-shading albedo: diffuse + specular)
    kappa_s  = rt'_s / rt_s  (Look over base look), 1 where rt_s = 0
    w'_t     = prod_s kappa_s ^ e_{s,t}                          (1 for the constant term)
    Dind(p)  = sum_sigma c_sigma(p)/pi ( a'_sigma sum_t w'_t E_{sigma,t}(p) - a_sigma sum_t E_{sigma,t}(p) )

kappa re-weights the bounces (the bake splits diffuse from specular bounces exactly, and only the
diffuse ones carry the albedo); a re-shades the light arriving at p, which the surface reflects both
diffusely (rt) and, colourless, by its specular lobe (r Fbar: the lobe's cosine-weighted mean
Fresnel, spec/indirect.md §4).
    delta:   I = beauty + ((D(look) - D(base)) + Dind)

c_sigma(p) is the fraction of p's S x S shading subsamples that sigma covers and §11 shades
(bundle.md §8.5 coverage, a subsample at the camera position counting as uncovered, like §11).

At the base look every kappa is x / x = 1 exactly, every w' is 1, both brackets are the same
computation on the same numbers, Dind is exactly 0 and I is the beauty exactly.

This module is numpy only (the bundle layer's rule): the torch renderer takes its per-surface
numbers from here (:func:`surface_factors`) and evaluates the sums on its device
(relight.render.indirect); the ONNX runtime's host uses :func:`dind` itself.

Contract of the data (:class:`IndirectImages`): ``terms`` list of dicts {surface id: exponent >= 1};
``E``: surface id -> float32 [T, H, W, 3] (T = len(terms)), the stored values widened from HALF or
FLOAT; ``coverage``: surface id -> float32 [H, W], c_sigma(p) (multiples of 1/S^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import Location, RelightError
from .format import MANIFEST_NAME
from .model import IndirectIrradiance

__all__ = ["FRESNEL_MEAN_DIFFUSE_WEIGHT", "IndirectImages", "read_indirect", "effective_albedo", "reshading_albedo",
           "surface_factors",
           "coverage_fractions", "dind"]

#: Fbar = R0 + (1 - R0) * this: the cosine-weighted hemispherical mean of (1 - cos)^5,
#: 2 int_0^1 (1 - mu)^5 mu dmu = 2 (1/6 - 1/7) = 1/21 (Schlick's F averaged as the diffuse weight sees it).
FRESNEL_MEAN_DIFFUSE_WEIGHT = 1.0 / 21.0


@dataclass
class IndirectImages:
    """The indirect data of a bundle as a runtime uses it (module docstring: dtypes and shapes)."""

    terms: list[dict[int, int]]
    E: dict[int, np.ndarray]
    coverage: dict[int, np.ndarray]


def read_indirect(bundle) -> IndirectIrradiance:
    """The stored indirect terms of a bundle declaring composite:indirect (``bundle.indirect()`` of
    relight.Bundle or relight.render.scene.MemoryBundle); RB-IND-001 where it has none."""
    reader = getattr(bundle, "indirect", None)
    data = reader() if reader is not None else None
    if data is None:
        raise RelightError("RB-IND-001", Location(file=MANIFEST_NAME, pointer="/customLayerData/relight/files/indirect"),
                           detail="the bundle has no indirect file")
    return data


def effective_albedo(base_color, reflectivity: float, r0: float) -> np.ndarray:
    """rt = rho (1 - r Fbar), Fbar = R0 + (1 - R0)/21: float64 [3]."""
    fbar = float(r0) + (1.0 - float(r0)) * FRESNEL_MEAN_DIFFUSE_WEIGHT
    return np.asarray(base_color, np.float64) * (1.0 - float(reflectivity) * fbar)


def reshading_albedo(base_color, reflectivity: float, r0: float) -> np.ndarray:
    """a = rt + r Fbar = rho (1 - r Fbar) + r Fbar: float64 [3] (diffuse plus colourless specular)."""
    fbar = float(r0) + (1.0 - float(r0)) * FRESNEL_MEAN_DIFFUSE_WEIGHT
    return effective_albedo(base_color, reflectivity, r0) + float(reflectivity) * fbar


def _albedos(look, surface_ids: dict[str, int], albedo=effective_albedo) -> dict[int, np.ndarray]:
    """surface id -> ``albedo`` (rt or a, float64 [3]) under a relight.look.ResolvedLook."""
    out = {}
    for name, sid in surface_ids.items():
        m = look.surfaces[name].material
        out[sid] = albedo(m.base_color, m.reflectivity, m.r0)
    return out


def surface_factors(terms: list[dict[int, int]], look, base, surface_ids: dict[str, int]
                    ) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray], np.ndarray]:
    """The per-surface numbers of Dind, in float64: (a' per surface id [3], a per surface id [3],
    w' [T, 3]). ``look``, ``base``: ResolvedLooks (the Look and the bundle's base look);
    ``surface_ids``: surface name -> id of every manifest surface."""
    rt_look = _albedos(look, surface_ids)
    rt_base = _albedos(base, surface_ids)
    kappa = {}
    for sid, rb in rt_base.items():
        zero = rb == 0.0
        kappa[sid] = np.where(zero, 1.0, rt_look[sid] / np.where(zero, 1.0, rb))
    w = np.ones((len(terms), 3), np.float64)
    for t, term in enumerate(terms):
        for sid, e in sorted(term.items()):
            w[t] = w[t] * kappa[int(sid)] ** int(e)
    return _albedos(look, surface_ids, reshading_albedo), _albedos(base, surface_ids, reshading_albedo), w


def coverage_fractions(gid: np.ndarray, uid: np.ndarray, at_camera: np.ndarray, W: int, H: int, sg: int, su: int,
                       surface_ids: list[int]) -> dict[int, np.ndarray]:
    """c_sigma(p) per surface id: float32 [H, W] = (covered, shaded shading subsamples of p on sigma)
    / S^2, from the geometry ids ``gid`` [H sg, W sg], UV ids ``uid`` [H su, W su] and ``at_camera``
    (bool [H sg, W sg], P = 0). One row of pixels at a time (bounded memory)."""
    S = max(sg, su)
    cols = np.arange(W * S)
    out = {sid: np.zeros((H, W), np.float32) for sid in surface_ids}
    for py in range(H):
        rows = np.arange(py * S, (py + 1) * S)
        g = gid[(rows * sg // S)[:, None], (cols * sg // S)[None, :]].astype(np.int64)
        u = uid[(rows * su // S)[:, None], (cols * su // S)[None, :]].astype(np.int64)
        cam = at_camera[(rows * sg // S)[:, None], (cols * sg // S)[None, :]]
        g = np.where((g == u) & ~cam, g, 0)
        for sid in surface_ids:
            n = (g == sid).reshape(S, W, S).sum(axis=(0, 2))
            out[sid][py] = n.astype(np.float32) / np.float32(S * S)
    return out


def dind(data: IndirectImages, look, base, surface_ids: dict[str, int]) -> np.ndarray:
    """Dind (module docstring) in float32, [H, W, 3]. Zero exactly at the base look."""
    rt_look, rt_base, w = surface_factors(data.terms, look, base, surface_ids)
    w32 = w.astype(np.float32)
    ones = np.ones_like(w32)
    out = None
    inv_pi = np.float32(1.0 / math.pi)
    for sid in sorted(data.E):
        E = data.E[sid]
        look_part = rt_look[sid].astype(np.float32) * _weighted_sum(E, w32)
        base_part = rt_base[sid].astype(np.float32) * _weighted_sum(E, ones)
        term = (data.coverage[sid] * inv_pi)[..., None] * (look_part - base_part)
        out = term if out is None else out + term
    if out is None:
        raise ValueError("no surface has indirect data")
    return out.astype(np.float32)


def _weighted_sum(E: np.ndarray, w: np.ndarray) -> np.ndarray:
    """sum_t w_t E_t, float32 [H, W, 3], in term order (the same loop for both brackets)."""
    acc = np.zeros(E.shape[1:], np.float32)
    for t in range(E.shape[0]):
        acc = acc + w[t] * E[t]
    return acc
