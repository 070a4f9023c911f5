"""The conformance oracle: the image spec/shading.md defines, evaluated literally in float64.

Written from the specification text alone (no renderer is called or copied). It is deliberately
slow and obvious: one shading subsample at a time (§2), one light at a time, the samples of that
light as a small float64 vector. Section numbers (§n) refer to spec/shading.md.

The bundle I/O layer (``relight.open_bundle``, ``relight.look``, image decoding of map files) only
supplies the stored numbers; every step of the shading math is here.

``dtype=np.float32`` evaluates the same equations the way the specification allows a float32
runtime to: inputs widened to float32, light sample positions computed in float64 and only then
rounded (§15.1), float32 arithmetic and sequential float32 accumulation (§15.8). The suite builder
uses it to *measure* how far float32 arithmetic alone moves each expected image; that measurement
backs each case's tolerance. The reference images themselves are always float64.
"""

from __future__ import annotations

import functools
import math
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np
import OpenImageIO as oiio

from relight.errors import Location, RelightError
from relight.exrio import ExrFormatError, parse_header, read_channels
from relight.jsontext import LookTextError, parse_look_text
from relight.limits import MAX_LOOK_BYTES, MAX_MAP_FILE_BYTES, FileTooLarge, check_finite_image, read_regular_file
from relight.look import check_look
from relight.manifest import asset_path_problem
from relight.maps import MapError
from relight.model import PAGE_LIT, PAGE_MIXED, PAGE_OCCLUDED, Light, LightVisibility, Manifest
from relight.reader import Bundle

__all__ = [
    "Inputs",
    "LightSetup",
    "ShadingMaterial",
    "DIST_GUARD_REL",
    "load_inputs",
    "light_setup",
    "MapBinding",
    "SurfaceEntry",
    "EffectiveLook",
    "read_look",
    "resolve_look_doc",
    "load_look_file",
    "effective_materials",
    "map_texels",
    "read_png",
    "decode_normal_codes",
    "normalize_texels",
    "height_texel_normals",
    "uv_transform",
    "tex_bilinear",
    "tangent_frame",
    "perturbed_normal",
    "F_schlick",
    "D_blinn_phong",
    "fspec_cos_i",
    "specular_albedo_terms",
    "specular_albedo",
    "f_cos_i",
    "emitter_cosine",
    "visibility_bits",
    "light_contribution",
    "shade_subsample",
    "direct_image",
    "effective_diffuse_albedo",
    "indirect_image",
    "render",
    "base_look",
]

#: §11 / §15.3: a sample closer than this fraction of max(|x|, |y|) to the shading point, or at
#: distance 0, contributes nothing (the integrand's direction is numerically meaningless there).
DIST_GUARD_REL = 1e-12
_FLAT = (0.0, 0.0, 1.0)


# ----------------------------------------------------------------------------------------------
# Inputs (§2): the stored numbers, widened


@dataclass
class Inputs:
    """Everything per-subsample the shading reads, widened to ``dtype``.

    P, N, T: [H*sg, W*sg, 3]; gid: uint32 [H*sg, W*sg]; uv: [H*su, W*su, 2]; uid: uint32
    [H*su, W*su]; vis: one LightVisibility per light index; beauty: [H, W, 3] or None;
    c: float64 [3] camera world position (kept float64: only light positions use it, §15.1)."""

    manifest: Manifest
    P: np.ndarray
    N: np.ndarray
    T: np.ndarray
    gid: np.ndarray
    uv: np.ndarray
    uid: np.ndarray
    vis: list[LightVisibility]
    beauty: np.ndarray | None
    c: np.ndarray
    dtype: type


def load_inputs(bundle: Bundle, dtype: type = np.float64) -> Inputs:
    """Read G-buffers, visibility and beauty of an opened bundle (the reader widens half to float32,
    which is exact; we widen again to ``dtype``)."""
    m = bundle.manifest
    g = bundle.geometry()
    u = bundle.uv()
    beauty = bundle.beauty()
    return Inputs(
        manifest=m,
        P=g.P.astype(dtype), N=g.N.astype(dtype), T=g.T.astype(dtype), gid=g.surface_id,
        uv=u.uv.astype(dtype), uid=u.surface_id,
        vis=[bundle.visibility(l.index) for l in sorted(m.lights, key=lambda l: l.index)],
        beauty=None if beauty is None else beauty.astype(dtype),
        c=np.asarray(m.camera.position, dtype=np.float64),
        dtype=dtype,
    )


# ----------------------------------------------------------------------------------------------
# Lights (§9)


@dataclass
class LightSetup:
    """One light as the estimator uses it: area A_l, emitting direction n_l [3], camera-relative
    sample positions y [N_l, 3], radiance L_e [3] (Look multipliers applied) and N_l."""

    name: str
    index: int
    area: float
    n_l: np.ndarray
    y: np.ndarray
    L_e: np.ndarray
    num_samples: int


def light_setup(light: Light, color_multiplier: tuple[float, float, float], intensity_multiplier: float,
                c: np.ndarray, dtype: type = np.float64) -> LightSetup:
    """§9: A_l, n_l, y_{l,k} = M (a_k, b_k, 0, 1)^T - c in float64 (then rounded to ``dtype``), L_e."""
    M = np.asarray(light.transform, dtype=np.float64)
    M3 = M[:3, :3]
    s_l = float(np.cbrt(np.linalg.det(M3)))
    if light.shape == "disk":
        area = math.pi * (light.radius * s_l) ** 2
    else:
        area = (light.width * s_l) * (light.height * s_l)
    e = M3 @ np.array([0.0, 0.0, -1.0])
    n_l = e / np.linalg.norm(e)
    ab = np.asarray(light.samples, dtype=np.float64)
    local = np.concatenate([ab, np.zeros((len(ab), 1)), np.ones((len(ab), 1))], axis=1)
    y = (local @ M.T)[:, :3] - c
    L_e = np.asarray(light.color, dtype=np.float64) * light.intensity * 2.0 ** light.exposure
    if light.normalize:
        L_e = L_e / area
    L_e = L_e * np.asarray(color_multiplier, dtype=np.float64) * float(intensity_multiplier)
    return LightSetup(light.name, light.index, float(np.asarray(area, dtype)), n_l.astype(dtype), y.astype(dtype),
                      L_e.astype(dtype), len(ab))


