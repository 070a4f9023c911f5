"""Normal-map prefiltering and shading cells (spec/analytic.md; design: issue #12) as torch functions.

* **Shading cells** (:func:`shading_cells`): the S x S shading subsamples of a pixel are grouped into
  k x k cells of c = S / k subsamples per side; per surface and cell the representative is the
  first covered subsample of that surface in the cell (row-major), shaded once and weighted by the
  number of the surface's covered subsamples in the cell (the resolve then divides by S^2 as in
  shading.md §12). k = S is every subsample with weight 1: spec 1.0 exactly.
* **Mip pyramid** (:func:`mip_pyramid`) of the per-texel unit vectors t_ij (shading.md §6/§7):
  level l has ceil(W_{l-1}/2) x ceil(H_{l-1}/2) texels, each the mean of the 2x2 texels
  (2i, 2j), (2i+1, 2j), (2i, 2j+1), (2i+1, 2j+1) of level l-1, indices modulo that level's size;
  not renormalised; down to 1 x 1 (level L).
* **Footprint** (:func:`footprint_lambda`): from the transformed coordinates u' of the
  representative's UV subsample and of its left/right and up/down neighbours (UV subsamples of the
  same surface): per axis the shorter of the forward and backward difference that exists (0 if
  none), in level-0 texel units (du' W_t, -dv' H_t); footprint = c_uv * max(|d_x|, |d_y|) with
  c_uv = c ssUV / S the cell's side in UV subsamples, lambda = log2(footprint) clamped to [0, L].
* **Trilinear lookup** (:func:`sample_trilinear`): shading.md §5's bilinear repeat filter at level
  floor(lambda) and floor(lambda) + 1 (at most L), mixed by frac(lambda).
* **Toksvig** (:func:`toksvig`): with len = min(1, |m_bar|) of the filtered vector,
  s' = len s / (len + s (1 - len)); a zero m_bar means the flat normal and s' = 0 (the limit
  len -> 0), a non-finite one the flat normal and s' = s.

Tensor contract: pyramids are float64 (so that |m_bar| and with it s' keep float64 accuracy for
shininess in the millions: len = 1 - 1e-7 already halves s = 1e7), coordinates float64, results
rounded to float32 where the shading kernels take them; everything on the renderer's device.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["MipPyramid", "mip_pyramid", "sample_trilinear", "toksvig", "shading_cells", "uv_neighbours",
           "footprint_lambda", "prefiltered_normals", "prefilter_rows", "bilinear_rows", "uv_transform_tensor"]


@dataclass
class MipPyramid:
    """Levels 0..L of a map, flattened: ``texels`` float64 [sum W_l H_l, 3] (level l from row
    ``offset[l]``, row-major, row 0 = top); ``width``, ``height``, ``offset``: int64 [L + 1]."""

    texels: torch.Tensor
    width: torch.Tensor
    height: torch.Tensor
    offset: torch.Tensor

    @property
    def top(self) -> int:
        """L, the index of the 1 x 1 level."""
        return int(self.width.shape[0]) - 1

    def level(self, l: int) -> torch.Tensor:
        """Level l as float64 [H_l, W_l, 3]."""
        w, h, o = int(self.width[l]), int(self.height[l]), int(self.offset[l])
        return self.texels[o:o + w * h].reshape(h, w, 3)


def mip_pyramid(tex: torch.Tensor, max_levels: int | None = None) -> MipPyramid:
    """The pyramid of ``tex`` (float32 or float64 [H_t, W_t, 3] decoded unit vectors, on the
    device). Level 0 is ``tex`` widened to float64 and renormalised there (a float32 unit vector's
    length is 1 only to ~6e-8, which Toksvig would read as filtering at huge shininess).
    ``max_levels``: stop after this many levels (1: level 0 only, for :func:`bilinear_rows`)."""
    t = tex.to(torch.float64)
    ln = torch.linalg.vector_norm(t, dim=-1, keepdim=True)
    t = t / torch.where(ln > 0, ln, torch.ones_like(ln))
    levels = [t]
    while (levels[-1].shape[0] > 1 or levels[-1].shape[1] > 1) and (max_levels is None or len(levels) < max_levels):
        p = levels[-1]
        h, w = int(p.shape[0]), int(p.shape[1])
        h2, w2 = -(-h // 2), -(-w // 2)
        jj = torch.arange(h2, device=t.device)
        ii = torch.arange(w2, device=t.device)
        j0, j1 = (2 * jj) % h, (2 * jj + 1) % h
        i0, i1 = (2 * ii) % w, (2 * ii + 1) % w
        a = p[j0][:, i0] + p[j0][:, i1]
        b = p[j1][:, i0] + p[j1][:, i1]
        levels.append(0.25 * (a + b))
    dev = t.device
    width = torch.tensor([int(l.shape[1]) for l in levels], dtype=torch.int64, device=dev)
    height = torch.tensor([int(l.shape[0]) for l in levels], dtype=torch.int64, device=dev)
    sizes = width * height
    offset = torch.cumsum(sizes, 0) - sizes
    return MipPyramid(torch.cat([l.reshape(-1, 3) for l in levels]), width, height, offset)


def _bilinear_at_level(texels: torch.Tensor, width: torch.Tensor, height: torch.Tensor, offset: torch.Tensor,
                       uv: torch.Tensor, lev: torch.Tensor) -> torch.Tensor:
    """shading.md §5 at per-row level ``lev`` (int64 [m]) of a pyramid's flat ``texels``
    (:class:`MipPyramid` fields): float64 [m, 3]."""
    w, h, o = width[lev], height[lev], offset[lev]
    xi = uv[:, 0] * w - 0.5
    eta = (1.0 - uv[:, 1]) * h - 0.5
    i0f, j0f = torch.floor(xi), torch.floor(eta)
    fx = (xi - i0f)[:, None]
    fy = (eta - j0f)[:, None]
    i0 = torch.remainder(i0f.to(torch.int64), w)
    j0 = torch.remainder(j0f.to(torch.int64), h)
    i1 = torch.remainder(i0 + 1, w)
    j1 = torch.remainder(j0 + 1, h)
    t = texels
    return (((1 - fx) * (1 - fy)) * t[o + j0 * w + i0] + (fx * (1 - fy)) * t[o + j0 * w + i1]
            + ((1 - fx) * fy) * t[o + j1 * w + i0] + (fx * fy) * t[o + j1 * w + i1])


def _trilinear(texels: torch.Tensor, width: torch.Tensor, height: torch.Tensor, offset: torch.Tensor,
               uv: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    top = width.shape[0] - 1
    lam = torch.clamp(lam, 0.0, float(top))
    l0 = torch.floor(lam)
    f = (lam - l0)[:, None]
    l0i = l0.to(torch.int64)
    l1i = torch.clamp(l0i + 1, max=top)
    return ((1 - f) * _bilinear_at_level(texels, width, height, offset, uv, l0i)
            + f * _bilinear_at_level(texels, width, height, offset, uv, l1i))


def sample_trilinear(pyr: MipPyramid, uv: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """Trilinear lookup of the filtered vector m_bar: ``uv`` float64 [m, 2] transformed coordinates
    u', ``lam`` float64 [m] level in [0, L]. Returns float64 [m, 3] (length <= 1)."""
    return _trilinear(pyr.texels, pyr.width, pyr.height, pyr.offset, uv, lam)


