"""Energy compensation (spec/shading.md §10.2) for the torch renderer.

A compensated material's diffuse weight is 1 - r E_spec(n.w_o) per shading subsample (not per light
sample), E_spec = R0 E1 + (1 - R0) E5. With B1 = sum chi Wd (relight.render.shading), the diffuse part
of L_o is rho/pi (1 - r E_spec) B1 = rho/pi ((1 - r) B1 + r (R0 K1 + (1 - R0) K5)) with the
per-subsample products K1 = (1 - E1) B1, K5 = (1 - E5) B1. K1 and K5 are formed before the
per-pixel resolve (they are the fifth and sixth sum columns); they depend on s and n.w_o only, so R0,
r and rho stay cheap to change, and every term is a non-negative product (no cancellation).

E1, E5 are bilinear lookups in relight.energy's table, the same interpolation as
:func:`relight.energy.albedo_terms` (its float64 numpy form is the reference these are tested against).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from relight.energy import AlbedoTable, load_albedo_table

__all__ = ["AlbedoTensors", "diffuse_keep", "with_keep_columns", "SUM_COLUMNS"]

#: The per-pixel sum columns of the renderer: pair_sums' four and the two compensated-diffuse products.
SUM_COLUMNS = ("A1", "A2", "B1", "B3", "K1", "K5")


@dataclass(frozen=True)
class AlbedoTensors:
    """The E1/E5 table on a device: ``e`` float32 [nAlpha * nMu, 2] (row-major), the grid's sizes
    and parameters as Python floats."""

    e: torch.Tensor
    n_alpha: int
    n_mu: int
    log_alpha_min: float
    kappa: float
    w: float

    @staticmethod
    def from_table(table: AlbedoTable | None, device: torch.device) -> "AlbedoTensors":
        t = table or load_albedo_table()
        na, nm = t.shape
        e = torch.tensor(t.e.reshape(na * nm, 2), dtype=torch.float32, device=device)
        return AlbedoTensors(e, na, nm, math.log(t.alpha_min), t.kappa, t.w)


def diffuse_keep(tab: AlbedoTensors, s: torch.Tensor | float, nwo: torch.Tensor) -> torch.Tensor:
    """(1 - E1, 1 - E5) float32 [..., 2] for n.w_o ``nwo`` float32 [..., 1] (at least 2-d) and shininess ``s`` (a
    float, or a float32 tensor broadcasting against ``nwo``); (1, 1) where n.w_o <= 0 (E = 0), and
    clamped to >= 0 (E1 <= 1 by §10.2; a node may round above it in float32)."""
    s = torch.as_tensor(s, dtype=torch.float32, device=nwo.device)
    alpha = torch.sqrt(2.0 / (torch.clamp(s, min=0.0) + 2.0))
    xa = torch.clamp(1.0 - torch.log(alpha) / tab.log_alpha_min, 0.0, 1.0) * (tab.n_alpha - 1)
    mu = torch.clamp(nwo, 0.0, 1.0)
    ka = tab.kappa * alpha
    y = tab.w * mu * (1.0 + ka) / (mu + ka) + (1.0 - tab.w) * mu
    xm = torch.clamp(y, 0.0, 1.0) * (tab.n_mu - 1)
    xa, xm = torch.broadcast_tensors(xa, xm)
    i0 = torch.clamp(torch.floor(xa), 0, tab.n_alpha - 2)
    j0 = torch.clamp(torch.floor(xm), 0, tab.n_mu - 2)
    fa, fm = xa - i0, xm - j0
    i0, j0 = i0.long(), j0.long()
    base = i0 * tab.n_mu + j0

    def at(k: torch.Tensor) -> torch.Tensor:  # k [..., 1] node index -> (E1, E5) [..., 2]
        return tab.e[k.reshape(-1)].reshape(*k.shape[:-1], 2)

    e = ((1 - fa) * (1 - fm)) * at(base) + (fa * (1 - fm)) * at(base + tab.n_mu) \
        + ((1 - fa) * fm) * at(base + 1) + (fa * fm) * at(base + tab.n_mu + 1)
    keep = torch.clamp(1.0 - e, min=0.0)
    return torch.where(nwo > 0, keep, torch.ones_like(keep))


def with_keep_columns(sums: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """[..., 4] sums (A1, A2, B1, B3) and [..., 2] (1 - E1, 1 - E5) -> [..., 6] with K1, K5 = keep * B1."""
    return torch.cat([sums, sums[..., 2:3] * keep], dim=-1)
