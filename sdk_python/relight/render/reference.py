"""The slow, obvious reference: spec/shading.md evaluated literally in float64 numpy.

One shading subsample at a time (§2), one light at a time, that light's samples as a float64
vector; the BRDF exactly as written in §10-§11 (stable form), colours per channel. It shares no
shading code with the fast path (:mod:`relight.render.shading`): its texture decoding (§6, §7),
filtering (§5), frame (§3), perturbation (§8), light set-up (§9) and visibility addressing
(bundle.md §9.6) are written out again here. Only the bundle and look readers are shared.

It is meant for tiny bundles (tests): a 24 x 32 room at 2 x 2 with two lights takes seconds.
"""

from __future__ import annotations

import math
import os

import numpy as np

from relight.energy import specular_albedo
from relight.errors import Location, RelightError
from relight.look import ResolvedLook, SurfaceLook, load_look, resolve_look
from relight.maps import map_samples
from relight.model import PAGE_LIT, PAGE_OCCLUDED
from relight.reader import Bundle

from .scene import MemoryBundle, as_bundle

__all__ = ["reference_render", "reference_direct", "decode_normal_map_f64", "height_map_normals_f64", "texture_f64"]

_DIST_REL = 1e-12  # §11 / §15.3


def decode_normal_map_f64(px: np.ndarray) -> np.ndarray:
    """§6: texel codes [H, W, 3] (uint8, uint16 or float) -> float64 unit vectors [H, W, 3]."""
    c = px
    if c.dtype == np.uint8:
        v = np.clip((c.astype(np.float64) - 128.0) / 127.0, -1.0, 1.0)
    elif c.dtype == np.uint16:
        v = np.clip((c.astype(np.float64) - 32768.0) / 32767.0, -1.0, 1.0)
    else:
        v = c.astype(np.float64)
    out = np.empty(v.shape)
    for j in range(v.shape[0]):
        for i in range(v.shape[1]):
            t = v[j, i]
            ln = math.sqrt(float(t @ t)) if np.isfinite(t).all() else float("nan")
            out[j, i] = t / ln if (math.isfinite(ln) and ln > 0) else (0.0, 0.0, 1.0)
    return out


def height_map_normals_f64(z: np.ndarray, k: float) -> np.ndarray:
    """§7: heights [H, W] (8-bit c/255, 16-bit c/65535, float as is) -> float64 unit tangent-space
    normals by central differences in texel units, wrapped."""
    if z.dtype == np.uint8:
        Z = z.astype(np.float64) / 255.0
    elif z.dtype == np.uint16:
        Z = z.astype(np.float64) / 65535.0
    else:
        Z = z.astype(np.float64)
    ht, wt = Z.shape
    out = np.empty((ht, wt, 3))
    for j in range(ht):
        for i in range(wt):
            dzdx = (Z[j, (i + 1) % wt] - Z[j, (i - 1) % wt]) / 2.0
            dzdy = (Z[(j - 1) % ht, i] - Z[(j + 1) % ht, i]) / 2.0
            t = np.array([-k * dzdx, -k * dzdy, 1.0])
            ln = math.sqrt(float(t @ t)) if np.isfinite(t).all() else float("nan")
            out[j, i] = t / ln if (math.isfinite(ln) and ln > 0) else (0.0, 0.0, 1.0)  # §7: non-finite -> flat
    return out


def texture_f64(tex: np.ndarray, u: float, v: float) -> np.ndarray:
    """§5: bilinear between texel centres, repeat wrap, at u' = (u, v). tex float64 [Ht, Wt, 3]."""
    ht, wt = tex.shape[:2]
    alpha, beta = u * wt, (1.0 - v) * ht
    xi, eta = alpha - 0.5, beta - 0.5
    i0, j0 = math.floor(xi), math.floor(eta)
    dx, dy = xi - i0, eta - j0

    def t(i: int, j: int) -> np.ndarray:
        return tex[j % ht, i % wt]  # Python's % is the non-negative remainder

    return ((1 - dx) * (1 - dy) * t(i0, j0) + dx * (1 - dy) * t(i0 + 1, j0)
            + (1 - dx) * dy * t(i0, j0 + 1) + dx * dy * t(i0 + 1, j0 + 1))


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / math.sqrt(float(v @ v))


