"""The spec's shading model as a Mitsuba 3 BSDF (``<bsdf type="relight">``), written from spec/shading.md.

Mitsuba's conventions differ from the spec's names: Mitsuba's ``si.wi`` (towards the camera or the
previous path vertex) is the spec's :math:`w_o`, and the direction Mitsuba evaluates or samples
(``wo``) is the spec's :math:`w_i` (towards the light). Mitsuba's ``eval`` returns the BRDF times
the cosine, so this plugin returns :math:`f\\,\\cos_i` with :math:`\\cos_i = n\\cdot w_i` for the
perturbed normal :math:`n` (shading.md §11), and 0 unless :math:`n\\cdot w_i > 0` and
:math:`\\hat N\\cdot w_i > 0` (the stored, unperturbed shading normal: a bump must not let light in
from behind).

Frame (shading.md §3, §8): :math:`\\hat N` is Mitsuba's shading normal, turned towards ``si.wi`` (the
plugin is two-sided, like the bake, which stores normals facing the camera); :math:`T` is the
direction of ``si.dp_du``; :math:`T' = \\operatorname{normalize}(T - (\\hat N\\cdot T)\\hat N)`,
:math:`B = \\hat N\\times T'`. Where ``dp_du`` is unusable (no UVs, or nearly parallel to the normal)
both this plugin and the bake use :func:`fallback_tangent`.

Maps: a normal map (spec decoding via :mod:`relight.maps`) or a height map (converted to per-texel
normals with heightScale, shading.md §7) is held as a float32 texture of unit vectors, looked up
bilinearly with repeat wrap between texel centres at :math:`(u', 1 - v')` (row 0 = top = v 1), after
the UV transform :math:`u' = R(\\theta)(a\\odot u) + o`; the texel's xy are rotated by
:math:`-\\theta` (§8 step 2).

Sampling: a mixture of a cosine lobe around :math:`n` (probability :math:`1 - p_s`) and a
normalised Blinn–Phong half-vector lobe around :math:`n`, :math:`p(h) = \\tfrac{s+1}{2\\pi}(n\\cdot
h)^s`, reflected about :math:`h` (probability :math:`p_s = r/2`). ``pdf`` returns the mixture's
density for every direction (also below the surface, where ``eval`` is 0), so that it integrates
to 1 over the sphere; ``sample`` returns weight = eval / pdf.

Parameters (XML or ``mi.load_dict``): ``base_color`` (rgb), ``reflectivity``, ``r0``, ``shininess``
(float), optional ``normal_map`` or ``height_map`` (file name, resolved by Mitsuba's file resolver,
i.e. relative to the scene file) with ``height_scale`` (float, 1), the UV transform
``uv_scale_u``, ``uv_scale_v`` (1), ``uv_rotation_deg`` (0), ``uv_offset_u``, ``uv_offset_v`` (0),
and ``energy_compensation`` (bool, false): the diffuse weight 1 - E_spec(n.w_o) of shading.md §10.2
instead of 1 - F, with E_spec looked up in relight.energy's table exactly as the SDK's runtimes do
(at the plugin's fixed s and R0 the bilinear lookup is a linear interpolation in the table's mu
coordinate of one row, precomputed here).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from types import ModuleType

import numpy as np

__all__ = [
    "RelightMaterial",
    "register",
    "fallback_tangent",
    "SPECULAR_SAMPLING_FRACTION",
    "PARALLEL_LIMIT",
    "PLUGIN_NAME",
    "load_map_normals",
]

PLUGIN_NAME = "relight"
#: p_s = this * reflectivity: the probability of sampling the specular lobe. Any value in (0, 1)
#: gives an unbiased estimator; half of the dielectric weight is a plain compromise between glossy
#: highlights (need the lobe) and the Lambert part, which carries most of the energy for R0 ~ 0.04.
SPECULAR_SAMPLING_FRACTION = 0.5
#: |N . T| above this makes the tangent unusable (spec RB-GB-007 uses the same 0.999).
PARALLEL_LIMIT = 0.999


@dataclass(frozen=True)
class RelightMaterial:
    """One surface's effective material as the plugin needs it (spec/look.md §5), with map file
    paths already resolved on the file system (or None)."""

    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    reflectivity: float = 0.0
    r0: float = 0.04
    shininess: float = 0.0
    normal_map: str | None = None
    height_map: str | None = None
    height_scale: float = 1.0
    uv_scale: tuple[float, float] = (1.0, 1.0)
    uv_rotation_deg: float = 0.0
    uv_offset: tuple[float, float] = (0.0, 0.0)
    energy_compensation: bool = False

    def to_dict(self, mi: ModuleType) -> dict:
        """The ``mi.load_dict`` description of this material as a ``relight`` BSDF."""
        d: dict = {
            "type": PLUGIN_NAME,
            "base_color": mi.ScalarColor3f(*[float(c) for c in self.base_color]),
            "reflectivity": float(self.reflectivity),
            "r0": float(self.r0),
            "shininess": float(self.shininess),
            "height_scale": float(self.height_scale),
            "uv_scale_u": float(self.uv_scale[0]),
            "uv_scale_v": float(self.uv_scale[1]),
            "uv_rotation_deg": float(self.uv_rotation_deg),
            "uv_offset_u": float(self.uv_offset[0]),
            "uv_offset_v": float(self.uv_offset[1]),
            "energy_compensation": bool(self.energy_compensation),
        }
        if self.normal_map:
            d["normal_map"] = str(self.normal_map)
        if self.height_map:
            d["height_map"] = str(self.height_map)
        return d


def load_map_normals(path: str, height: bool, height_scale: float) -> np.ndarray:
    """Per-texel unit tangent-space normals float32 [H, W, 3] of a normal map (``height`` False) or a
    height map (True), decoded exactly as spec/shading.md §6-§7 says (via :mod:`relight.maps`)."""
    from relight.maps import load_height_map, load_normal_map

    with open(path, "rb") as f:
        data = f.read()
    if height:
        return load_height_map(data, os.path.basename(path), height_scale)
    return load_normal_map(data, os.path.basename(path))


def fallback_tangent(n: np.ndarray) -> np.ndarray:
    """A unit tangent for normals float64 [..., 3] whose dP/du is unusable: world X made orthogonal
    to n, or world Y where n is within ~26 degrees of X (|n.x| >= 0.9). The plugin uses the same rule."""
    n = np.asarray(n, dtype=np.float64)
    a = np.where((np.abs(n[..., 0]) < 0.9)[..., None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    t = a - (a * n).sum(-1, keepdims=True) * n
    return t / np.linalg.norm(t, axis=-1, keepdims=True)


_REGISTERED: set[str] = set()


def register(mi: ModuleType) -> None:
    """Register the ``relight`` BSDF with the active Mitsuba variant (idempotent)."""
    if mi.variant() in _REGISTERED:
        return
    cls = _make_class(mi)
    mi.register_bsdf(PLUGIN_NAME, lambda props: cls(props))
    _REGISTERED.add(mi.variant())


def _albedo_row(s: float, r0: float):
    """(row, nMu, kappa, w, alpha): E_spec over the mu nodes of relight.energy's table, already
    interpolated in alpha at shininess ``s`` (float64, then float32 as the plugin evaluates), with the
    grid parameters the mu coordinate needs."""
    from relight.energy import grid_coordinates, load_albedo_table

    t = load_albedo_table()
    na, nm = t.shape
    xa, _ = grid_coordinates(t, s, 1.0)
    i0 = min(max(int(math.floor(float(xa))), 0), na - 2)
    fa = float(xa) - i0
    e = (1.0 - fa) * t.e[i0] + fa * t.e[i0 + 1]  # [nMu, 2]
    row = r0 * e[:, 0] + (1.0 - r0) * e[:, 1]
    return np.asarray(row, np.float32), nm, t.kappa, t.w, math.sqrt(2.0 / (max(s, 0.0) + 2.0))


def _make_class(mi: ModuleType) -> type:
    import drjit as dr

    def pow_guarded(x, s):
        # shading.md §15.5: exp(s log x) for x > 0, else 0 (no NaN from negative bases, no 0^0)
        return dr.select(x > 0, dr.exp(s * dr.log(dr.maximum(x, 1e-38))), 0.0)

    class RelightBSDF(mi.BSDF):
        """Lambert + Torrance-Sparrow dielectric blended by reflectivity (spec/shading.md §10)."""

        def __init__(self, props):
            mi.BSDF.__init__(self, props)

            def get(name, default):
                return props[name] if name in props else default

            rho = get("base_color", None)
            self.rho = tuple(float(rho[i]) for i in range(3)) if rho is not None else (0.8, 0.8, 0.8)
            self.r = float(get("reflectivity", 0.0))
            self.r0 = float(get("r0", 0.04))
            self.s = float(get("shininess", 0.0))
            self.height_scale = float(get("height_scale", 1.0))
            self.uv_scale = (float(get("uv_scale_u", 1.0)), float(get("uv_scale_v", 1.0)))
            # reduced exactly mod 360 before the conversion, as shading.md §4 says (a huge angle stays exact)
            self.uv_rot = math.radians(math.fmod(float(get("uv_rotation_deg", 0.0)), 360.0))
            self.uv_offset = (float(get("uv_offset_u", 0.0)), float(get("uv_offset_v", 0.0)))
            self.energy_compensation = bool(get("energy_compensation", False))
            for name, v, lo, hi in (("reflectivity", self.r, 0.0, 1.0), ("r0", self.r0, 0.0, 1.0),
                                    ("shininess", self.s, 0.0, math.inf)):
                if not (lo <= v <= hi):
                    raise ValueError(f"relight BSDF: {name}={v} is outside [{lo}, {hi}]")
            if any(not (c >= 0.0 and math.isfinite(c)) for c in self.rho):
                raise ValueError(f"relight BSDF: base_color={self.rho} must be finite and >= 0")
            nm, hm = get("normal_map", ""), get("height_map", "")
            if nm and hm:
                raise ValueError("relight BSDF: bind a normal_map or a height_map, not both (RB-LOOK-004)")
            self.map_path = None
            self.texture = None
            if nm or hm:
                rel = nm or hm
                path = str(mi.file_resolver().resolve(rel))
                if not os.path.exists(path):
                    raise ValueError(f"relight BSDF: map file {rel!r} not found (looked for {path})")
                texels = load_map_normals(path, height=bool(hm), height_scale=self.height_scale)
                self.map_path = path
                self.map_is_height = bool(hm)
                self.texture = mi.Texture2f(
                    mi.TensorXf(np.ascontiguousarray(texels, dtype=np.float32)),
                    filter_mode=dr.FilterMode.Linear,
                    wrap_mode=dr.WrapMode.Repeat,
                )
            self.p_spec = SPECULAR_SAMPLING_FRACTION * self.r
            self.albedo_row = None
            if self.energy_compensation:
                row, *grid = _albedo_row(self.s, self.r0)
                self.albedo_row = (mi.Float(row), *grid)
            both = mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide
            self.m_components = [mi.BSDFFlags.DiffuseReflection | both, mi.BSDFFlags.GlossyReflection | both]
            self.m_flags = self.m_components[0] | self.m_components[1]

        # --- frame and perturbed normal (shading.md §3, §4, §5, §8) ---------------------------------

        def frame(self, si):
            """(N_hat, n) in the local shading frame: the camera-facing stored normal and the
            perturbed normal."""
            sign = dr.select(mi.Frame3f.cos_theta(si.wi) < 0, -1.0, 1.0)
            Nb = mi.Vector3f(0.0, 0.0, sign)
            if self.texture is None:
                return Nb, Nb
            t = si.to_local(si.dp_du)
            tlen = dr.norm(t)
            that = t / dr.maximum(tlen, 1e-30)
            usable = (tlen > 0) & dr.isfinite(tlen) & (dr.abs(that.z) <= PARALLEL_LIMIT)
            n_world = si.sh_frame.n * sign
            a = dr.select(dr.abs(n_world.x) < 0.9, mi.Vector3f(1, 0, 0), mi.Vector3f(0, 1, 0))
            fb = si.to_local(dr.normalize(a - dr.dot(a, n_world) * n_world))
            T = dr.select(usable, that, fb)
            Tp = dr.normalize(T - dr.dot(Nb, T) * Nb)
            B = dr.cross(Nb, Tp)
            c, s_ = math.cos(self.uv_rot), math.sin(self.uv_rot)
            au = si.uv.x * self.uv_scale[0]
            av = si.uv.y * self.uv_scale[1]
            up = c * au - s_ * av + self.uv_offset[0]
            vp = s_ * au + c * av + self.uv_offset[1]
            m = self.texture.eval(mi.Point2f(up, 1.0 - vp))
            m = mi.Vector3f(m[0], m[1], m[2])
            mlen = dr.norm(m)
            mok = (mlen > 0) & dr.isfinite(mlen)
            m = dr.select(mok, m / dr.maximum(mlen, 1e-30), mi.Vector3f(0, 0, 1))
            mx = m.x * c + m.y * s_
            my = -m.x * s_ + m.y * c
            nn = mx * Tp + my * B + m.z * Nb
            nlen = dr.norm(nn)
            nok = (nlen > 0) & dr.isfinite(nlen)
            return Nb, dr.select(nok, nn / dr.maximum(nlen, 1e-30), Nb)

        # --- BRDF times cosine (shading.md §10, §11 stable form) -----------------------------------

        def f_cos(self, Nb, n, w_o, w_i):
            """f * cos_i for spec directions w_o (camera) and w_i (light), local frame; Color3f."""
            cos_i = dr.dot(n, w_i)
            valid = (cos_i > 0) & (dr.dot(Nb, w_i) > 0)
            h = dr.normalize(w_i + w_o)
            hwi = dr.dot(h, w_i)
            nh = dr.dot(n, h)
            woh = dr.dot(w_o, h)
            nwo = dr.dot(n, w_o)
            F = self.r0 + (1.0 - self.r0) * dr.power(1.0 - dr.maximum(0.0, hwi), 5)
            D = (self.s + 2.0) / (2.0 * math.pi) * pow_guarded(nh, self.s)
            g = dr.minimum(dr.minimum(1.0 / (4.0 * nwo), nh / (2.0 * woh)), nh * cos_i / (2.0 * woh * nwo))
            spec_cos = dr.select(nwo > 0, F * D * g, 0.0)
            # §10.2: the compensated diffuse weight 1 - E_spec(n.w_o) replaces 1 - F
            F_diff = F if self.albedo_row is None else self.e_spec(nwo)
            diff = cos_i / math.pi * (self.r * (1.0 - F_diff) + (1.0 - self.r))
            rho = mi.Color3f(*self.rho)
            val = self.r * spec_cos + diff * rho
            return dr.select(valid, val, 0.0)

        def e_spec(self, nwo):
            """E_spec(s, n.w_o) (relight.energy's bilinear lookup at this material's s and R0); 0 for
            n.w_o <= 0."""
            row, nm, kappa, w, alpha = self.albedo_row
            mu = dr.clip(nwo, 0.0, 1.0)
            ka = kappa * alpha
            y = w * mu * (1.0 + ka) / (mu + ka) + (1.0 - w) * mu
            xm = dr.clip(y, 0.0, 1.0) * (nm - 1)
            j0 = dr.clip(dr.floor(xm), 0, nm - 2)
            f = xm - j0
            j = mi.UInt32(j0)
            e = (1.0 - f) * dr.gather(mi.Float, row, j) + f * dr.gather(mi.Float, row, j + 1)
            return dr.select(nwo > 0, e, 0.0)

        def pdf_dir(self, n, w_o, w_i):
            """Mixture density of :meth:`sample` for direction w_i (solid angle, local frame)."""
            pdf = (1.0 - self.p_spec) * dr.maximum(dr.dot(n, w_i), 0.0) / math.pi
            if self.p_spec > 0:
                hs = w_i + w_o
                hlen = dr.norm(hs)
                h = hs / dr.maximum(hlen, 1e-30)
                ph = (self.s + 1.0) / (2.0 * math.pi) * pow_guarded(dr.dot(n, h), self.s)
                wih = dr.abs(dr.dot(w_i, h))
                ps = dr.select((hlen > 0) & (wih > 0), ph / (4.0 * dr.maximum(wih, 1e-30)), 0.0)
                pdf += self.p_spec * ps
            return pdf

        # --- Mitsuba interface ----------------------------------------------------------------

        def eval(self, ctx, si, wo, active=True):
            Nb, n = self.frame(si)
            return dr.select(active, self.f_cos(Nb, n, si.wi, wo), 0.0)

        def pdf(self, ctx, si, wo, active=True):
            Nb, n = self.frame(si)
            return dr.select(active, self.pdf_dir(n, si.wi, wo), 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            Nb, n = self.frame(si)
            return (dr.select(active, self.f_cos(Nb, n, si.wi, wo), 0.0),
                    dr.select(active, self.pdf_dir(n, si.wi, wo), 0.0))

        def sample(self, ctx, si, sample1, sample2, active=True):
            Nb, n = self.frame(si)
            fr = mi.Frame3f(n)
            w_diff = fr.to_world(mi.warp.square_to_cosine_hemisphere(sample2))
            if self.p_spec > 0:
                cos_h = dr.power(sample2.x, 1.0 / (self.s + 1.0))
                sin_h = dr.safe_sqrt(1.0 - cos_h * cos_h)
                phi = 2.0 * math.pi * sample2.y
                h = fr.to_world(mi.Vector3f(sin_h * dr.cos(phi), sin_h * dr.sin(phi), cos_h))
                w_spec = 2.0 * dr.dot(si.wi, h) * h - si.wi
                pick_spec = sample1 < self.p_spec
                w_i = dr.select(pick_spec, w_spec, w_diff)
            else:
                pick_spec = sample1 < 0.0
                w_i = w_diff
            val = self.f_cos(Nb, n, si.wi, w_i)
            pdf = self.pdf_dir(n, si.wi, w_i)
            bs = mi.BSDFSample3f()
            bs.wo = w_i
            bs.pdf = pdf
            bs.eta = 1.0
            bs.sampled_type = dr.select(pick_spec, mi.UInt32(+mi.BSDFFlags.GlossyReflection),
                                        mi.UInt32(+mi.BSDFFlags.DiffuseReflection))
            bs.sampled_component = dr.select(pick_spec, mi.UInt32(1), mi.UInt32(0))
            ok = active & (pdf > 0)
            return bs, dr.select(ok, val / dr.maximum(pdf, 1e-30), 0.0)

        def traverse(self, callback):
            pass

        def parameters_changed(self, keys):
            pass

        def to_string(self):
            return (f"RelightBSDF[base_color={self.rho}, reflectivity={self.r}, r0={self.r0}, "
                    f"shininess={self.s}, map={self.map_path}]")

    return RelightBSDF