def toksvig(length: torch.Tensor, s: float | torch.Tensor) -> torch.Tensor:
    """s' = len s / (len + s (1 - len)) (float64, ``length`` clamped to [0, 1]; ``s`` a number or a
    float64 0-d tensor); s' = s at len = 1, s' -> 0 as len -> 0; s' = 0 for s = 0."""
    ln = torch.clamp(length, 0.0, 1.0)
    den = ln + s * (1.0 - ln)
    return torch.where(den > 0, ln * s / torch.where(den > 0, den, torch.ones_like(den)), torch.zeros_like(ln))


def shading_cells(subs: np.ndarray, width: int, S: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Representatives and weights of the shading cells of one surface.

    Args:
        subs: int64 [n] the surface's covered shading subsamples, linear index j * (W S) + i
            (relight.render.scene.SurfaceData.subs, tile-major order).
        width: W (pixels); S: shading subsamples per pixel side; k: cells per pixel side (S % k == 0).

    Returns:
        (rep, count): int64 [n_cells] indices into ``subs`` of each cell's representative (its first
        covered subsample in row-major order within the cell), ascending; int64 [n_cells] the number
        of the surface's covered subsamples in that cell.
    """
    c = S // k
    j, i = subs // (width * S), subs % (width * S)
    key = (j // c) * (width * k) + (i // c)
    within = (j % c) * c + (i % c)
    order = np.lexsort((within, key))
    ks = key[order]
    first = np.ones(ks.size, bool)
    first[1:] = ks[1:] != ks[:-1]
    starts = np.flatnonzero(first)
    counts = np.diff(np.append(starts, ks.size))
    rep = order[starts]
    srt = np.argsort(rep, kind="stable")
    return rep[srt].astype(np.int64), counts[srt].astype(np.int64)


def uv_neighbours(subs: np.ndarray, width: int, S: int, su: int, uv: np.ndarray, uid: np.ndarray,
                  surface_id: int) -> tuple[np.ndarray, np.ndarray]:
    """The raw (u, v) of the right, left, up and down neighbour UV subsample of each shading
    subsample's UV subsample, and whether each exists (inside the buffer and of the same surface).

    Args:
        subs: int64 [n] shading subsamples (linear index j * (W S) + i).
        width, S, su: W, the shading rate and ssUV.
        uv: float32 [H su, W su, 2] the UV buffer; uid: [H su, W su] its surface ids.

    Returns:
        float32 [n, 4, 2] (right, left, up, down) and bool [n, 4]."""
    hu, wu = uid.shape
    j, i = subs // (width * S), subs % (width * S)
    ju, iu = j * su // S, i * su // S
    nb = np.zeros((subs.size, 4, 2), np.float32)
    ok = np.zeros((subs.size, 4), bool)
    for a, (di, dj) in enumerate(((1, 0), (-1, 0), (0, -1), (0, 1))):
        ii, jj = iu + di, ju + dj
        inside = (ii >= 0) & (ii < wu) & (jj >= 0) & (jj < hu)
        ic, jc = np.clip(ii, 0, wu - 1), np.clip(jj, 0, hu - 1)
        ok[:, a] = inside & (uid[jc, ic] == surface_id)
        nb[:, a] = np.where(ok[:, a, None], uv[jc, ic], 0.0)
    return nb, ok


def uv_transform_tensor(scale: tuple[float, float], rotation_deg: float, offset: tuple[float, float],
                        device: torch.device) -> torch.Tensor:
    """shading.md §4's transform as float64 [6] (a_u, a_v, cos theta, sin theta, o_u, o_v), the angle
    reduced exactly first (a tensor, so a compiled kernel does not specialise on its values)."""
    th = math.fmod(float(rotation_deg), 360.0) * math.pi / 180.0
    return torch.tensor([float(scale[0]), float(scale[1]), math.cos(th), math.sin(th), float(offset[0]),
                         float(offset[1])], dtype=torch.float64, device=device)


def _uv_prime(uv: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """u' = R(theta)(a * u) + o in float64 for ``uv`` [..., 2], T from :func:`uv_transform_tensor`."""
    u = uv.to(torch.float64)
    su = u[..., 0] * T[0]
    sv = u[..., 1] * T[1]
    return torch.stack([T[2] * su - T[3] * sv + T[4], T[3] * su + T[2] * sv + T[5]], dim=-1)


