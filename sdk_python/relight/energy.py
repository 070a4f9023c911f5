"""The specular lobe's directional albedo E1, E5 (spec/shading.md §10.2) as a table, for energy compensation.

With ``energyCompensation`` a material's diffuse weight is 1 - E_spec(n.w_o) instead of 1 - F, where

    E_spec(s, mu_o) = R0 E1(s, mu_o) + (1 - R0) E5(s, mu_o),
    E1 = int_{n.wi > 0} f_spec|_{F=1} (n.wi) dwi,   E5 = the same with F = (1 - h.wi)^5.

The definition is the integral; runtimes look it up in this table (numpy float64 here; the torch
renderer, the ONNX graph and the Mitsuba plugin read the same file and interpolate the same way).

Grid (``relight/data/specular_albedo_1.json`` + ``.f32``, written by
``python -m relight_tools.albedo_table``): node (i, j), i < nAlpha, j < nMu, holds (E1, E5) at

    alpha_i = alphaMin^(1 - i/(nAlpha-1))        (alpha = sqrt(2/(s+2)): s = 1e6 at i = 0, s = 0 at the end)
    y_j = j/(nMu-1),  mu_j the mu with y(mu, alpha_i) = y_j,
    y(mu, alpha) = w mu (1 + kappa alpha)/(mu + kappa alpha) + (1 - w) mu,

so that half the mu resolution follows the lobe's grazing structure, which lies at mu_o ~ alpha
(where E1 dips and E5 climbs), and half is uniform in mu. The node mu = 0 holds the limit mu -> 0+.
Lookup: x_a = (nAlpha-1)(1 - ln alpha / ln alphaMin), x_m = (nMu-1) y(mu_o, alpha) with the lookup's
own alpha, both clamped to the grid, then bilinear; mu_o <= 0 gives (0, 0) (f_spec = 0 there).
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from importlib import resources

import numpy as np

__all__ = ["AlbedoTable", "TABLE_NAME", "load_albedo_table", "table_from_arrays", "grid_mu", "grid_coordinates",
           "albedo_terms", "specular_albedo"]

TABLE_NAME = "specular_albedo_1"


@dataclass(frozen=True)
class AlbedoTable:
    """The table, widened to float64.

    Attributes:
        e: float64 [nAlpha, nMu, 2], (E1, E5) per node.
        alpha_min, kappa, w: the grid's parameters (module docstring).
        meta: the json metadata (grid, measured interpolation error, how it was measured).
    """

    e: np.ndarray
    alpha_min: float
    kappa: float
    w: float
    meta: dict

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.e.shape[0]), int(self.e.shape[1])


def table_from_arrays(payload: np.ndarray, meta: dict) -> AlbedoTable:
    """An :class:`AlbedoTable` from a float [nAlpha, nMu, 2] payload and its metadata."""
    g = meta["grid"]
    na, nm = int(g["nAlpha"]), int(g["nMu"])
    e = np.asarray(payload, dtype=np.float64).reshape(na, nm, 2)
    return AlbedoTable(e=e.copy(), alpha_min=float(g["alphaMin"]), kappa=float(g["kappa"]), w=float(g["w"]), meta=meta)


@functools.lru_cache(maxsize=1)
def load_albedo_table() -> AlbedoTable:
    """The packaged table (relight/data/specular_albedo_1.json + .f32), read once."""
    base = resources.files("relight") / "data"
    meta = json.loads((base / f"{TABLE_NAME}.json").read_text(encoding="utf-8"))
    payload = np.frombuffer((base / f"{TABLE_NAME}.f32").read_bytes(), dtype="<f4")
    return table_from_arrays(payload, meta)


def _y(mu: np.ndarray, alpha: np.ndarray, kappa: float, w: float) -> np.ndarray:
    ka = kappa * alpha
    return w * mu * (1.0 + ka) / (mu + ka) + (1.0 - w) * mu


def grid_mu(y: float, alpha: float, kappa: float, w: float) -> float:
    """The mu in [0, 1] with y(mu, alpha) = y (y is increasing in mu; 80 bisections), for building nodes."""
    lo, hi = 0.0, 1.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if _y(np.float64(mid), np.float64(alpha), kappa, w) < y:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def grid_coordinates(table: AlbedoTable, s, mu_o) -> tuple[np.ndarray, np.ndarray]:
    """Continuous table coordinates (x_a in [0, nAlpha-1], x_m in [0, nMu-1]) of (s, mu_o), clamped."""
    na, nm = table.shape
    s = np.maximum(np.asarray(s, dtype=np.float64), 0.0)
    mu = np.clip(np.asarray(mu_o, dtype=np.float64), 0.0, 1.0)
    alpha = np.sqrt(2.0 / (s + 2.0))
    xa = np.clip(1.0 - np.log(alpha) / math.log(table.alpha_min), 0.0, 1.0) * (na - 1)
    xm = np.clip(_y(mu, alpha, table.kappa, table.w), 0.0, 1.0) * (nm - 1)
    return xa, xm


def albedo_terms(s, mu_o, table: AlbedoTable | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(E1, E5), float64 arrays of the broadcast shape of (s, mu_o); (0, 0) where mu_o <= 0."""
    t = table or load_albedo_table()
    na, nm = t.shape
    xa, xm = grid_coordinates(t, s, mu_o)
    i0 = np.clip(np.floor(xa).astype(np.int64), 0, na - 2)
    j0 = np.clip(np.floor(xm).astype(np.int64), 0, nm - 2)
    fa, fm = (xa - i0)[..., None], (xm - j0)[..., None]
    e = t.e
    v = ((1 - fa) * (1 - fm) * e[i0, j0] + fa * (1 - fm) * e[i0 + 1, j0]
         + (1 - fa) * fm * e[i0, j0 + 1] + fa * fm * e[i0 + 1, j0 + 1])
    pos = (np.asarray(mu_o, dtype=np.float64) > 0)[..., None]
    v = np.where(pos, v, 0.0)
    return v[..., 0], v[..., 1]


def specular_albedo(s, mu_o, r0, table: AlbedoTable | None = None) -> np.ndarray:
    """E_spec = r0 E1 + (1 - r0) E5 (float64, broadcast shape of the inputs)."""
    e1, e5 = albedo_terms(s, mu_o, table)
    r0 = np.asarray(r0, dtype=np.float64)
    return r0 * e1 + (1.0 - r0) * e5
