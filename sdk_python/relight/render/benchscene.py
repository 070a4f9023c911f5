"""Benchmark scenes: the synthetic room of :func:`relight.synthetic.make_room` at sizes and sample
counts where make_room's numpy shadow rays would take too long (it casts ~4 M rays/s on one core).

G-buffers, camera, lights (with their stratified samples) and maps come from make_room itself; only
the shadow rays are cast again, vectorised in torch (float64) on the chosen device. In the flat room
(``curved=False``) the room's walls, floor and ceiling cannot block a segment between two points
inside the room's box, and every shadow-ray origin (surface point + SHADOW_RAY_OFFSET * normal) and
every light sample lies strictly inside it, so the one occluder that matters is the cabinet; the
test is make_room's own slab test (``_hit_box``: t_near <= t_far, t_far > 0, t_near < 1). The
tests check these bits against make_room's on small rooms.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch
from tqdm import tqdm

from relight.model import BundleData, Light, LightVisibility
from relight.synthetic import CABINET_MAX, CABINET_MIN, SHADOW_RAY_OFFSET, make_room
from relight.visibility import PageBuilder

__all__ = ["room_lights", "room_scene", "cabinet_visibility"]

#: The last make_room G-buffers (sweeps over sample counts reuse them; only the samples change).
_BASE: dict = {}


def room_lights(disc_samples: int, window_samples: int, seed: int) -> list[Light]:
    """The room's CeilingLight (disc) and Window (rect) with the given sample counts (0 = absent),
    exactly as make_room(samples=n, rect_light=True, seed=seed) draws them; re-indexed 0..L-1."""
    out = []
    if disc_samples:
        out.append(make_room(width=1, height=1, samples=disc_samples, rect_light=False, seed=seed, with_beauty=False).lights[0])
    if window_samples:
        out.append(make_room(width=1, height=1, samples=window_samples, rect_light=True, seed=seed, with_beauty=False).lights[1])
    return [replace(l, index=i) for i, l in enumerate(out)]


def _pack(bits: torch.Tensor) -> torch.Tensor:
    """bool [m, N] -> int64 [m, ceil(N/32)] holding the uint32 words (bit k%32 of word k//32)."""
    m, n = bits.shape
    k = (n + 31) // 32
    padded = torch.zeros(m, k * 32, dtype=torch.int64, device=bits.device)
    padded[:, :n] = bits.to(torch.int64)
    w = torch.bitwise_left_shift(torch.ones(32, dtype=torch.int64, device=bits.device), torch.arange(32, device=bits.device))
    return (padded.view(m, k, 32) * w).sum(-1)


def cabinet_visibility(P: np.ndarray, N: np.ndarray, covered: np.ndarray, camera_pos: np.ndarray, light: Light,
                       page_size: int, device: torch.device, pairs_per_chunk: int = 1 << 18,
                       progress: bool = False) -> LightVisibility:
    """Paged visibility of one light in the flat synthetic room (module docstring).

    P, N: float32 [Hg, Wg, 3] camera-relative positions and normals; covered: bool [Hg, Wg].
    Returns the light's LightVisibility, classified page by page (relight.visibility.PageBuilder)."""
    hg, wg = covered.shape
    p = page_size
    pages = (-(-wg // p), -(-hg // p))
    builder = PageBuilder(light.num_samples, pages, p)
    n = light.num_samples
    ab = np.asarray(light.samples, np.float64)
    y = (light.transform @ np.c_[ab, np.zeros(n), np.ones(n)].T).T[:, :3]
    yt = torch.tensor(y, dtype=torch.float64, device=device)
    lo = [float(v) for v in CABINET_MIN]
    hi = [float(v) for v in CABINET_MAX]
    c = torch.tensor(np.asarray(camera_pos, np.float64), device=device)
    kc = max(1, min(n, pairs_per_chunk))
    mc = max(1, pairs_per_chunk // kc)
    rows = range(pages[1])
    for py in tqdm(rows, desc=f"visibility {light.name}", unit="page row", disable=not progress, leave=False):
        r0, r1 = py * p, min(hg, (py + 1) * p)
        cov = covered[r0:r1]
        idx = np.nonzero(cov.ravel())[0]
        words = np.zeros(((r1 - r0) * wg, light.num_words), np.uint32)
        if idx.size:
            Pb = torch.from_numpy(np.ascontiguousarray(P[r0:r1].reshape(-1, 3)[idx])).to(device, torch.float64)
            Nb = torch.from_numpy(np.ascontiguousarray(N[r0:r1].reshape(-1, 3)[idx])).to(device, torch.float64)
            o = Pb + c + SHADOW_RAY_OFFSET * Nb
            packed = torch.empty(idx.size, light.num_words, dtype=torch.int64, device=device)
            for a in range(0, idx.size, mc):
                oo = o[a:a + mc, None, :]
                vis = torch.empty(oo.shape[0], n, dtype=torch.bool, device=device)
                for b in range(0, n, kc):
                    tn = tf = None
                    for ax in range(3):  # make_room's slab test, one axis at a time ([m, k] arrays)
                        o_a = oo[:, :, ax]
                        inv = 1.0 / (yt[None, b:b + kc, ax] - o_a)
                        t1 = (lo[ax] - o_a) * inv
                        t2 = (hi[ax] - o_a) * inv
                        # fmax/fmin skip NaN (0 * inf of a ray parallel to a slab, on its plane),
                        # as make_room's nan_to_num(-inf / +inf) does
                        a_n, a_f = torch.minimum(t1, t2), torch.maximum(t1, t2)
                        tn = a_n if tn is None else torch.fmax(tn, a_n)
                        tf = a_f if tf is None else torch.fmin(tf, a_f)
                    vis[:, b:b + kc] = ~((tn <= tf) & (tf > 0.0) & (tn < 1.0))
                packed[a:a + mc] = _pack(vis)
            words[idx] = packed.cpu().numpy().astype(np.uint32)
        words = words.reshape(r1 - r0, wg, -1)
        for px in range(pages[0]):
            cs = slice(px * p, (px + 1) * p)
            builder.add_page(px, py, words[:, cs], cov[:, cs])
    return builder.finish()


def room_scene(width: int, height: int, ss: int, disc_samples: int, window_samples: int, seed: int = 0,
               page_size: int = 64, device: str | torch.device = "cpu", progress: bool = False,
               ss_uv: int | None = None) -> BundleData:
    """The flat synthetic room at W x H pixels, ss x ss supersampling (geometry; UV too unless
    ``ss_uv`` is given, which must divide or be a multiple of ``ss``), with the disc
    light (``disc_samples``, 0 = none) and the window (``window_samples``, 0 = none). Direct mode
    only (no beauty, no base look): the walls keep their default tile normal map."""
    if disc_samples < 0 or window_samples < 0 or disc_samples + window_samples == 0:
        raise ValueError("need at least one light with samples >= 1")
    dev = torch.device(device)
    su = ss if ss_uv is None else int(ss_uv)
    key = (width, height, ss, su, page_size)
    if _BASE.get("key") != key:  # the G-buffers do not depend on the samples: keep the last ones
        _BASE.clear()
        _BASE["key"] = key
        _BASE["data"] = make_room(width=width, height=height, ss_geometry=ss, ss_uv=su, samples=1,
                                  page_size=page_size, rect_light=True, seed=0, with_beauty=False)
    base = _BASE["data"]
    lights = room_lights(disc_samples, window_samples, seed)
    g = base.geometry
    cov = g.surface_id != 0
    vis = [cabinet_visibility(g.P, g.N, cov, base.camera.position, l, page_size, dev, progress=progress) for l in lights]
    return replace(base, lights=lights, visibility=vis)