# ----------------------------------------------------------------------------------------------
# Maps (§5-§7)


def decode_normal_codes(codes: np.ndarray) -> np.ndarray:
    """§6, PNG texel codes uint8/uint16 [..., 3] -> float64 [..., 3], before normalisation:
    clamp((c - 128)/127) for 8 bit, clamp((c - 32768)/32767) for 16 bit, so the flat code is exact."""
    c = codes.astype(np.float64)
    if codes.dtype == np.uint8:
        return np.clip((c - 128.0) / 127.0, -1.0, 1.0)
    if codes.dtype == np.uint16:
        return np.clip((c - 32768.0) / 32767.0, -1.0, 1.0)
    raise MapError(f"normal map codes must be 8- or 16-bit, got {codes.dtype}")


def normalize_texels(v: np.ndarray) -> np.ndarray:
    """§6: t = normalize(t); a texel of zero length or with a non-finite component becomes (0, 0, 1)."""
    v = np.asarray(v, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        finite = np.isfinite(v).all(axis=-1)
        length = np.sqrt((np.where(finite[..., None], v, 0.0) ** 2).sum(axis=-1))
        good = finite & (length > 0.0)
        return np.where(good[..., None], v / np.where(good, length, 1.0)[..., None], np.array(_FLAT))


def height_texel_normals(Z: np.ndarray, k: float) -> np.ndarray:
    """§7: per-texel normals of a height field Z [Ht, Wt] (row 0 = top) by central differences with
    wrap: dZ/dx = (Z(i+1, j) - Z(i-1, j))/2, dZ/dy = (Z(i, j-1) - Z(i, j+1))/2,
    t = normalize(-k dZ/dx, -k dZ/dy, 1); a t with a non-finite component is (0, 0, 1)."""
    Z = np.asarray(Z, dtype=np.float64)
    Ht, Wt = Z.shape
    out = np.empty((Ht, Wt, 3))
    with np.errstate(invalid="ignore", over="ignore"):  # a non-finite neighbour: t_ij = (0, 0, 1) below
        for j in range(Ht):
            for i in range(Wt):
                dzdx = (Z[j, (i + 1) % Wt] - Z[j, (i - 1) % Wt]) / 2.0
                dzdy = (Z[(j - 1) % Ht, i] - Z[(j + 1) % Ht, i]) / 2.0
                out[j, i] = (-k * dzdx, -k * dzdy, 1.0)
    return normalize_texels(out)


def _exr_map_channels(data: bytes, name: str) -> dict[str, np.ndarray]:
    """§6, §7: the HALF and FLOAT channels of a map EXR, widened; UINT channels are ignored."""
    try:
        hdr = parse_header(data)
        ch = read_channels(data, hdr)
    except ExrFormatError as e:
        raise MapError(f"{name}: {e}") from e
    return {c: ch[c].astype(np.float64) for c, t in hdr.channels.items() if t in ("half", "float")}


def read_png(data: bytes, name: str) -> np.ndarray:
    """PNG bytes -> its stored codes (§6.1), uint8 or uint16 [H, W, C]. Color is returned as stored:
    PNG alpha is unassociated and §6 ignores it, so it must not be multiplied into the color (which
    OpenImageIO does by default). OpenImageIO applies no gamma, ICC or sBIT conversion, keeps 16
    bits, expands a palette to its 8-bit RGB entries (plus alpha from tRNS) and scales 1/2/4-bit
    gray by 255 / (2^b - 1), exactly as §6.1 defines the codes (sdk_python/tests/test_maps.py checks
    this on hand-encoded PNGs)."""
    fd, path = tempfile.mkstemp(suffix=".png")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        config = oiio.ImageSpec()
        config.attribute("oiio:UnassociatedAlpha", 1)
        inp = oiio.ImageInput.open(path, config)
        if inp is None:
            raise MapError(f"{name}: cannot decode: {oiio.geterror() or 'unknown error'}")
        try:
            spec = inp.spec()
            if spec.format.basetype not in (oiio.UINT8, oiio.UINT16):
                raise MapError(f"{name}: PNG pixels must be 8 or 16 bit, got {spec.format}")
            px = inp.read_image(0, 0, 0, spec.nchannels, spec.format.basetype)
        finally:
            inp.close()
    finally:
        os.unlink(path)
    if px is None or not hasattr(px, "shape"):
        raise MapError(f"{name}: cannot decode pixels: {oiio.geterror() or 'unknown error'}")
    px = np.asarray(px)
    return px[..., None] if px.ndim == 2 else px


def map_texels(data: bytes, name: str, kind: str, height_scale: float = 1.0) -> np.ndarray:
    """The per-texel unit vectors t_ij [Ht, Wt, 3] (float64) of a normal map (§6) or height map
    (§7) file. ``kind`` is 'normal' or 'height'. Raises MapError for files that do not decode."""
    ext = os.path.splitext(name)[1].lower()
    if ext == ".exr":
        ch = _exr_map_channels(data, name)
        if kind == "normal":
            names = next((n for n in (("R", "G", "B"), ("X", "Y", "Z")) if all(c in ch for c in n)), None)
            if names is None:
                raise MapError(f"{name}: a normal map EXR needs HALF/FLOAT channels R G B or X Y Z, has {sorted(ch)}")
            return normalize_texels(np.stack([ch[c] for c in names], axis=-1))
        if not ch:
            raise MapError(f"{name}: a height map EXR needs a HALF or FLOAT channel")
        # §7: R, else Y, else the first name in byte-wise order (exrio decodes names as latin-1, so
        # code point order is byte order)
        pick = "R" if "R" in ch else "Y" if "Y" in ch else sorted(ch)[0]
        return height_texel_normals(ch[pick], height_scale)
    if ext != ".png":
        raise MapError(f"{name}: unsupported map type {ext!r}; use PNG (8/16-bit) or EXR")
    px = read_png(data, name)
    if kind == "normal":
        if px.shape[2] < 3:
            raise MapError(f"{name}: a normal map PNG needs RGB or RGBA, has {px.shape[2]} channel(s)")
        return normalize_texels(decode_normal_codes(px[..., :3]))
    Z = px[..., 0].astype(np.float64) / (255.0 if px.dtype == np.uint8 else 65535.0)
    return height_texel_normals(Z, height_scale)


def uv_transform(u: np.ndarray, scale: np.ndarray, theta: float, offset: np.ndarray) -> np.ndarray:
    """§4: u' = R(theta) (a ⊙ u) + o."""
    su = scale * u
    cs, sn = np.cos(theta), np.sin(theta)
    return np.array([cs * su[0] - sn * su[1], sn * su[0] + cs * su[1]], dtype=u.dtype) + offset


def tex_bilinear(t: np.ndarray, u_prime: np.ndarray) -> np.ndarray:
    """§5: bilinear filtering between texel centres with repeat wrap of texels t [Ht, Wt, 3] at
    u' = (u', v'); (alpha, beta) = (u' W_t, (1 - v') H_t), row 0 = top."""
    Ht, Wt = t.shape[:2]
    alpha = u_prime[0] * Wt
    beta = (1 - u_prime[1]) * Ht
    xi = alpha - 0.5
    eta = beta - 0.5
    i0 = math.floor(xi)
    j0 = math.floor(eta)
    dx = xi - i0
    dy = eta - j0

    def texel(i: int, j: int) -> np.ndarray:
        return t[j % Ht, i % Wt]

    return ((1 - dx) * (1 - dy) * texel(i0, j0) + dx * (1 - dy) * texel(i0 + 1, j0)
            + (1 - dx) * dy * texel(i0, j0 + 1) + dx * dy * texel(i0 + 1, j0 + 1))


# ----------------------------------------------------------------------------------------------
# Frame and perturbed normal (§3, §8)


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt(np.dot(v, v))


def tangent_frame(N: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """§3: N^ = N/|N|, T' = normalize(T - (N^.T) N^), B = N^ x T'."""
    Nh = _normalize(N)
    Tp = _normalize(T - np.dot(Nh, T) * Nh)
    return Nh, Tp, np.cross(Nh, Tp)


def perturbed_normal(Nh: np.ndarray, Tp: np.ndarray, B: np.ndarray, m: np.ndarray, theta: float) -> np.ndarray:
    """§8: m -> unit (or (0,0,1)), rotate its xy by -theta, n = normalize(m'x T' + m'y B + m'z N^);
    a zero-length or non-finite n falls back to N^ (§15.6)."""
    length = np.sqrt(np.dot(m, m))
    if not (np.isfinite(m).all() and np.isfinite(length)) or length == 0:
        m = np.array(_FLAT, dtype=Nh.dtype)
    else:
        m = m / length
    cs, sn = np.cos(theta), np.sin(theta)
    mx = m[0] * cs + m[1] * sn
    my = -m[0] * sn + m[1] * cs
    v = mx * Tp + my * B + m[2] * Nh
    lv = np.sqrt(np.dot(v, v))
    if not np.isfinite(lv) or lv == 0:
        return Nh
    return v / lv


# ----------------------------------------------------------------------------------------------
# BRDF (§10) and the stable f cos_i (§11, §15.4-5)


def F_schlick(R0: float, h_dot_wi: np.ndarray) -> np.ndarray:
    """F = R0 + (1 - R0)(1 - max(0, h.wi))^5."""
    return R0 + (1 - R0) * (1 - np.maximum(0, h_dot_wi)) ** 5


def D_blinn_phong(s: float, n_dot_h: np.ndarray) -> np.ndarray:
    """D = (s + 2)/(2 pi) max(0, n.h)^s, the power as exp(s log(n.h)) for n.h > 0 and 0 otherwise
    (§15.5: no NaN from negative bases, no 0^0, graceful underflow for huge s)."""
    pos = n_dot_h > 0
    power = np.where(pos, np.exp(s * np.log(np.where(pos, n_dot_h, 1))), 0)
    return (s + 2) / (2 * math.pi) * power


def fspec_cos_i(F: np.ndarray, D: np.ndarray, n_dot_h: np.ndarray, n_dot_wo: float, n_dot_wi: np.ndarray,
                wo_dot_h: np.ndarray) -> np.ndarray:
    """§11 stable form of f_spec cos_i = F D G / (4 n.wo): F D min(1/(4 n.wo), n.h/(2 wo.h),
    (n.h)(n.wi)/(2 (wo.h)(n.wo))) for n.wo > 0, else 0. Never divides by n.wi."""
    if not n_dot_wo > 0:
        return np.zeros_like(F)
    g = np.minimum(np.minimum(1 / (4 * n_dot_wo), n_dot_h / (2 * wo_dot_h)),
                   n_dot_h * n_dot_wi / (2 * wo_dot_h * n_dot_wo))
    return F * D * g


# ----------------------------------------------------------------------------------------------
# Directional albedo of the specular lobe (§10.2): E1, E5 and E_spec, by fp64 quadrature

#: Gauss-Legendre nodes per panel in theta_h (the half vector's polar angle) and per panel in phi_h.
#: With the panels below, the worst |E - E(4x, 2x nodes)| over s in {0, 1, 5, 30, 200, 1e3, ..., 1e6}
#: and mu_o in {1e-6, 1e-3, 0.02, 0.1, 0.3, 0.7, 0.999, 1} is 3e-8 (measured when written; the
#: furnace test checks E against an independent integration over w_i).
ALBEDO_THETA_NODES = 24
ALBEDO_PHI_NODES = 12
#: Sampling grid (in theta_h: this many uniform points, and as many geometric ones towards each end)
#: on which the oracle looks for the theta_h where the phi_h integrand changes form (sign changes
#: of the break functions below), refined by 60 bisections.
_ALBEDO_BREAK_GRID = 4096


def _phi_break_cosines(t: np.ndarray, mu: float) -> np.ndarray:
    """For half vectors at polar cosine t = n.h, the values of cos(phi_h) where the integrand of
    E1/E5 changes form, [..., 4]: the horizon n.wi = 0 and the three switches of G (2(n.h)(n.wo)/(wo.h)
    = 1, 2(n.h)(n.wi)/(wo.h) = 1, and the two equal). In the frame n = z, w_o = (sin theta_o, 0, mu),
    h = (sin theta_h cos phi, sin theta_h sin phi, t): wo.h = a cos phi + b with a = sin theta_o sin theta_h,
    b = mu t, and n.wi = 2 (wo.h) t - mu; each switch is a value of wo.h."""
    so = math.sqrt((1.0 - mu) * (1.0 + mu))
    a = so * np.sqrt((1.0 - t) * (1.0 + t))
    b = mu * t
    with np.errstate(divide="ignore", invalid="ignore"):
        woh = [mu / (2 * t), 2 * t * mu, np.where(4 * t * t > 1, 2 * t * mu / (4 * t * t - 1), np.inf), mu / t]
        # a = 0 (h = n): wo.h = b for every phi, the integrand is constant in phi and the switch is
        # all or nothing (cos = -inf: the whole circle is past it, +inf: none)
        return np.stack([np.where(a > 0, (w - b) / a, np.where(w < b, -np.inf, np.inf)) for w in woh], axis=-1)


def _theta_breaks(mu: float) -> list[float]:
    """theta_h in (0, pi/2) where the phi integral of E1/E5 is not smooth: a break cosine of
    :func:`_phi_break_cosines` crosses +-1 or another one; plus t = 1/2 and 1/sqrt(2)."""
    if mu >= 1.0:  # w_o = n: the integrand depends on t only; G switches at t = 1/sqrt(2), sqrt(3)/2
        return sorted([math.acos(math.sqrt(0.5)), math.acos(math.sqrt(0.75))])
    near = np.geomspace(1e-9, 1.5, _ALBEDO_BREAK_GRID)  # dense towards both ends of (0, pi/2)
    th = np.unique(np.concatenate([np.linspace(0.0, math.pi / 2, _ALBEDO_BREAK_GRID + 1)[1:-1], near,
                                   math.pi / 2 - near]))

    def funcs(theta: np.ndarray) -> np.ndarray:
        c = _phi_break_cosines(np.cos(theta), mu)
        cols = [c[..., i] - 1 for i in range(4)] + [c[..., i] + 1 for i in range(4)]
        cols += [c[..., i] - c[..., j] for i in range(4) for j in range(i + 1, 4)]
        return np.stack(cols, axis=-1)

    with np.errstate(all="ignore"):
        V = funcs(th)
        change = np.isfinite(V[:-1]) & np.isfinite(V[1:]) & (np.sign(V[:-1]) * np.sign(V[1:]) < 0)
        i, k = np.nonzero(change)
        lo, hi, s_lo = th[i], th[i + 1], np.sign(V[i, k])
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            left = np.sign(funcs(mid)[np.arange(k.size), k]) == s_lo
            lo, hi = np.where(left, mid, lo), np.where(left, hi, mid)
    out = [math.acos(0.5), math.acos(math.sqrt(0.5))] + [float(x) for x in 0.5 * (lo + hi)]
    return sorted(set(x for x in out if 0.0 < x < math.pi / 2))


@functools.lru_cache(maxsize=1 << 16)
def specular_albedo_terms(s: float, mu_o: float) -> tuple[float, float]:
    """(E1, E5) of §10.2 for shininess s and mu_o = n.w_o, float64: the directional albedo of the
    specular lobe with F = 1 and with F = (1 - h.w_i)^5,

        E1 = int_{n.wi > 0} f_spec|_{F=1} (n.wi) dwi,   E5 = the same with the factor (1 - h.wi)^5.

    (0, 0) for mu_o <= 0 (f_spec = 0 there). Computed over the half vector h (dwi = 4 (wo.h) dwh,
    wi = 2 (wo.h) h - wo, h.wi = wo.h), where f_spec (n.wi) dwi = D G (wo.h)/(n.wo) dwh:

        E1 = int_0^{pi/2} int_{-phi_max}^{phi_max} D(t) G (wo.h)/mu_o sin theta_h dphi dtheta_h,

    t = cos theta_h, phi_max from n.wi > 0. Gauss-Legendre on panels in theta_h split where the phi
    integral changes form (:func:`_theta_breaks`) and at the lobe's scale sqrt(2/(s+2)) times powers
    of 2; in phi on [0, phi_max] (the integrand is even in phi) split where G switches branch."""
    s, mu = float(s), min(float(mu_o), 1.0)
    if not mu > 0.0:
        return 0.0, 0.0
    width = math.sqrt(2.0 / (s + 2.0))
    edges = _theta_breaks(mu) + [width * 2.0 ** k for k in range(-3, 12)]
    edges = sorted(set([0.0, math.pi / 2] + [x for x in edges if 0.0 < x < math.pi / 2]))
    x, w = np.polynomial.legendre.leggauss(ALBEDO_THETA_NODES)
    th = np.concatenate([lo + (hi - lo) * 0.5 * (x + 1) for lo, hi in zip(edges[:-1], edges[1:])])
    w_th = np.concatenate([(hi - lo) * 0.5 * w for lo, hi in zip(edges[:-1], edges[1:])])
    t, st = np.cos(th), np.sin(th)
    D = (s + 2.0) / (2.0 * math.pi) * np.exp(s * np.log(t))
    a = math.sqrt((1.0 - mu) * (1.0 + mu)) * st
    b = mu * t
    ang = np.arccos(np.clip(_phi_break_cosines(t, mu), -1.0, 1.0))  # [n, 4] angles in [0, pi]
    phi_max = ang[:, 0:1]
    pe = np.concatenate([np.zeros_like(phi_max), np.sort(np.minimum(ang[:, 1:], phi_max), axis=1), phi_max], axis=1)
    xp, wp = np.polynomial.legendre.leggauss(ALBEDO_PHI_NODES)
    lo, hi = pe[:, :-1, None], pe[:, 1:, None]
    phi = lo + (hi - lo) * 0.5 * (xp + 1)
    w_phi = (hi - lo) * 0.5 * wp
    woh = a[:, None, None] * np.cos(phi) + b[:, None, None]
    T = t[:, None, None]
    nwi = 2.0 * woh * T - mu
    with np.errstate(divide="ignore", invalid="ignore"):
        G = np.minimum(1.0, np.minimum(2.0 * T * mu / woh, 2.0 * T * nwi / woh))
        g = np.where(nwi > 0, G * woh / mu, 0.0)
    weight = (2.0 * D * st * w_th)[:, None, None] * w_phi  # 2: phi in [-phi_max, phi_max]
    return float((g * weight).sum()), float((g * (1.0 - woh) ** 5 * weight).sum())


def specular_albedo(s: float, mu_o: float, R0: float) -> float:
    """E_spec(s, mu_o) = R0 E1 + (1 - R0) E5 (§10.2): the directional albedo of the specular lobe
    with Schlick's F (F is linear in R0), float64."""
    e1, e5 = specular_albedo_terms(s, mu_o)
    return float(R0) * e1 + (1.0 - float(R0)) * e5


@dataclass
class ShadingMaterial:
    """An effective material (look.md §5) in the working dtype: rho [3], r, R0, s; texels
    [Ht, Wt, 3] (unit t_ij) or None; UV transform scale [2], theta (radians), offset [2];
    energy_compensation: the diffuse weight of §10.2 instead of 1.0's 1 - F."""

    rho: np.ndarray
    r: float
    R0: float
    s: float
    texels: np.ndarray | None
    uv_scale: np.ndarray
    theta: float
    uv_offset: np.ndarray
    energy_compensation: bool = False


def f_cos_i(mat: ShadingMaterial, n: np.ndarray, wo: np.ndarray, wi: np.ndarray, cos_i: np.ndarray) -> np.ndarray:
    """f cos_i [K, 3] for contributing samples (§11): r (f_spec cos_i + (1 - F) rho/pi cos_i)
    + (1 - r) rho/pi cos_i, or with energy compensation (§10.2) r (f_spec cos_i + (1 - E_spec(n.wo))
    rho/pi cos_i) + (1 - r) rho/pi cos_i. The half vector is formed only here, after the §11
    conditions hold."""
    hv = wi + wo
    h = hv / np.sqrt((hv * hv).sum(axis=-1))[:, None]
    n_dot_h = h @ n
    h_dot_wi = (h * wi).sum(axis=-1)
    wo_dot_h = h @ wo
    n_dot_wo = np.dot(n, wo)
    F = F_schlick(mat.R0, h_dot_wi)
    D = D_blinn_phong(mat.s, n_dot_h)
    spec = fspec_cos_i(F, D, n_dot_h, n_dot_wo, cos_i, wo_dot_h)
    diffuse = (mat.rho / math.pi)[None, :] * cos_i[:, None]
    if mat.energy_compensation:
        # §10.2: E_spec is a definition in float64 (a float32 runtime looks it up); widened inputs
        e = specular_albedo(float(mat.s), float(n_dot_wo), float(mat.R0))
        return mat.r * (spec[:, None] + n_dot_wo.dtype.type(1.0 - e) * diffuse) + (1 - mat.r) * diffuse
    return mat.r * (spec[:, None] + (1 - F)[:, None] * diffuse) + (1 - mat.r) * diffuse


def emitter_cosine(cos_l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(emits, factor): a one-sided light (bundle.md §6.3) contributes only where cos_l > 0, with
    factor cos_l."""
    return cos_l > 0, cos_l


# ----------------------------------------------------------------------------------------------
# Visibility (bundle.md §9) and the estimator (§11)


def visibility_bits(vis: LightVisibility, num_samples: int, page_size: int, gx: int, gy: int) -> np.ndarray | None:
    """V_{l,k} for geometry subsample (gx, gy): None for an occluded page (class 0, the light is
    skipped), all True for a lit page, else bit k%32 of word k//32 of the pool entry."""
    px, py = gx // page_size, gy // page_size
    cls = int(vis.page_class[py, px])
    if cls == PAGE_OCCLUDED:
        return None
    if cls == PAGE_LIT:
        return np.ones(num_samples, dtype=bool)
    if cls != PAGE_MIXED:
        raise ValueError(f"page ({px}, {py}) has class {cls}")
    q = int(vis.page_index[py, px])
    words = vis.pool[q, gy - py * page_size, gx - px * page_size]
    k = np.arange(num_samples)
    return ((words[k // 32] >> (k % 32).astype(np.uint32)) & 1).astype(bool)


def _sum(a: np.ndarray, axis: int = 0) -> np.ndarray:
    """float64: numpy's sum. float32: a plain sequential float32 loop (§15.8 leaves the order open;
    a sequential sum is the least accurate common choice, so the tolerance measurement is not
    flattered by pairwise summation)."""
    if a.dtype == np.float64:
        return a.sum(axis=axis)
    if a.shape[axis] == 0:
        return np.zeros(a.shape[:axis] + a.shape[axis + 1:], a.dtype)
    return np.cumsum(a, axis=axis, dtype=a.dtype).take(-1, axis=axis)


def light_contribution(x: np.ndarray, n: np.ndarray, Nh: np.ndarray, wo: np.ndarray, mat: ShadingMaterial,
                       light: LightSetup, V: np.ndarray) -> np.ndarray:
    """(A_l / N_l) sum_k chi_k f L_e cos_i cos_l / dist^2 for one light at one shading point [3]."""
    d = light.y - x
    dist = np.sqrt((d * d).sum(axis=-1))
    reach = np.maximum(np.sqrt(np.dot(x, x)), np.sqrt((light.y * light.y).sum(axis=-1)))
    guard = (dist > 0) & (dist >= DIST_GUARD_REL * reach)
    wi = d / np.where(guard, dist, 1)[:, None]
    cos_i = wi @ n
    cos_N = wi @ Nh
    emits, cos_l = emitter_cosine(-(wi @ light.n_l))
    chi = V & guard & (cos_N > 0) & emits & (cos_i > 0)
    if not chi.any():
        return np.zeros(3, dtype=x.dtype)
    fc = f_cos_i(mat, n, wo, wi[chi], cos_i[chi])
    terms = fc * (cos_l[chi] / (dist[chi] * dist[chi]))[:, None]
    return (light.area / light.num_samples) * light.L_e * _sum(terms, axis=0)


def shade_subsample(x: np.ndarray, N: np.ndarray, T: np.ndarray, uv: np.ndarray, mat: ShadingMaterial,
                    lights: list[tuple[LightSetup, np.ndarray | None]]) -> np.ndarray:
    """L_o [3] of one covered shading subsample; ``lights`` pairs each light with its bits V (None:
    occluded page, the light is skipped, §15.7)."""
    Nh, Tp, B = tangent_frame(N, T)
    n = Nh
    if mat.texels is not None:
        m = tex_bilinear(mat.texels, uv_transform(uv, mat.uv_scale, mat.theta, mat.uv_offset))
        n = perturbed_normal(Nh, Tp, B, m, mat.theta)
    if not x.any():
        return np.zeros(3, dtype=x.dtype)  # §11: x = 0 (the camera position) has no w_o; L_o = 0
    wo = _normalize(-x)
    per_light = [light_contribution(x, n, Nh, wo, mat, L, V) for L, V in lights if V is not None]
    if not per_light:
        return np.zeros(3, dtype=x.dtype)
    return _sum(np.stack(per_light), axis=0)


# ----------------------------------------------------------------------------------------------
# Looks (look.md §5-§6): the effective material of each surface, merged member by member


@dataclass
class MapBinding:
    """A map path and where it lives: ``in_bundle`` paths are bundle-root-relative (default
    bindings and the base look), others are file-system paths (a look file's own maps)."""

    path: str
    in_bundle: bool


@dataclass
class SurfaceEntry:
    base_color: tuple[float, float, float]
    reflectivity: float
    r0: float
    shininess: float
    normal_map: MapBinding | None
    height_map: MapBinding | None
    height_scale: float
    uv_scale: tuple[float, float] = (1.0, 1.0)
    uv_rotation_deg: float = 0.0
    uv_offset: tuple[float, float] = (0.0, 0.0)
    energy_compensation: bool = False


@dataclass
class EffectiveLook:
    """surface name -> SurfaceEntry; light name -> (colorMultiplier, intensityMultiplier)."""

    surfaces: dict[str, SurfaceEntry] = field(default_factory=dict)
    lights: dict[str, tuple[tuple[float, float, float], float]] = field(default_factory=dict)


def read_look(path: str) -> dict:
    """Parse a look file by look.md §1 (RFC 8259 with no NaN/Infinity, numbers inside float64, no
    duplicate member names, nesting and size limits; relight.jsontext): RB-LOOK-001 or
    RB-LOOK-005 otherwise."""
    try:
        return parse_look_text(read_regular_file(path, MAX_LOOK_BYTES))
    except FileNotFoundError:
        raise RelightError("RB-LOOK-001", Location(file=path), pointer="/", detail="file not found") from None
    except FileTooLarge as e:
        raise RelightError("RB-LOOK-005", Location(file=path), pointer="/", detail=f"the file is {e.strerror}") from None
    except OSError as e:
        raise RelightError("RB-LOOK-001", Location(file=path), pointer="/", detail=f"cannot be read: {e}") from None
    except LookTextError as e:
        raise RelightError(e.code, Location(file=path, pointer=e.pointer), pointer=e.pointer, detail=e.detail) from None


def resolve_look_doc(doc: object, man: Manifest, base_dir: str | None, where: str) -> EffectiveLook:
    """look.md §5: each member present in a surface entry replaces the default; normalMap and
    heightMap merge independently (null removes a binding); uvTransform replaces the identity as a
    whole. ``base_dir`` is the look file's folder, or None for the base look (bundle-root-relative
    paths that must stay inside the bundle, RB-PKG-003, each naming its file through the manifest's
    baseLookMaps when the bundle has it, bundle.md §4.2)."""
    found = check_look(doc, man, where)
    if found:
        raise RelightError.from_finding(found[0])
    assert isinstance(doc, dict)  # check_look reports a non-object document
    out = EffectiveLook()
    entries = doc.get("surfaces") or {}
    for s in man.surfaces:
        d = entries.get(s.name, {})
        m = s.material
        bind = {"normalMap": MapBinding(s.normal_map, True) if s.normal_map else None,
                "heightMap": MapBinding(s.height_map, True) if s.height_map else None}
        for key in ("normalMap", "heightMap"):
            if key not in d:
                continue
            p = d[key]
            if p is None:
                bind[key] = None
            elif base_dir is None:
                if asset_path_problem(p):
                    raise RelightError("RB-PKG-003", Location(file=where, pointer=f"/surfaces/{s.name}/{key}"), path=p)
                maps = man.base_look_maps
                if maps is not None and p not in maps:
                    raise RelightError("RB-PKG-007", Location(file=where, pointer=f"/surfaces/{s.name}/{key}"),
                                       detail=f"no entry for the base look's map path {p!r}")
                bind[key] = MapBinding(p if maps is None else maps[p], True)
            else:
                bind[key] = MapBinding(os.path.join(base_dir, p), False)
        if bind["normalMap"] and bind["heightMap"]:
            raise RelightError("RB-LOOK-004", Location(file=where, pointer=f"/surfaces/{s.name}"), name=s.name)
        uvt = d.get("uvTransform") or {}
        out.surfaces[s.name] = SurfaceEntry(
            base_color=tuple(float(v) for v in d.get("baseColor", m.base_color)),
            reflectivity=float(d.get("reflectivity", m.reflectivity)),
            r0=float(d.get("r0", m.r0)),
            shininess=float(d.get("shininess", m.shininess)),
            normal_map=bind["normalMap"], height_map=bind["heightMap"],
            height_scale=float(d.get("heightScale", s.height_scale)),
            uv_scale=tuple(float(v) for v in uvt.get("scale", (1.0, 1.0))),
            uv_rotation_deg=float(uvt.get("rotationDeg", 0.0)),
            uv_offset=tuple(float(v) for v in uvt.get("offset", (0.0, 0.0))),
            energy_compensation=bool(d.get("energyCompensation", m.energy_compensation)),
        )
    lights = doc.get("lights") or {}
    for l in man.lights:
        d = lights.get(l.name, {})
        out.lights[l.name] = (tuple(float(v) for v in d.get("colorMultiplier", (1.0, 1.0, 1.0))),
                              float(d.get("intensityMultiplier", 1.0)))
    return out


def load_look_file(path: str, man: Manifest) -> EffectiveLook:
    """Read and resolve a look file (map paths relative to its folder, look.md §6)."""
    return resolve_look_doc(read_look(path), man, os.path.dirname(os.path.abspath(path)), path)


# ----------------------------------------------------------------------------------------------
# Materials under a look, the image (§12) and the composite modes (§13)


def _map_bytes(bundle: Bundle, b: MapBinding) -> bytes:
    """bundle.md §12: a regular file within MAX_MAP_FILE_BYTES (RB-MEM-001 above, RB-LOOK-003 for
    a device or FIFO), checked before reading."""
    try:
        if b.in_bundle:
            return bundle.read_file(b.path)
        return read_regular_file(b.path, MAX_MAP_FILE_BYTES)
    except FileTooLarge as e:
        raise RelightError("RB-MEM-001", Location(file=b.path), what=f"map {b.path}", need=e.size, limit=e.limit) from e
    except OSError as e:
        raise RelightError("RB-LOOK-003", Location(file=b.path), path=b.path, detail=f"cannot read: {e}") from e


def effective_materials(bundle: Bundle, look: EffectiveLook, dtype: type = np.float64) -> dict[int, ShadingMaterial]:
    """surface id -> the effective material of that surface under ``look``, its map decoded to
    texel normals. Raises RelightError RB-LOOK-003 for a map that is missing or does not decode."""
    out: dict[int, ShadingMaterial] = {}
    for s in bundle.manifest.surfaces:
        e = look.surfaces[s.name]
        texels = None
        for binding, kind in ((e.normal_map, "normal"), (e.height_map, "height")):
            if binding is not None:
                data = _map_bytes(bundle, binding)
                try:
                    texels = map_texels(data, binding.path, kind, e.height_scale)
                except MapError as err:
                    raise RelightError("RB-LOOK-003", Location(file=binding.path), path=binding.path,
                                       detail=str(err)) from err
        scalar = np.float32 if dtype == np.float32 else float  # the scalars a runtime of that precision holds
        out[s.surface_id] = ShadingMaterial(
            rho=np.asarray(e.base_color, dtype=dtype), r=scalar(e.reflectivity), R0=scalar(e.r0),
            s=scalar(e.shininess), texels=None if texels is None else texels.astype(dtype),
            uv_scale=np.asarray(e.uv_scale, dtype=dtype), theta=scalar(math.fmod(e.uv_rotation_deg, 360.0) * math.pi / 180.0),
            uv_offset=np.asarray(e.uv_offset, dtype=dtype), energy_compensation=e.energy_compensation,
        )
    return out


def direct_image(inp: Inputs, materials: dict[int, ShadingMaterial], lights: list[LightSetup]) -> np.ndarray:
    """§12: D(p) = mean of L_o over the S x S shading subsamples of each pixel; [H, W, 3]."""
    m = inp.manifest
    W, H = m.resolution
    sg, su = m.ss_geometry, m.ss_uv
    S = max(sg, su)
    P = m.page_size
    dt = inp.dtype
    image = np.zeros((H, W, 3), dtype=dt)
    for py in range(H):
        for px in range(W):
            sub = []
            for b in range(S):
                for a in range(S):
                    i, j = px * S + a, py * S + b
                    gx, gy = i * sg // S, j * sg // S
                    ux, uy = i * su // S, j * su // S
                    sid = int(inp.gid[gy, gx])
                    if sid == 0 or sid != int(inp.uid[uy, ux]):
                        sub.append(np.zeros(3, dtype=dt))  # uncovered: L_o = 0 (bundle.md §8.5)
                        continue
                    pairs = [(L, visibility_bits(inp.vis[L.index], L.num_samples, P, gx, gy)) for L in lights]
                    sub.append(shade_subsample(inp.P[gy, gx], inp.N[gy, gx], inp.T[gy, gx], inp.uv[uy, ux],
                                               materials[sid], pairs))
            image[py, px] = _sum(np.stack(sub), axis=0) / dt(S * S)
    return image


# ----------------------------------------------------------------------------------------------
# Indirect re-shading (indirect.md): Dind of delta mode on bundles declaring composite:indirect


def effective_diffuse_albedo(e: SurfaceEntry) -> np.ndarray:
    """rt = rho (1 - r Fbar) with Fbar = R0 + (1 - R0)/21, the cosine-weighted hemispherical mean of
    Schlick's F: 2 int_0^1 (1 - mu)^5 mu dmu = 1/21. float64 [3]."""
    fbar = e.r0 + (1.0 - e.r0) / 21.0
    return np.asarray(e.base_color, dtype=np.float64) * (1.0 - e.reflectivity * fbar)


def reshading_albedo(e: SurfaceEntry) -> np.ndarray:
    """a = rt + r Fbar (indirect.md §4: diffuse plus the colourless specular reflection). float64 [3]."""
    fbar = e.r0 + (1.0 - e.r0) / 21.0
    return effective_diffuse_albedo(e) + e.reflectivity * fbar


def indirect_image(bundle: Bundle, inp: Inputs, look: EffectiveLook, base: EffectiveLook) -> np.ndarray:
    """Dind [H, W, 3] (``inp.dtype``), from the definition: for each pixel, each surface sigma with
    indirect data, c_sigma = (its covered shading subsamples that §11 shades) / S^2 and

        c_sigma/pi ( a'_sigma sum_t w'_t E_{sigma,t} - a_sigma sum_t E_{sigma,t} ),  a = rt + r Fbar,
        w'_t = prod_tau kappa_tau^e_{tau,t},  kappa_tau = rt'_tau / rt_tau (1 where rt_tau = 0)."""
    data = bundle.indirect()
    if data is None:
        raise RelightError("RB-IND-001", Location(file="bundle.usda"), detail="the bundle has no indirect file")
    dt = inp.dtype
    m = inp.manifest
    W, H = m.resolution
    sg, su = m.ss_geometry, m.ss_uv
    S = max(sg, su)
    rt_look = {s.surface_id: effective_diffuse_albedo(look.surfaces[s.name]) for s in m.surfaces}
    rt_base = {s.surface_id: effective_diffuse_albedo(base.surfaces[s.name]) for s in m.surfaces}
    a_look = {s.surface_id: reshading_albedo(look.surfaces[s.name]) for s in m.surfaces}
    a_base = {s.surface_id: reshading_albedo(base.surfaces[s.name]) for s in m.surfaces}
    w = []
    for term in data.terms:
        wt = np.ones(3)
        for sid, e in term.items():
            rb = rt_base[int(sid)]
            kappa = np.array([1.0 if rb[c] == 0 else rt_look[int(sid)][c] / rb[c] for c in range(3)])
            wt = wt * kappa ** int(e)
        w.append(wt.astype(dt))
    image = np.zeros((H, W, 3), dtype=dt)
    for py in range(H):
        for px in range(W):
            count: dict[int, int] = {}
            for b in range(S):
                for a in range(S):
                    i, j = px * S + a, py * S + b
                    gx, gy = i * sg // S, j * sg // S
                    sid = int(inp.gid[gy, gx])
                    if sid == 0 or sid != int(inp.uid[j * su // S, i * su // S]) or not inp.P[gy, gx].any():
                        continue  # uncovered, or at the camera position (§11: shaded as uncovered)
                    count[sid] = count.get(sid, 0) + 1
            for sid, n in sorted(count.items()):
                if sid not in data.E:
                    continue
                E = [data.E[sid][t, py, px].astype(dt) for t in range(len(data.terms))]
                look_sum = np.zeros(3, dtype=dt)
                base_sum = np.zeros(3, dtype=dt)
                for t in range(len(E)):
                    look_sum = look_sum + w[t] * E[t]
                    base_sum = base_sum + E[t]
                bracket = a_look[sid].astype(dt) * look_sum - a_base[sid].astype(dt) * base_sum
                image[py, px] += dt(n) / dt(S * S) / dt(math.pi) * bracket
    return image


def base_look(bundle: Bundle) -> EffectiveLook:
    """The bundle's embedded base look, resolved (its map paths are bundle-root-relative)."""
    if bundle.base_look is None:
        raise ValueError(f"{bundle.path}: the bundle has no base look; delta mode needs composite:delta "
                         "(a beauty image and a base look)")
    return resolve_look_doc(bundle.base_look, bundle.manifest, None, "bundle.usda#baseLook")


def _lights_under(inp: Inputs, look: EffectiveLook) -> list[LightSetup]:
    out = []
    for l in sorted(inp.manifest.lights, key=lambda l: l.index):
        cm, im = look.lights[l.name]
        out.append(light_setup(l, cm, im, inp.c, inp.dtype))
    return out


def render(bundle: Bundle, look: EffectiveLook, mode: str, dtype: type = np.float64,
           inputs: Inputs | None = None, estimator: str = "mc", prefilter: bool = False,
           shading_rate: int | None = None) -> np.ndarray:
    """The image I [H, W, 3] (``dtype``) of ``bundle`` under ``look`` in composite ``mode``
    ('direct' or 'delta', §13). Delta: beauty + (D(look) - D(base look)), bracket first; on a bundle
    declaring composite:indirect, beauty + ((D(look) - D(base look)) + Dind) (indirect.md).

    ``estimator`` ('mc' or 'analytic'), ``prefilter`` and ``shading_rate`` (None = S) are the
    runtime request of spec/analytic.md: D is then :func:`.analytic_oracle.direct_image` (with the
    defaults it is this module's §11/§12 image, computed here)."""
    if mode not in ("direct", "delta"):
        raise ValueError(f"mode must be 'direct' or 'delta', got {mode!r}")
    if mode == "delta" and "composite:delta" not in bundle.manifest.features:
        raise ValueError(f"{bundle.path}: delta mode needs a bundle declaring composite:delta "
                         f"(it declares {sorted(bundle.manifest.features)})")
    inp = inputs if inputs is not None else load_inputs(bundle, dtype)
    direct = direct_image
    S = max(inp.manifest.ss_geometry, inp.manifest.ss_uv)
    if estimator != "mc" or prefilter or shading_rate not in (None, S):
        from . import analytic_oracle

        def direct(i: Inputs, mats: dict[int, ShadingMaterial], lights: list[LightSetup]) -> np.ndarray:
            return analytic_oracle.direct_image(i, mats, lights, estimator, prefilter, shading_rate)
    d_look = direct(inp, effective_materials(bundle, look, dtype), _lights_under(inp, look))
    if mode == "direct":
        check_finite_image(d_look)  # shading.md §12, RB-SHD-001: no pixel beyond float32
        return d_look
    base = base_look(bundle)
    if inp.beauty is None:
        raise ValueError(f"{bundle.path}: delta mode needs a beauty image")
    d_base = direct(inp, effective_materials(bundle, base, dtype), _lights_under(inp, base))
    if "composite:indirect" in bundle.manifest.features:
        # indirect.md: the whole change first, then added to the beauty
        img = inp.beauty + ((d_look - d_base) + indirect_image(bundle, inp, look, base))
    else:
        img = inp.beauty + (d_look - d_base)
    check_finite_image(img)
    return img