class _Lights:
    """§9 per light, float64: area, n_l, camera-relative samples y, radiance with multipliers."""

    def __init__(self, bundle, look: ResolvedLook) -> None:
        man = bundle.manifest
        c = np.asarray(man.camera.position, np.float64)
        self.items = []
        for l in man.lights:
            M = np.asarray(l.transform, np.float64)
            M3 = M[:3, :3]
            s_l = np.linalg.det(M3) ** (1.0 / 3.0)
            A = math.pi * (l.radius * s_l) ** 2 if l.shape == "disk" else (l.width * s_l) * (l.height * s_l)
            n_l = _normalize(M3 @ np.array([0.0, 0.0, -1.0]))
            pts = np.array([M @ np.array([a, b, 0.0, 1.0]) for a, b in np.asarray(l.samples, np.float64)])
            y = pts[:, :3] - c
            Le = np.array(l.color, np.float64) * l.intensity * 2.0 ** l.exposure
            if l.normalize:
                Le = Le / A
            ll = look.lights.get(l.name)
            if ll is not None:
                Le = Le * np.array(ll.color_multiplier, np.float64) * ll.intensity_multiplier
            vis = bundle.visibility(l.index)
            self.items.append((l, A, n_l, y, Le, vis))


def _bits(vis, n: int, gx: int, gy: int, P: int) -> np.ndarray:
    """bundle.md §9.6: the visibility bits of geometry subsample (gx, gy), bool [n]."""
    px, py = gx // P, gy // P
    cls = int(vis.page_class[py, px])
    if cls == PAGE_OCCLUDED:
        return np.zeros(n, bool)
    if cls == PAGE_LIT:
        return np.ones(n, bool)
    q = int(vis.page_index[py, px])
    words = vis.pool[q, gy - py * P, gx - px * P]  # pool row q P + (y - py P), column x - px P
    return np.array([(int(words[k // 32]) >> (k % 32)) & 1 == 1 for k in range(n)])


def _load_maps(bundle, look: ResolvedLook) -> dict[str, np.ndarray | None]:
    out: dict[str, np.ndarray | None] = {}
    for name, sl in look.surfaces.items():
        path = sl.normal_map or sl.height_map
        if not path:
            out[name] = None
            continue
        where = Location(file=path, pointer=f"/surfaces/{name}")
        try:
            if sl.in_bundle:
                data = bundle.read_file(path)
            else:
                with open(path, "rb") as f:
                    data = f.read()
        except (FileNotFoundError, KeyError, OSError):
            if sl.in_bundle:
                raise RelightError("RB-PKG-002", Location(file=path), path=path)
            raise RelightError("RB-LOOK-003", where, path=path, detail="does not exist")
        try:  # the stored samples §6.1 (PNG) and §6-§7 (EXR channel choice) name
            px = map_samples(data, path, "normal" if sl.normal_map else "height")
        except Exception as e:
            raise RelightError("RB-LOOK-003", where, path=path, detail=f"does not decode: {e}")
        out[name] = (decode_normal_map_f64(px) if sl.normal_map else height_map_normals_f64(px, sl.height_scale))
    return out


def _shade_subsample(x: np.ndarray, N: np.ndarray, T: np.ndarray, uv: np.ndarray, sl: SurfaceLook,
                     tex: np.ndarray | None, lights: _Lights, gx: int, gy: int, P: int) -> np.ndarray:
    """L_o of one covered shading subsample (§3-§11), float64 RGB."""
    Nh = _normalize(N)  # §3
    Tp = _normalize(T - (Nh @ T) * Nh)
    B = np.cross(Nh, Tp)
    if tex is None:  # §8
        n = Nh
    else:
        th = math.fmod(float(sl.uv_rotation_deg), 360.0) * math.pi / 180.0  # shading.md §4
        a = np.array(sl.uv_scale, np.float64)
        o = np.array(sl.uv_offset, np.float64)
        R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        up = R @ (a * uv) + o  # §4
        m = texture_f64(tex, float(up[0]), float(up[1]))
        ln = math.sqrt(float(m @ m)) if np.isfinite(m).all() else float("nan")
        m = m / ln if (math.isfinite(ln) and ln > 0) else np.array([0.0, 0.0, 1.0])
        mx = m[0] * math.cos(th) + m[1] * math.sin(th)
        my = -m[0] * math.sin(th) + m[1] * math.cos(th)
        nn = mx * Tp + my * B + m[2] * Nh
        ln = math.sqrt(float(nn @ nn)) if np.isfinite(nn).all() else float("nan")
        n = nn / ln if (math.isfinite(ln) and ln > 0) else Nh
    mat = sl.material
    rho = np.array(mat.base_color, np.float64)
    r, R0, s = float(mat.reflectivity), float(mat.r0), float(mat.shininess)
    xlen = math.sqrt(float(x @ x))
    if xlen == 0:
        return np.zeros(3)  # §11: a subsample at the camera position has no w_o and contributes 0
    wo = -x / xlen
    nwo = float(n @ wo)
    # §10.2: a compensated diffuse weight 1 - E_spec(n.w_o) (relight.energy's table, as the runtimes)
    e_spec = float(specular_albedo(s, nwo, R0)) if mat.energy_compensation else None
    Lo = np.zeros(3)
    for light, A, n_l, y, Le, vis in lights.items:
        V = _bits(vis, light.num_samples, gx, gy, P)
        if not V.any():
            continue  # §15.7: an occluded page skips the light
        d = y - x  # [N, 3], all samples of this light
        dist = np.sqrt((d * d).sum(-1))
        ylen = np.sqrt((y * y).sum(-1))
        with np.errstate(divide="ignore", invalid="ignore"):
            wi = d / dist[:, None]
        cos_i = wi @ n
        cos_N = wi @ Nh
        cos_l = -(wi @ n_l)
        chi = V & (dist > 0) & (dist >= _DIST_REL * np.maximum(xlen, ylen)) & (cos_i > 0) & (cos_N > 0) & (cos_l > 0)
        k = np.nonzero(chi)[0]
        if k.size == 0:
            continue
        wi, cos_i, cos_l, dist = wi[k], cos_i[k], cos_l[k], dist[k]
        h = wi + wo  # §15.4: h only after the conditions hold
        h = h / np.sqrt((h * h).sum(-1))[:, None]
        F = R0 + (1.0 - R0) * (1.0 - np.maximum(0.0, (h * wi).sum(-1))) ** 5  # Schlick
        nh = h @ n
        with np.errstate(divide="ignore", invalid="ignore"):  # §15.5: exp(s log(n.h)), 0 for n.h <= 0
            D = (s + 2.0) / (2.0 * math.pi) * np.where(nh > 0, np.exp(s * np.log(np.where(nh > 0, nh, 1.0))), 0.0)
        if nwo > 0:  # stable form of f_spec cos_i (§11)
            woh = h @ wo
            g = np.minimum(np.minimum(1.0 / (4.0 * nwo), nh / (2.0 * woh)), nh * cos_i / (2.0 * woh * nwo))
            fspec_cos = F * D * g
        else:
            fspec_cos = np.zeros_like(F)
        F_diff = F if e_spec is None else np.full_like(F, e_spec)
        f_cos = (r * (fspec_cos[:, None] + (1.0 - F_diff)[:, None] * rho[None, :] / math.pi * cos_i[:, None])
                 + (1.0 - r) * rho[None, :] / math.pi * cos_i[:, None])  # [k, 3]
        Lo += A / light.num_samples * (Le[None, :] * f_cos * (cos_l / (dist * dist))[:, None]).sum(0)
    return Lo


def reference_direct(bundle: Bundle | MemoryBundle, look: ResolvedLook) -> np.ndarray:
    """D(look) of §12, float64 [H, W, 3]."""
    man = bundle.manifest
    W, H, sg, su, P = man.width, man.height, man.ss_geometry, man.ss_uv, man.page_size
    S = max(sg, su)
    geo, uvb = bundle.geometry(), bundle.uv()
    lights = _Lights(bundle, look)
    maps = _load_maps(bundle, look)
    by_id = {s.surface_id: s for s in man.surfaces}
    D = np.zeros((H, W, 3))
    for j in range(H * S):
        for i in range(W * S):
            gx, gy = i * sg // S, j * sg // S
            ux, uy = i * su // S, j * su // S
            gid, uid = int(geo.surface_id[gy, gx]), int(uvb.surface_id[uy, ux])
            if gid == 0 or gid != uid:
                continue  # uncovered: L_o = 0
            surf = by_id[gid]
            sl = look.surfaces[surf.name]
            Lo = _shade_subsample(geo.P[gy, gx].astype(np.float64), geo.N[gy, gx].astype(np.float64),
                                  geo.T[gy, gx].astype(np.float64), uvb.uv[uy, ux].astype(np.float64),
                                  sl, maps[surf.name], lights, gx, gy, P)
            D[j // S, i // S] += Lo / (S * S)
    return D


def reference_render(bundle, look: ResolvedLook | dict | str | os.PathLike | None = None, mode: str = "direct",
                     *, base_dir: str | os.PathLike | None = None) -> np.ndarray:
    """The image of §13, float64 [H, W, 3]. ``bundle``: opened bundle, path or BundleData;
    ``look``: as :meth:`relight.render.Renderer.resolve` (None = the base look)."""
    b = as_bundle(bundle)
    man = b.manifest
    base = resolve_look(b.base_look if b.base_look is not None else {"relightLook": "1.0"}, man, None,
                               "bundle.usda#baseLook")
    if look is None:
        rl = base
    elif isinstance(look, ResolvedLook):
        rl = look
    elif isinstance(look, dict):
        rl = resolve_look(look, man, str(base_dir or os.getcwd()), "<look>")
    else:
        rl = load_look(look, man)
    D = reference_direct(b, rl)
    if mode == "direct":
        return D
    if mode != "delta":
        raise ValueError(f"mode {mode!r} is not one of 'direct', 'delta'")
    beauty = b.beauty()
    if beauty is None or b.base_look is None:
        raise ValueError("mode 'delta' needs a beauty image and a base look")
    return beauty.astype(np.float64) + (D - reference_direct(b, base))