def _lambda(up: torch.Tensor, nbp: torch.Tensor, nb_ok: torch.Tensor, tex_w: int, tex_h: int, cell: float,
            top: int) -> torch.Tensor:
    d0 = (nbp[..., 0] - up[:, None, 0]) * float(tex_w)
    d1 = (nbp[..., 1] - up[:, None, 1]) * float(tex_h)
    ln = torch.sqrt(d0 * d0 + d1 * d1)  # [m, 4]: right, left, up, down
    ln = torch.where(nb_ok, ln, math.inf)
    dx = torch.minimum(ln[:, 0], ln[:, 1])
    dy = torch.minimum(ln[:, 2], ln[:, 3])
    dx = torch.where(torch.isinf(dx), 0.0, dx)
    dy = torch.where(torch.isinf(dy), 0.0, dy)
    fp = float(cell) * torch.maximum(dx, dy)
    lam = torch.where(fp > 0, torch.log2(torch.where(fp > 0, fp, 1.0)), 0.0)
    return torch.clamp(lam, 0.0, float(top))


def footprint_lambda(uv: torch.Tensor, nb: torch.Tensor, nb_ok: torch.Tensor, scale: tuple[float, float],
                     rotation_deg: float, offset: tuple[float, float], tex_w: int, tex_h: int, cell: float,
                     top: int) -> torch.Tensor:
    """lambda of every row: float64 [m] in [0, top].

    Args:
        uv: float32 [m, 2] the representative's raw (u, v); nb, nb_ok: :func:`uv_neighbours` rows.
        scale, rotation_deg, offset: the UV transform; tex_w, tex_h: level-0 size W_t, H_t.
        cell: the cell's side in UV subsamples, c * ssUV / S (c = S / k shading subsamples; a UV
            subsample spans S / ssUV of them); top: L."""
    T = uv_transform_tensor(scale, rotation_deg, offset, uv.device)
    return _lambda(_uv_prime(uv, T), _uv_prime(nb, T), nb_ok, tex_w, tex_h, cell, top)


