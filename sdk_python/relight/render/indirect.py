"""Indirect re-shading of delta mode on the renderer's device (spec/indirect.md).

    Dind(p) = sum_sigma c_sigma(p)/pi ( a'_sigma sum_t w'_t E_{sigma,t}(p) - a_sigma sum_t E_{sigma,t}(p) )

with a = rt + r Fbar the re-shading albedo (relight.reshading). The per-surface numbers (a', a, w') come from :func:`relight.reshading.surface_factors` (float64 on
the host, rounded once to float32); the sums over terms run here, per surface, on the pixels the
surface covers. The base bracket a_sigma sum_t E_{sigma,t} is kept per surface after the first
render. At the base look w' = 1 and a' = a exactly, the two brackets are the same loop on the
same tensors, and Dind is exactly 0 (tests/test_render_indirect.py checks the image is the beauty
bit for bit). The slow obvious reference is the conformance oracle's float64 Dind
(relight_conformance.oracle.indirect_image) and relight.reshading.dind (numpy), which the tests
compare with this.

Tensors (all on the renderer's device): per surface ``pix`` int64 [n] flat pixel indices (the
surface's pixels, as relight.render.scene.SurfaceData.pix), ``weight`` float32 [n, 1] = c_sigma/pi,
``E`` float32 [T, n, 3]. Output float32 [H * W, 3].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from relight.look import ResolvedLook
from relight.reshading import IndirectImages, surface_factors

from .scene import Scene

__all__ = ["IndirectShading"]


@dataclass
class _SurfaceTerms:
    surface_id: int
    pix: torch.Tensor
    weight: torch.Tensor
    E: torch.Tensor


class IndirectShading:
    """The indirect data of one bundle on a device, and Dind of a Look against the base look.

    ``data``: the stored terms and E images (relight.reshading.IndirectImages; its ``coverage`` is
    not used: c_sigma comes from the scene's covered subsample lists, which are exactly the covered
    shading subsamples that §11 shades)."""

    def __init__(self, data: IndirectImages, scene: Scene) -> None:
        self.terms = [dict(t) for t in data.terms]
        self.device = scene.device
        man = scene.manifest
        S2 = float(scene.rate ** 2)
        self.size = man.width * man.height
        self.surface_ids = {s.name: s.surface_id for s in man.surfaces}
        self.surfaces: list[_SurfaceTerms] = []
        T = len(self.terms)
        for sd in scene.surfaces:
            if sd.surface_id not in data.E or sd.count == 0:
                continue
            E = np.asarray(data.E[sd.surface_id], np.float32).reshape(T, self.size, 3)
            pix = sd.pix
            counts = torch.bincount(sd.slot, minlength=int(pix.shape[0])).to(torch.float64)
            weight = (counts / S2 / math.pi).to(torch.float32)[:, None]
            Ep = torch.from_numpy(np.ascontiguousarray(E[:, pix.cpu().numpy()])).to(self.device)
            self.surfaces.append(_SurfaceTerms(sd.surface_id, pix, weight, Ep))
        self._base_part: dict[int, torch.Tensor] = {}

    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for s in self.surfaces for t in (s.pix, s.weight, s.E))

    def clear_cache(self) -> None:
        self._base_part = {}

    def dind(self, look: ResolvedLook, base: ResolvedLook) -> torch.Tensor:
        """Dind of ``look`` against ``base`` (the bundle's base look): float32 [H * W, 3]."""
        a_look, a_base, w = surface_factors(self.terms, look, base, self.surface_ids)
        dev = self.device
        w_look = torch.tensor(w, dtype=torch.float32, device=dev)
        ones = torch.ones_like(w_look)
        out = torch.zeros(self.size, 3, dtype=torch.float32, device=dev)
        for s in self.surfaces:
            rl = torch.tensor(a_look[s.surface_id], dtype=torch.float32, device=dev)
            look_part = rl * _weighted_sum(s.E, w_look)
            base_part = self._base_part.get(s.surface_id)
            if base_part is None:
                rb = torch.tensor(a_base[s.surface_id], dtype=torch.float32, device=dev)
                base_part = rb * _weighted_sum(s.E, ones)
                self._base_part[s.surface_id] = base_part
            out.index_add_(0, s.pix, s.weight * (look_part - base_part))
        return out


def _weighted_sum(E: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """sum_t w_t E_t: E float32 [T, n, 3], w float32 [T, 3] -> [n, 3], in term order (one loop
    for both brackets, so equal weights give equal bits)."""
    acc = torch.zeros(E.shape[1:], dtype=E.dtype, device=E.device)
    for t in range(int(E.shape[0])):
        acc = acc + w[t] * E[t]
    return acc
