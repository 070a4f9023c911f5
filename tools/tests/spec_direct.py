"""A straightforward float64 numpy evaluator of spec/shading.md's direct estimator, for tests only.

Written from the spec text, independent of the SDK's renderers: it reads the bundle's parts through
the bundle layer (``relight.open_bundle``), decodes maps with ``relight.maps`` and does everything
else itself (coverage, page lookup of §9.6, tangent frame, UV transform, bilinear repeat filtering,
perturbed normal, BRDF in the stable form, the estimator's conditions, box resolve). Slow and
obvious on purpose.
"""

from __future__ import annotations

import math

import numpy as np

from relight.look import ResolvedLook, resolve_look
from relight.maps import load_height_map, load_normal_map
from relight.model import NO_PAGE, PAGE_LIT, PAGE_MIXED

__all__ = ["direct_image", "brdf_cos", "texture_bilinear", "perturbed_normal", "light_terms", "visible_bits", "CHUNK"]

#: shading subsamples per vectorised chunk (x samples of a light): keeps temporaries ~100 MB
CHUNK = 4096


def texture_bilinear(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """shading.md §5: tex float [Ht, Wt, C], (u', v') float64 [n] -> float64 [n, C]."""
    ht, wt = tex.shape[:2]
    xi = u * wt - 0.5
    eta = (1.0 - v) * ht - 0.5
    i0 = np.floor(xi)
    j0 = np.floor(eta)
    dx = (xi - i0)[:, None]
    dy = (eta - j0)[:, None]
    i0 = i0.astype(np.int64)
    j0 = j0.astype(np.int64)
    t = tex.astype(np.float64)

    def at(i, j):
        return t[np.mod(j, ht), np.mod(i, wt)]

    return ((1 - dx) * (1 - dy) * at(i0, j0) + dx * (1 - dy) * at(i0 + 1, j0)
            + (1 - dx) * dy * at(i0, j0 + 1) + dx * dy * at(i0 + 1, j0 + 1))


def brdf_cos(n, Nhat, wo, wi, rho, r, r0, s):
    """f * cos_i per shading.md §10-§11 (stable form) with the receiver conditions.

    n, Nhat, wo: float64 [m, 3]; wi: [m, k, 3]; rho [m, 3]; r, r0, s: [m]. Returns [m, k, 3] and the
    boolean mask [m, k] of (cos_i > 0) & (Nhat . wi > 0)."""
    cos_i = np.einsum("mc,mkc->mk", n, wi)
    ok = (cos_i > 0) & (np.einsum("mc,mkc->mk", Nhat, wi) > 0)
    h = wi + wo[:, None, :]
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    hwi = (h * wi).sum(-1)
    nh = np.einsum("mc,mkc->mk", n, h)
    woh = np.einsum("mc,mkc->mk", wo, h)
    nwo = (n * wo).sum(-1)[:, None]
    F = r0[:, None] + (1 - r0[:, None]) * (1 - np.maximum(0.0, hwi)) ** 5
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        powv = np.where(nh > 0, np.exp(s[:, None] * np.log(np.where(nh > 0, nh, 1.0))), 0.0)
        D = (s[:, None] + 2) / (2 * math.pi) * powv
        g = np.minimum(np.minimum(1 / (4 * nwo), nh / (2 * woh)), nh * cos_i / (2 * woh * nwo))
        spec_cos = np.where(nwo > 0, F * D * g, 0.0)
    spec_cos = np.where(ok, spec_cos, 0.0)
    diff = np.where(ok, cos_i / math.pi * (r[:, None] * (1 - F) + (1 - r[:, None])), 0.0)
    out = r[:, None, None] * spec_cos[..., None] + diff[..., None] * rho[:, None, :]
    return out, ok


def light_terms(light, c: np.ndarray, look_light=None):
    """(y [N, 3] camera-relative, n_l [3], A, L_e [3]) per shading.md §9."""
    M = np.asarray(light.transform, np.float64)
    M3 = M[:3, :3]
    s = np.cbrt(np.linalg.det(M3))
    A = math.pi * (light.radius * s) ** 2 if light.shape == "disk" else light.width * s * light.height * s
    n_l = M3 @ np.array([0.0, 0.0, -1.0])
    n_l /= np.linalg.norm(n_l)
    k = light.samples.shape[0]
    y = (M @ np.c_[light.samples, np.zeros(k), np.ones(k)].T).T[:, :3] - c
    le = np.asarray(light.color, np.float64) * light.intensity * 2.0 ** light.exposure
    if light.normalize:
        le = le / A
    if look_light is not None:
        le = le * np.asarray(look_light.color_multiplier, np.float64) * look_light.intensity_multiplier
    return y, n_l, A, le


def visible_bits(vis, gi: np.ndarray, gj: np.ndarray, n: int, P: int) -> np.ndarray:
    """bundle.md §9.6: bits bool [m, n] of geometry subsamples (row gi, column gj)."""
    py, px = gi // P, gj // P
    cls = vis.page_class[py, px]
    out = np.zeros((gi.size, n), dtype=bool)
    out[cls == PAGE_LIT] = True
    mixed = np.nonzero(cls == PAGE_MIXED)[0]
    if mixed.size:
        q = vis.page_index[py[mixed], px[mixed]]
        assert (q != NO_PAGE).all()
        words = vis.pool[q, gi[mixed] - py[mixed] * P, gj[mixed] - px[mixed] * P]  # [m, K]
        k = np.arange(n)
        out[mixed] = ((words[:, k // 32] >> (k % 32).astype(np.uint32)) & 1).astype(bool)
    return out


def perturbed_normal(Nh: np.ndarray, T: np.ndarray, uv: np.ndarray, tex: np.ndarray, uv_scale=(1.0, 1.0),
                     rotation_deg: float = 0.0, offset=(0.0, 0.0)) -> np.ndarray:
    """shading.md §3, §4, §8: unit Nh, tangent T, uv float64 [m, 2], texels [Ht, Wt, 3] -> n [m, 3]."""
    th = math.radians(rotation_deg)
    Tp = T - (Nh * T).sum(-1, keepdims=True) * Nh
    Tp = Tp / np.linalg.norm(Tp, axis=-1, keepdims=True)
    B = np.cross(Nh, Tp)
    au, av = uv[:, 0] * uv_scale[0], uv[:, 1] * uv_scale[1]
    up = math.cos(th) * au - math.sin(th) * av + offset[0]
    vp = math.sin(th) * au + math.cos(th) * av + offset[1]
    mm = texture_bilinear(tex, up, vp)
    ln = np.linalg.norm(mm, axis=-1, keepdims=True)
    good = np.isfinite(ln) & (ln > 0)
    mm = np.where(good, mm / np.where(good, ln, 1), np.array([0.0, 0.0, 1.0]))
    mx = mm[:, 0] * math.cos(th) + mm[:, 1] * math.sin(th)
    my = -mm[:, 0] * math.sin(th) + mm[:, 1] * math.cos(th)
    nn = mx[:, None] * Tp + my[:, None] * B + mm[:, 2:3] * Nh
    ln = np.linalg.norm(nn, axis=-1, keepdims=True)
    good = np.isfinite(ln) & (ln > 0)
    return np.where(good, nn / np.where(good, ln, 1), Nh)


def _surface_texels(bundle, sl, read_file) -> np.ndarray | None:
    path = sl.normal_map or sl.height_map
    if not path:
        return None
    data = bundle.read_file(path) if sl.in_bundle else read_file(path)
    if sl.normal_map:
        return load_normal_map(data, path)
    return load_height_map(data, path, sl.height_scale)


def direct_image(bundle, look: ResolvedLook | dict | None = None, look_dir: str | None = None) -> np.ndarray:
    """The resolved direct image D (shading.md §12), float64 [H, W, 3], for a Look (ResolvedLook, a
    look dict resolved against ``look_dir``, or None = the bundle's default materials)."""
    m = bundle.manifest
    if look is None or isinstance(look, dict):
        look = resolve_look(look or {"relightLook": "1.0"}, m, look_dir, "<test look>")

    def read_file(p):
        with open(p, "rb") as f:
            return f.read()

    g, u = bundle.geometry(), bundle.uv()
    W, H = m.resolution
    sg, su, P = m.ss_geometry, m.ss_uv, m.page_size
    S = max(sg, su)
    c = m.camera.position
    jj, ii = np.meshgrid(np.arange(W * S), np.arange(H * S))
    ii, jj = ii.ravel(), jj.ravel()
    gi, gj = ii * sg // S, jj * sg // S
    ui, uj = ii * su // S, jj * su // S
    sid = g.surface_id[gi, gj].astype(np.int64)
    covered = (sid != 0) & (sid == u.surface_id[ui, uj])
    Lo = np.zeros((ii.size, 3))
    surfaces = {s.surface_id: s for s in m.surfaces}
    lights = [(l, vis, *light_terms(l, c, look.lights.get(l.name)))
              for l, vis in ((l, bundle.visibility(l.index)) for l in m.lights)]
    for sid_v, srf in surfaces.items():
        sl = look.surfaces[srf.name]
        idx = np.nonzero(covered & (sid == sid_v))[0]
        if idx.size == 0:
            continue
        tex = _surface_texels(bundle, sl, read_file)
        mat = sl.material
        for a in range(0, idx.size, CHUNK):
            e = idx[a:a + CHUNK]
            x = g.P[gi[e], gj[e]].astype(np.float64)
            N = g.N[gi[e], gj[e]].astype(np.float64)
            T = g.T[gi[e], gj[e]].astype(np.float64)
            Nh = N / np.linalg.norm(N, axis=-1, keepdims=True)
            n = Nh if tex is None else perturbed_normal(Nh, T, u.uv[ui[e], uj[e]].astype(np.float64), tex,
                                                        sl.uv_scale, sl.uv_rotation_deg, sl.uv_offset)
            wo = -x / np.linalg.norm(x, axis=-1, keepdims=True)
            k_m = e.size
            rho = np.broadcast_to(np.asarray(mat.base_color, np.float64), (k_m, 3))
            r = np.full(k_m, mat.reflectivity)
            r0 = np.full(k_m, mat.r0)
            s = np.full(k_m, mat.shininess)
            for light, vis, y, n_l, A, le in lights:
                V = visible_bits(vis, gi[e], gj[e], light.num_samples, P)
                d = y[None, :, :] - x[:, None, :]
                dist = np.linalg.norm(d, axis=-1)
                scale = np.maximum(np.linalg.norm(x, axis=-1)[:, None], np.linalg.norm(y, axis=-1)[None, :])
                far = (dist > 0) & (dist >= 1e-12 * scale)
                wi = d / np.where(far, dist, 1.0)[..., None]
                cos_l = -(wi @ n_l)
                fc, ok = brdf_cos(n, Nh, wo, wi, rho, r, r0, s)
                chi = V & ok & (cos_l > 0) & far
                w = np.where(chi, cos_l / np.where(far, dist, 1.0) ** 2, 0.0)
                Lo[e] += (A / light.num_samples) * (np.where(chi[..., None], fc, 0.0) * w[..., None]).sum(1) * le
    return Lo.reshape(H, S, W, S, 3).mean(axis=(1, 3))