def _normals(texels: torch.Tensor, width: torch.Tensor, height: torch.Tensor, offset: torch.Tensor,
             up: torch.Tensor, lam: torch.Tensor, Nh: torch.Tensor, Tp: torch.Tensor,
             T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    m = _trilinear(texels, width, height, offset, up, lam)
    ln = torch.sqrt(m[:, 0] * m[:, 0] + m[:, 1] * m[:, 1] + m[:, 2] * m[:, 2])
    finite = torch.isfinite(m).all(dim=-1) & torch.isfinite(ln)
    good = finite & (ln > 0)
    inv = torch.where(good, 1.0 / torch.where(good, ln, 1.0), 0.0)[:, None]
    mx0, my0 = m[:, 0:1] * inv, m[:, 1:2] * inv
    mz0 = torch.where(good[:, None], m[:, 2:3] * inv, 1.0)  # flat (0, 0, 1) where m_bar is 0 or not finite
    length = torch.where(good, torch.clamp(ln, max=1.0), torch.where(finite, 0.0, 1.0))
    c, s = T[2], T[3]
    mx = mx0 * c + my0 * s  # §8 step 2: rotate by -theta
    my = -mx0 * s + my0 * c
    Nd, Td = Nh.to(torch.float64), Tp.to(torch.float64)
    B = torch.linalg.cross(Nd, Td, dim=-1)
    n = mx * Td + my * B + mz0 * Nd
    nl = torch.sqrt((n * n).sum(-1, keepdim=True))
    ok = torch.isfinite(n).all(dim=-1, keepdim=True) & (nl > 0)
    n = torch.where(ok, n / torch.where(ok, nl, 1.0), Nd)
    return n.to(torch.float32), length


def prefiltered_normals(pyr: MipPyramid, uv: torch.Tensor, lam: torch.Tensor | None, Nh: torch.Tensor,
                        Tp: torch.Tensor, scale: tuple[float, float], rotation_deg: float,
                        offset: tuple[float, float]) -> tuple[torch.Tensor, torch.Tensor]:
    """Perturbed normals from the filtered vector (shading.md §8 with m = m_bar).

    Args:
        pyr: the map's pyramid; uv: float32 [m, 2] raw (u, v); lam: float64 [m] levels, or None
            for level 0 (the plain §5 bilinear lookup); Nh, Tp: float32 [m, 3] frame.

    Returns:
        (n float32 [m, 3] unit, length float64 [m] = min(1, |m_bar|)). A zero or non-finite m_bar
        gives the flat m = (0, 0, 1) as §8 step 1; its length is 0 for a zero m_bar (Toksvig's limit:
        s' = 0) and 1 for a non-finite one (s unchanged)."""
    T = uv_transform_tensor(scale, rotation_deg, offset, uv.device)
    up = _uv_prime(uv, T)
    if lam is None:
        lam = torch.zeros(up.shape[0], dtype=torch.float64, device=up.device)
    return _normals(pyr.texels, pyr.width, pyr.height, pyr.offset, up, lam, Nh, Tp, T)


def prefilter_rows(texels: torch.Tensor, width: torch.Tensor, height: torch.Tensor, offset: torch.Tensor,
                   uv: torch.Tensor, nb: torch.Tensor, nb_ok: torch.Tensor, T: torch.Tensor, Nh: torch.Tensor,
                   Tp: torch.Tensor, shininess: torch.Tensor, tex_w: int, tex_h: int,
                   cell: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The whole per-row prefiltered lookup in one function (what the renderer calls, compiled or
    not): footprint (:func:`footprint_lambda`), trilinear lookup and normal
    (:func:`prefiltered_normals`) and Toksvig's s' (:func:`toksvig`), u' computed once.

    Args: the pyramid's fields (:class:`MipPyramid`); uv float32 [m, 2], nb [m, 4, 2], nb_ok [m, 4];
    T: :func:`uv_transform_tensor`; Nh, Tp float32 [m, 3]; shininess: float64 0-d s; tex_w, tex_h:
    level 0's size; cell: as for :func:`footprint_lambda`.

    Returns (n float32 [m, 3], s' float32 [m, 1])."""
    up = _uv_prime(uv, T)
    lam = _lambda(up, _uv_prime(nb, T), nb_ok, tex_w, tex_h, cell, width.shape[0] - 1)
    n, length = _normals(texels, width, height, offset, up, lam, Nh, Tp, T)
    return n, toksvig(length, shininess).to(torch.float32)[:, None]


def bilinear_rows(texels: torch.Tensor, width: torch.Tensor, height: torch.Tensor, offset: torch.Tensor,
                  uv: torch.Tensor, T: torch.Tensor, Nh: torch.Tensor, Tp: torch.Tensor) -> torch.Tensor:
    """shading.md §5 and §8 without prefiltering (spec/analytic.md §6.5) for shading cells, with the
    UV transform as a tensor (so a compiled kernel serves every Look): the perturbed normal float32
    [m, 3] from the bilinear lookup at level 0 of a :func:`mip_pyramid` (``levels=1`` suffices).
    The same normal as relight.render.shading.perturb_normals, computed in float64."""
    up = _uv_prime(uv, T)
    lam = torch.zeros_like(up[:, 0])
    return _normals(texels, width, height, offset, up, lam, Nh, Tp, T)[0]
