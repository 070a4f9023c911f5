"""The conformance cases: bundle recipes, looks, modes, tolerances and the spec rules each case checks.

Everything here is deterministic data or a deterministic function of it (seeded generators only);
``python -m relight_conformance.build`` turns it into ``conformance/cases/``.

Tolerances. The metric (metric.compare) is the largest |actual - expected| over pixels and
channels, divided by max(peak |expected|, REFERENCE_FLOOR). Each case's tolerance is one of the
named constants below; the builder evaluates every case a second time with the oracle in float32
(inputs widened to float32, float32 arithmetic, sequential float32 sums) and refuses to build a case
whose float32 error is not at least TOLERANCE_MARGIN times below its tolerance. The measured
float32 error is recorded with each case in the manifest.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from relight import synthetic
from relight.format import SPEC_VERSION
from relight.model import BundleData, Light, Material, Surface

from . import textures as tx
from .scenes import Rect, Scene, build, disc_light, disc_samples, look_at, rect_light, translate_scene

__all__ = [
    "CaseSpec", "BundleRecipe", "BUNDLES", "LOOKS", "LOOK_MAPS", "CASES", "GROUPS",
    "TOLERANCES", "TOL_FLOAT32", "TOL_EXACT", "TOL_GRAZING", "TOL_SHARP_LOBE", "TOL_NEAR_CONTACT", "TOL_ENERGY",
    "TOL_ANALYTIC_DIFFUSE", "TOL_ANALYTIC_GRAZING", "TOL_ANALYTIC_TINY", "TOL_ANALYTIC_NEAR", "TOL_ANALYTIC_DISC_CONTACT",
    "TOL_ANALYTIC_LTC",
    "TOL_ANALYTIC_LTC_SHARP", "TOL_ANALYTIC_LTC_GRAZING",
    "TOLERANCE_MARGIN", "REFERENCE_FLOOR", "write_look", "copy_tree", "NO_REJECT_CASE",
]

# ----------------------------------------------------------------------------------------------
# Tolerances

#: Metric denominator floor (radiance units): an all-black expected image is compared absolutely.
#: The cases' images peak between 0.05 and 1e4, so the floor only matters for black images.
REFERENCE_FLOOR = 1e-3
#: Required ratio between a case's tolerance and the error float32 arithmetic alone causes there.
TOLERANCE_MARGIN = 4.0
#: Default (measured float32 errors of the cases: 5e-8 .. 2e-5 of peak). See TOLERANCES for why.
TOL_FLOAT32 = 1e-4
#: composite/delta-identity: the image is the beauty exactly.
TOL_EXACT = 0.0
#: Shininess 1e5 with samples on the lobe's flank (measured float32 error ~2e-3 of peak).
TOL_SHARP_LOBE = 2e-2
#: Lights 2e-4 from the surface (measured float32 error ~1e-4 of peak).
TOL_NEAR_CONTACT = 1e-2
#: Grazing light and view, cosines ~1e-3 (measured float32 error ~1e-5 of peak).
TOL_GRAZING = 1e-3
#: Energy compensation (shading.md §10.2): a runtime's E_spec may be off by eps_E = 2e-3 (a table),
#: moving a pixel by at most eps_E times its diffuse part (<= its peak), on top of TOL_GRAZING.
TOL_ENERGY = 2e-3 + TOL_GRAZING

#: constant name -> (value, why); the manifest carries the text with each case.
TOLERANCES: dict[str, tuple[float, str]] = {
    "TOL_FLOAT32": (TOL_FLOAT32, "float32 evaluation of ~60 operations per sample term (2^-24 each) and sequential "
                    "float32 sums of up to 4096 terms (worst case 2.4e-4 of the sum; measured 5e-8..2e-5 of peak); "
                    "1e-4 admits any float32 order of evaluation and is 40x below an 8-bit display step."),
    "TOL_EXACT": (TOL_EXACT, "shading.md §13: for the base look the bracket D(look) - D(base) is exactly 0, so the "
                  "image is the beauty exactly; no rounding is allowed."),
    "TOL_SHARP_LOBE": (TOL_SHARP_LOBE, "shininess 1e5 on the lobe's flank: d ln D / d(n.h) = s/(n.h) = 1e5, so one "
                       "float32 ulp of n.h near 1 (6e-8) moves D by 6e-3 relative, and a float32 dot product of unit "
                       "vectors is good to ~3 ulps: ~2e-2. Tighter agreement would need n.h in float64 or as "
                       "1 - |n - h|^2/2, which the spec does not require."),
    "TOL_NEAR_CONTACT": (TOL_NEAR_CONTACT, "light 2e-4 from the surface: float32 camera-relative coordinates of size "
                         "~2 round by ~1.2e-7 absolute, 6e-4 of the light-surface distance; 1/dist^2 and the two "
                         "cosines of the nearest samples (which dominate the image) each carry it: ~3e-3. The spec "
                         "requires y in float64 rounded once (§15.1) and no clamping (§15.2); it cannot require more "
                         "of float32."),
    "TOL_ENERGY": (TOL_ENERGY, "shading.md §10.2 lets a runtime tabulate E_spec to within eps_E = 2e-3 of the "
                   "integral (the oracle integrates it, error 3e-8); the diffuse term (1 - r E_spec) rho/pi B1 then "
                   "moves by at most eps_E times the diffuse part of the pixel, at most its peak; plus TOL_GRAZING for "
                   "the grazing float32 arithmetic of these cases."),
    "TOL_GRAZING": (TOL_GRAZING, "cosines ~1e-3: the cosine of a float32 unit direction has absolute error ~2e-7, "
                    "relative ~2e-4 at cos = 1e-3, and the estimator multiplies two or three such factors (cos_i, "
                    "cos_l, n.wo in G): ~5e-4."),
}


GROUPS = {
    "lights": "disc and rect lights, several lights, radiance (normalize, exposure, scale), look multipliers",
    "visibility": "page classes, per-light pages, edge pages, pageSize extremes, padding and don't-care bits",
    "materials": "several surfaces with different materials, look overrides merged field by field",
    "maps": "normal maps (8/16-bit PNG, HALF/FLOAT EXR), height maps, UV transform, wrap and bilinear filtering",
    "supersampling": "ssGeometry / ssUV factors, split factors, coverage at surface edges",
    "precision": "float and half G-buffer channels",
    "composite": "direct and delta modes on the analytic room (relight.synthetic.make_room), delta with "
                 "indirect re-shading (composite:indirect, synthetic terms)",
    "extremes": "numerical extremes: grazing angles, near contact, tiny/huge lights, material limits, bad texels",
    "package": "a bundle packed as one .usdz, or with its files renamed by USD's tools: the same image as its directory form",
    "negative": "invalid bundles, looks and modes, at least one per error rule: the runtime must refuse them "
                "(non-zero exit, a refusal line naming one of the case's rules, no image)",
}


@dataclass(frozen=True)
class CaseSpec:
    """One case. ``id`` is 'group/name'. ``expect`` is 'image' (compare with the oracle) or 'reject'.
    ``spec`` lists the spec sections ('shading.md#11-monte-carlo-estimator') and rule ids the case
    checks; for reject cases ``rules`` are every error rule the input breaks (a refusal naming any
    one of them passes; the builder checks that the validator finds no other)."""

    id: str
    description: str
    bundle: str
    look: str
    mode: str = "direct"
    tolerance: float = TOL_FLOAT32
    tolerance_reason: str = "TOL_FLOAT32"
    spec: tuple[str, ...] = ()
    expect: str = "image"
    rules: tuple[str, ...] = ()
    estimator: str = "mc"  # the runtime request of spec/analytic.md (defaults: the 1.0 image)
    prefilter: bool = False
    shading_rate: int | None = None

    @property
    def group(self) -> str:
        return self.id.split("/", 1)[0]

    def request(self) -> dict:
        """The manifest's request fields (estimator, prefilter, shadingRate), empty for the defaults."""
        if self.estimator == "mc" and not self.prefilter and self.shading_rate is None:
            return {}
        out: dict = {"estimator": self.estimator, "prefilter": self.prefilter}
        if self.shading_rate is not None:
            out["shadingRate"] = self.shading_rate
        return out


@dataclass(frozen=True)
class BundleRecipe:
    """A bundle: ``make()`` returns BundleData written with relight.write_bundle; a negative bundle
    names its ``base`` bundle and a ``mutate(path)`` that breaks the written copy in one way; a
    ``packed`` bundle (name ending in .usdz) is its ``base`` directory packed with relight.pack."""

    make: Callable[[], BundleData] | None = None
    base: str | None = None
    mutate: Callable[[Path], None] | None = None
    packed: bool = False


# ----------------------------------------------------------------------------------------------
# Materials and maps

FLOOR_MAT = Material((0.6, 0.5, 0.4), 0.5, 0.04, 60.0)
LEFT_MAT = Material((0.7, 0.3, 0.2), 0.8, 0.05, 150.0)
RIGHT_MAT = Material((0.2, 0.4, 0.7), 0.2, 0.04, 10.0)
WALL_MAT = Material((0.7, 0.7, 0.72), 0.7, 0.04, 150.0)
SIDE_MAT = Material((0.3, 0.6, 0.35), 0.4, 0.06, 30.0)


def _bumps8() -> bytes:
    return tx.png8_bytes(tx.encode8(tx.bump_normals(16, 2, 1.2)))


def _bumps8_rgba() -> bytes:
    """The 8-bit bumps with an alpha channel of 77 (0.3): §6 ignores alpha, so the color must not be
    multiplied by it (only maps/normal-png8-rgba uses this map, so that bug fails one case)."""
    rgba = np.concatenate([tx.encode8(tx.bump_normals(16, 2, 1.2)), np.full((16, 16, 1), 77, np.uint8)], axis=-1)
    return tx.png8_bytes(rgba)


def _bumps16() -> bytes:
    return tx.png16_bytes(tx.encode16(tx.bump_normals(16, 2, 1.0)))


def _bumps_float() -> bytes:
    n = tx.bump_normals(16, 2, 0.9) * 1.7  # not unit on purpose: §6 normalises EXR texels
    return tx.exr_bytes({c: n[..., k].astype(np.float32) for k, c in enumerate("RGB")})


def _bumps_half_xyz() -> bytes:
    n = tx.bump_normals(12, 3, 0.8)
    return tx.exr_bytes({c: n[..., k].astype(np.float16) for k, c in enumerate("XYZ")})


def _flat8() -> bytes:
    return tx.png8_bytes(np.broadcast_to(np.array(tx.FLAT8, np.uint8), (8, 8, 3)).copy())


def _ridges8() -> bytes:
    return tx.png8_bytes(tx.encode8(tx.ridge_normals(16, 3, 0.6)))


def _height8() -> bytes:
    h = tx.bump_heights(16, 2, 0.5) + 0.5
    return tx.png8_bytes(np.rint(h * 255)[..., None].astype(np.uint8))


def _height16_rgb() -> bytes:
    h = tx.bump_heights(16, 3, 0.5) + 0.5
    r = np.rint(h * 65535).astype(np.uint16)
    g = np.rint((1 - h) * 65535).astype(np.uint16)  # only the first channel is the height (§7)
    b = np.full_like(r, 12345)
    return tx.png16_bytes(np.stack([r, g, b], axis=-1))


def _height_exr() -> bytes:
    h = tx.bump_heights(16, 2, 1.5).astype(np.float32)
    return tx.exr_bytes({"Y": h, "A": np.ones_like(h)})


def _wrap_tiny() -> bytes:
    """3 x 2 texels of very different normals: bilinear weights and repeat wrap are visible."""
    t = np.array([[(0.6, 0.0, 0.8), (0.0, 0.6, 0.8), (-0.6, 0.0, 0.8)],
                  [(0.0, -0.6, 0.8), (0.0, 0.0, 1.0), (0.48, 0.36, 0.8)]], np.float32)
    return tx.exr_bytes({c: t[..., k] for k, c in enumerate("RGB")})


def _bad_texels() -> bytes:
    """Float EXR with a zero-length texel, NaN and Inf texels, a texel pointing into the surface and
    a long (non-unit) one, between well-formed tilted texels (§6, §8, §15.6)."""
    t = np.tile(np.array([0.3, 0.2, 0.93], np.float32), (4, 4, 1))
    t[0, 1] = (0.0, 0.0, 0.0)
    t[1, 2] = (np.nan, 0.1, 0.9)
    t[2, 0] = (np.inf, 0.0, 1.0)
    t[2, 3] = (0.0, 0.0, -1.0)
    t[3, 1] = (-300.0, 100.0, 500.0)
    t[1, 0] = (0.0, -np.inf, -np.inf)
    return tx.exr_bytes({c: t[..., k] for k, c in enumerate("RGB")})


def _tilt8() -> bytes:
    """Every texel tilted 45° towards +T' (the floor's +x)."""
    v = np.array([math.sqrt(0.5), 0.0, math.sqrt(0.5)])
    return tx.png8_bytes(np.broadcast_to(tx.encode8(v), (2, 2, 3)).copy())


def _corrupt_png() -> bytes:
    return b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4


#: looks/maps/<name> -> bytes
LOOK_MAPS: dict[str, Callable[[], bytes]] = {
    "bumps16.png": _bumps16,
    "bumps_float.exr": _bumps_float,
    "bumps_half_xyz.exr": _bumps_half_xyz,
    "flat8.png": _flat8,
    "ridges8.png": _ridges8,
    "height16_rgb.png": _height16_rgb,
    "height.exr": _height_exr,
    "wrap_tiny.exr": _wrap_tiny,
    "bad_texels.exr": _bad_texels,
    "bumps8.png": _bumps8,
    "corrupt.png": _corrupt_png,
    "palette4_normals.png": lambda: _palette_normals4(),
    "height_gray4.png": lambda: _height_gray4(),
    "height_gray_alpha16.png": lambda: _height_gray_alpha16(),
    "gray_alpha8.png": lambda: _gray_alpha8(),
    "height_byte_order.exr": lambda: _height_exr_byte_order(),
    "height_r_over_y.exr": lambda: _height_exr_r_over_y(),
    "height_non_finite.exr": lambda: _height_exr_non_finite(),
    "normal_incomplete.exr": lambda: _normal_exr_incomplete(),
    "height_uint.exr": lambda: _height_exr_uint(),
}

# ----------------------------------------------------------------------------------------------
# Scenes


def _key_light(samples: int = 64, index: int = 0, **kw) -> Light:
    args = dict(center=(0.3, 1.0, -2.5), emit=(0.0, -1.0, 0.6), radius=0.3, samples=samples, seed=11 + index,
                intensity=4.0, color=(1.0, 0.95, 0.85))
    args.update(kw)
    return disc_light("Key", index, **args)


def _occluder() -> Rect:
    return Rect((-0.55, 0.45, -1.6), (0.45, 0.0, 0.0), (0.0, 0.0, -0.45), 0)


def _floor_rects(split: str) -> list[Rect]:
    """The floor y = 0, x in [-1.5, 1.5], z in [-3, 0.5]; 'one' surface, or 'two' halves at x = 0.1."""
    if split == "one":
        return [Rect((-1.5, 0.0, 0.5), (3.0, 0.0, 0.0), (0.0, 0.0, -3.5), 1, uv_span=(3.0, 3.5))]
    return [Rect((-1.5, 0.0, 0.5), (1.6, 0.0, 0.0), (0.0, 0.0, -3.5), 1, uv_span=(1.6, 3.5)),
            Rect((0.1, 0.0, 0.5), (1.4, 0.0, 0.0), (0.0, 0.0, -3.5), 2, uv0=(1.6, 0.0), uv_span=(1.4, 3.5))]


def floor_scene(res=(16, 12), ss=(1, 1), page: int = 4, lights: list[Light] | None = None, split: str = "one",
                occluder: bool = True, precision: dict | None = None, mats: tuple[Material, ...] | None = None,
                eye=(0.0, 1.2, 1.0), target=(0.0, 0.0, -1.0), vfov: float = 60.0, maps: dict | None = None,
                normal_map: str | None = None, visibility=None) -> Scene:
    rects = _floor_rects(split)
    if occluder:
        rects.append(_occluder())
    if split == "one":
        surfaces = [Surface("Floor", 1, mats[0] if mats else FLOOR_MAT, normal_map=normal_map)]
    else:
        m = mats or (LEFT_MAT, RIGHT_MAT)
        surfaces = [Surface("Left", 1, m[0], normal_map=normal_map), Surface("Right", 2, m[1])]
    sc = Scene(look_at(eye, target, res, vfov), res, rects, lights or [_key_light()], surfaces, ss[0], ss[1], page,
               maps=maps or {}, visibility=visibility)
    if precision:
        sc.precision = dict(precision)
    return sc


def wall_scene(res=(24, 18), ss=(2, 2), page: int = 8, normal_map: str | None = None, height_map: str | None = None,
               height_scale: float = 1.0, maps: dict | None = None) -> Scene:
    """A back wall z = -2 (surface 1, UV 3 x 2 units) over a floor (surface 2), a disc light whose
    mirror highlight lands on the wall."""
    rects = [Rect((-1.5, 0.0, -2.0), (3.0, 0.0, 0.0), (0.0, 2.0, 0.0), 1, uv_span=(3.0, 2.0)),
             Rect((-1.5, 0.0, 0.5), (3.0, 0.0, 0.0), (0.0, 0.0, -2.5), 2, uv_span=(3.0, 2.5))]
    light = disc_light("Lamp", 0, center=(0.4, 1.6, -0.6), emit=(-0.1, -0.3, -1.0), radius=0.25, samples=64, seed=5,
                       intensity=3.0)
    surfaces = [Surface("Wall", 1, WALL_MAT, normal_map=normal_map, height_map=height_map, height_scale=height_scale),
                Surface("Floor", 2, FLOOR_MAT)]
    return Scene(look_at((0.0, 1.0, 1.2), (0.0, 0.8, -2.0), res, 60.0), res, rects, [light], surfaces, ss[0], ss[1],
                 page, maps=maps or {})


def _three_lights() -> list[Light]:
    return [
        _key_light(48),
        rect_light("Strip", 1, center=(-0.6, 1.1, -1.3), emit=(0.4, -1.0, 0.2), width=0.9, height=0.25, samples=40,
                   seed=21, intensity=3.0, color=(0.6, 0.75, 1.0), spin_deg=25.0),
        disc_light("Fill", 2, center=(1.2, 0.6, -0.4), emit=(-1.0, -0.5, -0.6), radius=0.15, samples=33, seed=22,
                   intensity=6.0, color=(0.5, 1.0, 0.6)),
    ]


def _room_like() -> Scene:
    """Floor, back wall and left wall: three surfaces with different default materials."""
    res = (18, 14)
    rects = [Rect((-1.5, 0.0, 0.5), (3.0, 0.0, 0.0), (0.0, 0.0, -3.5), 1, uv_span=(3.0, 3.5)),
             Rect((-1.5, 0.0, -3.0), (3.0, 0.0, 0.0), (0.0, 2.0, 0.0), 2, uv_span=(3.0, 2.0)),
             Rect((-1.5, 0.0, 0.5), (0.0, 0.0, -3.5), (0.0, 2.0, 0.0), 3, uv_span=(3.5, 2.0)),
             _occluder()]
    lights = [_key_light(48), disc_light("Side", 1, center=(-1.0, 1.5, -1.0), emit=(-0.3, -0.4, -1.0), radius=0.2,
                                         samples=32, seed=31, intensity=2.5, color=(1.0, 0.8, 0.7))]
    surfaces = [Surface("Floor", 1, FLOOR_MAT), Surface("BackWall", 2, WALL_MAT), Surface("LeftWall", 3, SIDE_MAT)]
    return Scene(look_at((0.3, 1.2, 1.0), (-0.2, 0.5, -1.5), res, 65.0), res, rects, lights, surfaces, 1, 1, 4)


def _far_scene(offset=(0.0, 0.0, 0.0)) -> Scene:
    """A compact scene for half-precision positions: camera-relative |x| <= 3.3, light >= 2.7 away,
    so half rounding stays below 1e-3 of the light distance (RB-GB-009)."""
    res = (16, 12)
    rects = [Rect((-1.0, 0.0, 0.3), (2.0, 0.0, 0.0), (0.0, 0.0, -2.3), 1, uv_span=(2.0, 2.3)),
             Rect((-0.4, 0.6, -0.7), (0.35, 0.0, 0.0), (0.0, 0.0, -0.35), 0)]
    light = disc_light("High", 0, center=(0.2, 3.0, -1.0), emit=(0.0, -1.0, 0.15), radius=0.3, samples=64, seed=41,
                       intensity=12.0)
    mat = Material((0.6, 0.5, 0.4), 0.8, 0.04, 400.0)
    sc = Scene(look_at((0.0, 1.0, 1.0), (0.0, 0.0, -0.8), res, 60.0), res, rects, [light], [Surface("Floor", 1, mat)],
               1, 1, 4, precision={"position": "half", "normal": "half", "tangent": "half", "uv": "float"})
    return translate_scene(sc, offset) if any(offset) else sc


def _grazing_overhead(energy_compensation: bool = False) -> Scene:
    """The grazing-view floor seen from 0.25 above under an overhead rect light, glossy dielectric:
    views from ~80 to 89.9 degrees, where the diffuse term carries the image and E_spec rises from 0.2 to 0.77
    (shading.md §10.1), so energy compensation darkens the far floor by up to a third."""
    res = (16, 12)
    rects = [Rect((-2.0, 0.0, 0.5), (4.0, 0.0, 0.0), (0.0, 0.0, -30.0), 1, uv_span=(4.0, 30.0))]
    light = rect_light("Panel", 0, center=(0.0, 2.5, -6.0), emit=(0.0, -1.0, 0.0), width=3.0, height=3.0, samples=64,
                       seed=53, intensity=4.0)
    mat = Material((0.8, 0.8, 0.8), 0.5, 0.04, 200.0, energy_compensation)
    return Scene(look_at((0.0, 0.25, 1.0), (0.0, 0.0, -4.0), res, 20.0), res, rects, [light],
                 [Surface("Floor", 1, mat)], 2, 2, 4)


def _grazing_view() -> Scene:
    res = (16, 12)
    rects = [Rect((-2.0, 0.0, 0.5), (4.0, 0.0, 0.0), (0.0, 0.0, -30.0), 1, uv_span=(4.0, 30.0))]
    light = rect_light("Low", 0, center=(0.0, 0.3, -16.0), emit=(0.0, -0.05, 1.0), width=3.0, height=0.5, samples=64,
                       seed=51, intensity=20.0)
    mat = Material((0.5, 0.5, 0.5), 1.0, 0.04, 200.0)
    return Scene(look_at((0.0, 0.02, 1.0), (0.0, 0.0, -10.0), res, 12.0), res, rects, [light],
                 [Surface("Floor", 1, mat)], 1, 1, 4)


def _grazing_light() -> Scene:
    light = rect_light("Horizon", 0, center=(0.0, 0.004, -3.5), emit=(0.0, 0.0, 1.0), width=2.0, height=0.006,
                       samples=64, seed=61, intensity=1e5)
    return floor_scene(lights=[light], occluder=False, mats=(Material((0.6, 0.5, 0.4), 0.6, 0.04, 80.0),))


def _touching_parallel() -> Scene:
    light = disc_light("Touch", 0, center=(0.2, 2e-4, -1.0), emit=(0.0, -1.0, 0.0), radius=0.4, samples=64, seed=71,
                       intensity=1000.0)
    return floor_scene(lights=[light], occluder=False)


def _touching_edge() -> Scene:
    # a 0.6 x 0.4 rect tilted 60° from the floor, its lower edge 2e-4 above the floor (scene size ~2)
    tilt = math.radians(60.0)
    emit = (0.0, -math.cos(tilt), math.sin(tilt))
    centre_y = 2e-4 + 0.2 * math.sin(tilt)
    light = rect_light("Lean", 0, center=(0.0, centre_y, -1.6 - 0.2 * math.cos(tilt)), emit=emit, width=0.6,
                       height=0.4, samples=64, seed=72, intensity=2.0)
    return floor_scene(lights=[light], occluder=False)


def _sample_at_point() -> BundleData:
    """One light sample coincides exactly with a stored subsample position (dist = 0, §11/§15.3):
    dyadic numbers make the camera-relative values exact in float32 as well as float64."""
    pts = np.array([[0.0625, -0.125], [0.1, 0.05], [-0.15, 0.02], [0.2, -0.1], [-0.05, 0.11], [0.22, 0.1]])
    light = rect_light("Standing", 0, center=(0.25, 0.125, -1.0), emit=(0.0, 0.0, 1.0), width=0.5, height=0.25,
                       samples=len(pts), seed=0, intensity=2.0, sample_points=pts)
    sc = floor_scene(lights=[light], occluder=False, eye=(0.0, 1.0, 2.0), target=(0.0, 0.0, -1.0),
                     visibility=lambda li, X, Y: np.ones((len(X), len(Y)), bool))
    data = build(sc)
    c = sc.camera.transform[:3, 3]
    world = light.transform @ np.array([pts[0, 0], pts[0, 1], 0.0, 1.0])
    y = world[:3] - c
    P = data.geometry.P
    cov = data.geometry.surface_id != 0
    d = np.where(cov, np.linalg.norm(P.astype(np.float64) - y, axis=-1), np.inf)
    j, i = np.unravel_index(int(np.argmin(d)), d.shape)
    P[j, i] = y.astype(np.float32)
    if not np.array_equal(P[j, i].astype(np.float64), y):
        raise AssertionError("sample position is not exact in float32")
    return data


def _mirror_lobe() -> BundleData:
    """Two surfaces for the shininess extremes, lit by a small disc whose sample 0 sits exactly in
    the mirror direction of one subsample (pixel (8, 6)): there n.h = 1 up to rounding, so the
    shininess-1e5 lobe (half-width ~4e-3 rad) is hit at its peak instead of being missed."""
    placeholder = floor_scene(split="two")
    g = build(placeholder).geometry
    x = g.P[6, 8].astype(np.float64)
    N = g.N[6, 8].astype(np.float64)
    wo = -x / np.linalg.norm(x)
    r = 2 * np.dot(N, wo) * N - wo
    c = placeholder.camera.transform[:3, 3]
    rng = np.random.default_rng(101)
    # sample 0 on the mirror direction; samples 1-6 on the lobe's flank (half-vector angles 1.3e-3 to
    # 3.8e-3 rad, where D falls to exp(-0.08) .. exp(-0.7) of its peak); the rest anywhere on the disc
    flank = [(r_ * math.cos(a), r_ * math.sin(a)) for r_, a in
             ((0.002, 0.3), (0.003, 2.0), (0.004, 3.5), (0.005, 4.4), (0.006, 5.5), (0.0045, 1.1))]
    pts = np.concatenate([[[0.0, 0.0]], flank, disc_samples(9, 0.06, rng)])
    light = disc_light("Mirror", 0, center=tuple(c + x + 0.8 * r), emit=tuple(-r), radius=0.06, samples=16, seed=0,
                       intensity=3.0, sample_points=pts)
    fill = _key_light(32, index=1, intensity=1.0)
    return build(floor_scene(split="two", lights=[light, fill]))


def _behind() -> Scene:
    """Only 'Front' may light the floor: 'Below' is under it (N.wi < 0), 'Away' emits away from it
    (cos_l < 0, one-sided lights) and 'Horizon' is just below the floor's plane where the 45° normal
    map would face it (n.wi > 0 but N.wi < 0: a bump must not let light in from behind)."""
    lights = [
        _key_light(32, index=0, intensity=2.0),
        disc_light("Below", 1, center=(-0.3, -0.6, -1.2), emit=(0.0, 1.0, 0.0), radius=0.3, samples=32, seed=81,
                   intensity=4.0),
        disc_light("Away", 2, center=(0.5, 0.7, -1.0), emit=(0.0, 1.0, 0.2), radius=0.3, samples=32, seed=82,
                   intensity=4.0),
        rect_light("Horizon", 3, center=(4.0, -0.4, -1.2), emit=(-1.0, 0.0, 0.0), width=2.0, height=0.5, samples=32,
                   seed=83, intensity=8.0),
    ]
    return floor_scene(lights=lights, occluder=False, normal_map="maps/tilt8.png", maps={"maps/tilt8.png": _tilt8()})


def _tangent_near_normal() -> Scene:
    # |N.T| = 0.9985 before half rounding (<= 0.999 after it, RB-GB-007)
    c = 0.9985
    T = np.array([math.sqrt(1 - c * c), c, 0.0])

    def shading(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.tile([0.0, 1.0, 0.0], (len(X), 1)), np.tile(T, (len(X), 1))

    sc = floor_scene(normal_map="maps/bumps8.png", maps={"maps/bumps8.png": _bumps8()})
    sc.rects[0].shading = shading
    return sc


def _visibility_split(li: int, X: np.ndarray, Y: np.ndarray):
    """Light 1 is blocked for x < -0.2 (a prescribed wall); light 0 is ray cast."""
    if li == 0:
        return None
    return np.broadcast_to((X[:, 0] >= -0.2)[:, None], (len(X), len(Y))).copy()


def _per_light_classes() -> BundleData:
    lights = [_key_light(40), disc_light("Wall", 1, center=(-0.2, 1.4, -0.8), emit=(0.0, -1.0, 0.0), radius=0.2,
                                         samples=24, seed=91, intensity=2.0, color=(0.7, 0.8, 1.0))]
    return build(floor_scene(lights=lights, visibility=_visibility_split))


def _padding_bits() -> BundleData:
    """40 samples (2 words, 24 padding bits): set every don't-care bit to 1 — padding bits
    (RB-VIS-009: readers MUST ignore them), bits of uncovered subsamples and spatial padding."""
    sc = floor_scene(res=(15, 11), lights=[_key_light(40)], page=4)
    data = build(sc)
    vis = data.visibility[0]
    pool = vis.pool
    pool[..., -1] |= np.uint32(~np.uint32((1 << 8) - 1))
    p = data.page_size
    cov = data.geometry.surface_id != 0
    hs, ws = cov.shape
    for py, px in np.argwhere(vis.page_class == 2):
        page = pool[int(vis.page_index[py, px])]
        for r in range(p):
            for cc in range(p):
                y, x = py * p + r, px * p + cc
                if y >= hs or x >= ws or not cov[y, x]:
                    page[r, cc] = 0xFFFFFFFF
    return data


def _room(**kw) -> BundleData:
    """make_room with a base look whose numbers are exactly the float32 defaults stored in the
    manifest, so the base look and the defaults are identical inputs (composite/delta-identity)."""
    data = synthetic.make_room(**kw)
    f32 = lambda v: float(np.float32(v))  # noqa: E731
    for s in data.surfaces:
        m = s.material
        s.material = Material(tuple(f32(v) for v in m.base_color), f32(m.reflectivity), f32(m.r0), f32(m.shininess))
        e = data.base_look["surfaces"][s.name]
        e.update(baseColor=list(s.material.base_color), reflectivity=s.material.reflectivity, r0=s.material.r0,
                 shininess=s.material.shininess)
    return data


#: Indirect terms of the composite:indirect room (ids: Floor 1, BackWall 2, LeftWall 3): the constant
#: term, first order on three surfaces, second order on the floor, a cross term and a third-order one.
INDIRECT_TERMS = [{}, {1: 1}, {2: 1}, {3: 1}, {1: 2}, {1: 1, 2: 1}, {1: 2, 2: 1}]
#: Only higher orders besides the constant term: every weight is a power >= 2 (exponents multiply).
INDIRECT_TERMS_HIGH = [{}, {1: 2}, {2: 3}, {1: 1, 2: 2}]


def _room_indirect(terms: list[dict[int, int]] = INDIRECT_TERMS, storage: str = "half",
                   black_floor: bool = False) -> BundleData:
    """The analytic room (ssGeometry 1, ssUV 2: fractional coverage at surface edges) with indirect
    terms; ``black_floor``: the base look's floor is black (rt = 0, kappa := 1)."""
    data = _room(width=12, height=16, ss_geometry=1, ss_uv=2, samples=16, page_size=8, rect_light=True)
    if black_floor:
        data.base_look["surfaces"]["Floor"]["baseColor"] = [0.0, 0.0, 0.0]
    data.indirect = synthetic.make_indirect(data, terms, storage, seed=5)
    return data


def _with_beauty(data: BundleData) -> BundleData:
    """Attach a smooth synthetic beauty and a base look (the defaults), for negative cases needing
    composite:delta."""
    W, H = data.resolution
    yy, xx = np.mgrid[0:H, 0:W]
    data.beauty = np.stack([0.1 + 0.01 * xx, 0.1 + 0.01 * yy, np.full_like(xx, 0.12, dtype=float)], -1).astype(np.float32)
    data.base_look = {"relightLook": "1.0",
                      "surfaces": {s.name: {"shininess": float(np.float32(s.material.shininess))} for s in data.surfaces}}
    return data


def _neg_base() -> BundleData:
    lights = [_key_light(24), rect_light("Strip", 1, center=(-0.6, 1.1, -1.3), emit=(0.4, -1.0, 0.2), width=0.9,
                                         height=0.25, samples=8, seed=21, intensity=3.0)]
    sc = floor_scene(res=(8, 6), lights=lights, normal_map="maps/bumps8.png", maps={"maps/bumps8.png": _bumps8()})
    return _with_beauty(build(sc))


# ----------------------------------------------------------------------------------------------
# Mutations for negative bundles (one defect each)


def _edit_text(path: Path, old: str, new: str) -> None:
    p = path / "bundle.usda"
    s = p.read_text()
    if old not in s:
        raise ValueError(f"{old!r} not in {p}")
    p.write_text(s.replace(old, new, 1))


def _edit_exr(path: Path, rel: str, fn: Callable[[dict], None]) -> None:
    from relight.exrio import parse_header, read_channels, write_exr

    data = (path / rel).read_bytes()
    ch = read_channels(data, parse_header(data))
    fn(ch)
    write_exr(path / rel, ch)


def _edit_layer(path: Path, fn: Callable) -> None:
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(path / "bundle.usda"))
    fn(layer)
    layer.Save()


def _mut_version(p: Path) -> None:
    _edit_text(p, f'specVersion = "{SPEC_VERSION}"', 'specVersion = "2.0.0"')


def _mut_feature(p: Path) -> None:
    _edit_text(p, '"light:disk"', '"light:disk", "light:sphere"')


def _mut_undeclared(p: Path) -> None:
    _edit_text(p, '"light:rect", ', "")


def _mut_page_past_pool(p: Path) -> None:
    def f(ch: dict) -> None:
        cls, idx = ch["L000.class"], ch["L000.page"]
        y, x = np.argwhere(cls == 2)[0]
        idx[y, x] = 7  # the pool has fewer pages
    _edit_exr(p, "visibility/page_table.exr", f)


def _mut_nan(p: Path) -> None:
    def f(ch: dict) -> None:
        y, x = np.argwhere(ch["surface_id"] != 0)[3]
        ch["P.X"][y, x] = np.nan
    _edit_exr(p, "gbuffer/geometry.exr", f)


def _lengthen(vector: str) -> Callable[[Path], None]:
    """A mutation scaling the stored geometry vector ``vector`` ("N" or "T") to length 1.5."""
    def mutate(p: Path) -> None:
        def f(ch: dict) -> None:
            for c in (f"{vector}.X", f"{vector}.Y", f"{vector}.Z"):
                ch[c] = (ch[c] * 1.5).astype(ch[c].dtype)
        _edit_exr(p, "gbuffer/geometry.exr", f)
    return mutate


def _mut_no_camera(p: Path) -> None:
    def f(layer) -> None:
        del layer.GetPrimAtPath("/Bundle").nameChildren["Camera"]
    _edit_layer(p, f)


def _mut_truncate(p: Path) -> None:
    f = p / "gbuffer" / "geometry.exr"
    b = f.read_bytes()
    f.write_bytes(b[: len(b) // 2])


def _mut_missing_map(p: Path) -> None:
    (p / "maps" / "bumps8.png").unlink()


def _mut_escape(p: Path) -> None:
    def f(layer) -> None:
        d = dict(layer.customLayerData)
        rl = dict(d["relight"])
        look = json.loads(rl["baseLook"])
        look["surfaces"]["Floor"]["normalMap"] = "../outside.png"
        rl["baseLook"] = json.dumps(look, sort_keys=True)
        d["relight"] = rl
        layer.customLayerData = d
    _edit_layer(p, f)


def _edit_relight(path: Path, fn: Callable[[dict], None]) -> None:
    """Edit the manifest's customLayerData ``relight`` dictionary in place."""
    def f(layer) -> None:
        d = dict(layer.customLayerData)
        rl = dict(d["relight"])
        fn(rl)
        d["relight"] = rl
        layer.customLayerData = d
    _edit_layer(path, f)


def _set_attr(path: Path, attr: str, value: object) -> None:
    """Set the authored value of an existing attribute, e.g. '/Bundle/Lights/Key.inputs:radius'."""
    def f(layer) -> None:
        spec = layer.GetAttributeAtPath(attr)
        if spec is None:
            raise ValueError(f"no attribute {attr} in {path}")
        spec.default = value
    _edit_layer(path, f)


def _get_attr(path: Path, attr: str) -> object:
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(path / "bundle.usda"))  # held: a spec is valid only while its layer lives
    return layer.GetAttributeAtPath(attr).default


def _edit_sample(p: Path, light: str, k: int, value: tuple[float, float]) -> None:
    from pxr import Gf, Vt

    attr = f"/Bundle/Lights/{light}.relight:samples"
    s = list(_get_attr(p, attr))
    s[k] = Gf.Vec2d(*value)
    _set_attr(p, attr, Vt.Vec2dArray(s))


def _first_covered(ch: dict) -> tuple[int, int]:
    y, x = np.argwhere(ch["surface_id"] != 0)[0]
    return int(y), int(x)


def _mut_version_malformed(p: Path) -> None:
    _edit_relight(p, lambda rl: rl.update(specVersion="1.0"))


def _mut_version_old(p: Path) -> None:
    _edit_relight(p, lambda rl: rl.update(specVersion="0.9.0"))


def _mut_manifest_truncated(p: Path) -> None:
    f = p / "bundle.usda"
    s = f.read_text()
    f.write_text(s[: len(s) // 2])


def _mut_default_prim(p: Path) -> None:
    def f(layer) -> None:
        layer.defaultPrim = "Scene"
    _edit_layer(p, f)


def _mut_meters_per_unit(p: Path) -> None:
    def f(layer) -> None:
        layer.pseudoRoot.SetInfo("metersPerUnit", 0.0)
    _edit_layer(p, f)


def _mut_no_page_size(p: Path) -> None:
    _edit_relight(p, lambda rl: rl.pop("pageSize"))


def _mut_focal_zero(p: Path) -> None:
    _set_attr(p, "/Bundle/Camera.focalLength", 0.0)


def _mut_resolution_zero(p: Path) -> None:
    from pxr import Gf

    _edit_relight(p, lambda rl: rl.update(resolution=Gf.Vec2i(0, 6)))


def _mut_no_lights(p: Path) -> None:
    def f(layer) -> None:
        lights = layer.GetPrimAtPath("/Bundle/Lights")
        for name in list(lights.nameChildren.keys()):
            del lights.nameChildren[name]
    _edit_layer(p, f)
    for pool in sorted((p / "visibility").glob("light_*.exr")):  # unreferenced now
        pool.unlink()


def _mut_radius_zero(p: Path) -> None:
    """Radius 0 with every sample at the centre (inside a zero disc): only the size rule is broken."""
    from pxr import Gf, Vt

    _set_attr(p, "/Bundle/Lights/Key.inputs:radius", 0.0)
    attr = "/Bundle/Lights/Key.relight:samples"
    _set_attr(p, attr, Vt.Vec2dArray([Gf.Vec2d(0.0, 0.0)] * len(_get_attr(p, attr))))


def _mut_intensity_negative(p: Path) -> None:
    _set_attr(p, "/Bundle/Lights/Key.inputs:intensity", -1.0)


def _mut_exposure_over(p: Path) -> None:
    _set_attr(p, "/Bundle/Lights/Key.inputs:exposure", 65.0)  # bundle.md §6.1: exposure in [-64, 64]


def _mut_exposure_bright(p: Path) -> None:
    # a valid light near the RB-LIT-007 bound: (A/N) L_e = 0.95 * 4 * 2^55 / 24 = 5.7e15 <= 2^60
    _set_attr(p, "/Bundle/Lights/Key.inputs:exposure", 55.0)


def _mut_color_temperature(p: Path) -> None:
    from pxr import Sdf

    def f(layer) -> None:
        a = Sdf.AttributeSpec(layer.GetPrimAtPath("/Bundle/Lights/Key"), "inputs:enableColorTemperature",
                              Sdf.ValueTypeNames.Bool)
        a.default = True
    _edit_layer(p, f)


def _mut_light_shear(p: Path) -> None:
    from pxr import Gf

    attr = "/Bundle/Lights/Key.xformOp:transform"
    m = Gf.Matrix4d(_get_attr(p, attr))
    m.SetRow(0, m.GetRow(0) * 2.0)  # the light's local x axis (USD row vectors) twice as long as y
    _set_attr(p, attr, m)


def _mut_light_index_gap(p: Path) -> None:
    """Light indices 0 and 2; the page table channels follow, so only RB-LIT-006 is broken."""
    _set_attr(p, "/Bundle/Lights/Strip.relight:lightIndex", 2)

    def f(ch: dict) -> None:
        for k in ("class", "page"):
            ch[f"L002.{k}"] = ch.pop(f"L001.{k}")
    _edit_exr(p, "visibility/page_table.exr", f)


def _mut_no_samples(p: Path) -> None:
    from pxr import Vt

    _set_attr(p, "/Bundle/Lights/Strip.relight:samples", Vt.Vec2dArray())


def _mut_sample_outside(p: Path) -> None:
    _edit_sample(p, "Key", 0, (0.6, 0.0))  # radius 0.3


def _mut_sample_nan(p: Path) -> None:
    _edit_sample(p, "Key", 3, (math.nan, 0.1))


def _mut_duplicate_surface_id(p: Path) -> None:
    from pxr import Sdf

    def f(layer) -> None:
        if not Sdf.CopySpec(layer, "/Bundle/Surfaces/Floor", layer, "/Bundle/Surfaces/Floor2"):
            raise ValueError("CopySpec failed")
    _edit_layer(p, f)


def _mut_undeclared_surface_id(p: Path) -> None:
    def f(ch: dict) -> None:
        ch["surface_id"][_first_covered(ch)] = 5  # ssGeometry = ssUV: the same subsample in both
    _edit_exr(p, "gbuffer/geometry.exr", f)
    _edit_exr(p, "gbuffer/uv.exr", f)


def _mut_reflectivity(p: Path) -> None:
    _set_attr(p, "/Bundle/Surfaces/Floor.relight:reflectivity", 1.5)


def _mut_missing_channel(p: Path) -> None:
    _edit_exr(p, "gbuffer/geometry.exr", lambda ch: ch.pop("T.Z"))


def _mut_gbuffer_size(p: Path) -> None:
    def f(ch: dict) -> None:
        for k in ch:
            ch[k] = ch[k][:, :-1].copy()
    _edit_exr(p, "gbuffer/geometry.exr", f)


def _mut_tangent_parallel(p: Path) -> None:
    def f(ch: dict) -> None:
        at = _first_covered(ch)
        for a in "XYZ":
            ch[f"T.{a}"][at] = ch[f"N.{a}"][at]
    _edit_exr(p, "gbuffer/geometry.exr", f)


def _mut_precision_mismatch(p: Path) -> None:
    _edit_relight(p, lambda rl: rl.update(precision={**rl["precision"], "normal": "float"}))  # stored half


def _mut_uv_half(p: Path) -> None:
    """UV declared and stored as half (consistently, so only RB-GB-010 is broken)."""
    _edit_relight(p, lambda rl: rl.update(precision={**rl["precision"], "uv": "half"}))

    def f(ch: dict) -> None:
        for c in ("UV.U", "UV.V"):
            ch[c] = ch[c].astype(np.float16)
    _edit_exr(p, "gbuffer/uv.exr", f)


def _mut_page_table_channel(p: Path) -> None:
    _edit_exr(p, "visibility/page_table.exr", lambda ch: ch.pop("L001.page"))


def _mut_page_class(p: Path) -> None:
    def f(ch: dict) -> None:
        cls = ch["L000.class"]
        y, x = np.argwhere(cls == 1)[0]  # a lit page: its page index is already 0xFFFFFFFF
        cls[y, x] = 3
    _edit_exr(p, "visibility/page_table.exr", f)


def _mut_pool_words(p: Path) -> None:
    def f(ch: dict) -> None:
        ch["w001"] = np.zeros_like(ch["w000"])  # 24 samples need one word
    _edit_exr(p, "visibility/light_000.exr", f)


def _mut_mixed_pages(n: int) -> Callable[[Path], None]:
    def mutate(p: Path) -> None:
        _set_attr(p, "/Bundle/Lights/Key.relight:mixedPages", n)
    return mutate


def _mut_page_size_zero(p: Path) -> None:
    _edit_relight(p, lambda rl: rl.update(pageSize=0))


def _mut_beauty_nan(p: Path) -> None:
    def f(ch: dict) -> None:
        ch["G"][1, 2] = np.nan
    _edit_exr(p, "beauty/beauty.exr", f)


def _mut_no_beauty(p: Path) -> None:
    def f(rl: dict) -> None:
        files = dict(rl["files"])
        del files["beauty"]
        rl["files"] = files
    _edit_relight(p, f)
    shutil.rmtree(p / "beauty")


def _mut_no_base_look(p: Path) -> None:
    _edit_relight(p, lambda rl: rl.pop("baseLook"))


def _mut_indirect_no_terms(p: Path) -> None:
    _edit_relight(p, lambda rl: rl.pop("indirectTerms"))


def _mut_indirect_exponent_zero(p: Path) -> None:
    def f(rl: dict) -> None:
        rl["indirectTerms"] = rl["indirectTerms"].replace('{"3": 1}', '{"3": 0}', 1)
    _edit_relight(p, f)


def _mut_indirect_size(p: Path) -> None:
    def f(ch: dict) -> None:
        for k in list(ch):
            ch[k] = np.ascontiguousarray(ch[k][:, :-1])  # one column short: (W - 1) x H
    _edit_exr(p, "indirect/indirect.exr", f)


def _mut_indirect_missing_channel(p: Path) -> None:
    _edit_exr(p, "indirect/indirect.exr", lambda ch: ch.pop("E.2.5.G"))


def _mut_indirect_negative(p: Path) -> None:
    def f(ch: dict) -> None:
        y, x = np.argwhere(ch["E.1.1.R"] > 0)[0]
        ch["E.1.1.R"][y, x] = -0.25
    _edit_exr(p, "indirect/indirect.exr", f)


def _mut_indirect_nan(p: Path) -> None:
    def f(ch: dict) -> None:
        y, x = np.argwhere(ch["E.2.0.B"] > 0)[0]
        ch["E.2.0.B"][y, x] = np.nan
    _edit_exr(p, "indirect/indirect.exr", f)


def _mut_zip(deflate: bool) -> Callable[[Path], None]:
    """Replace the directory copy ``p`` by a plain zip of its files named .usdz, bundle.usda first,
    without USDZ's 64-byte alignment; ``deflate``: members deflate-compressed at level 0 (stored
    deflate blocks, so the bytes do not depend on zlib's version)."""
    import zipfile

    def mutate(p: Path) -> None:
        files = sorted((f.relative_to(p).as_posix() for f in p.rglob("*") if f.is_file()),
                       key=lambda f: (f != "bundle.usda", f))
        data = {f: (p / f).read_bytes() for f in files}
        shutil.rmtree(p)
        with zipfile.ZipFile(p, "w") as z:
            for f in files:
                info = zipfile.ZipInfo(f, date_time=(2000, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED if deflate else zipfile.ZIP_STORED
                z.writestr(info, data[f], compresslevel=0 if deflate else None)
    return mutate


def _mut_relocate_files(p: Path) -> None:
    """What USD's packaging tools do to a bundle (bundle.md §2.3): UsdUtils.ModifyAssetPaths gives
    every file named by an asset value a new name, and the files move with it. The base look's map
    paths inside its JSON text stay as written; only baseLookMaps says where those maps now are."""
    from pxr import Sdf, UsdUtils

    layer = Sdf.Layer.FindOrOpen(str(p / "bundle.usda"))
    moved: dict[str, str] = {}

    def move(path: str) -> str:
        moved[path] = "relocated/" + path.replace("/", "-")
        return moved[path]

    UsdUtils.ModifyAssetPaths(layer, move)
    layer.Save()
    (p / "relocated").mkdir()
    for old, new in sorted(moved.items()):
        (p / old).rename(p / new)
    for d in sorted((d for d in p.rglob("*") if d.is_dir()), reverse=True):
        if not any(d.iterdir()):
            d.rmdir()


def _mut_base_look_maps_key(p: Path) -> None:
    """The base look binds maps/bumps8.png, but baseLookMaps names that file under another key."""
    from pxr import Sdf

    def f(rl: dict) -> None:
        look = json.loads(rl["baseLook"])
        look["surfaces"]["Floor"]["normalMap"] = "maps/bumps8.png"
        rl["baseLook"] = json.dumps(look, sort_keys=True)
        rl["baseLookMaps"] = {"maps/bumps.png": Sdf.AssetPath("maps/bumps8.png")}
    _edit_relight(p, f)


# ----------------------------------------------------------------------------------------------
# Spec 1.0.1 clarifications (issue 10 §3): PNG codes, EXR channel choice, non-finite heights,
# x = 0, /Bundle transforms, attribute value types, duplicate features, non-Scope surfaces

#: gAMA 0.45455 and sRGB chunks: shading.md §6.1 says a map decoder ignores both.
_PNG_GAMMA = tx.png_chunk(b"gAMA", (45455).to_bytes(4, "big")) + tx.png_chunk(b"sRGB", b"\0")


def _palette_normals4() -> bytes:
    """8x8 texels of a 4-bit palette PNG: 16 normals tilted 0.25..0.75 rad in 16 directions, with
    tRNS alpha 0..240 and gAMA/sRGB chunks. The codes are the palette entries' RGB (§6.1)."""
    k = np.arange(16)
    ang, tilt = 2 * np.pi * k / 16, 0.25 + 0.5 * (k % 4) / 3
    palette = tx.encode8(np.stack([np.sin(tilt) * np.cos(ang), np.sin(tilt) * np.sin(ang), np.cos(tilt)], -1))
    j, i = np.mgrid[0:8, 0:8]
    chunks = tx.png_chunk(b"PLTE", palette.tobytes()) + tx.png_chunk(b"tRNS", bytes(range(0, 256, 16))) + _PNG_GAMMA
    return tx.png_raw_bytes((3 * i + 5 * j) % 16, 4, 3, chunks)


def _height_gray4() -> bytes:
    """16x16 4-bit gray heights with gAMA/sRGB chunks: Z = c / 15 (§6.1, §7)."""
    return tx.png_raw_bytes(np.rint((tx.bump_heights(16, 2, 0.5) + 0.5) * 15).astype(np.int64), 4, 0, _PNG_GAMMA)


def _height_gray_alpha16() -> bytes:
    """16-bit gray + alpha, alpha varying from 0 to 65535: the height is the gray sample (§6.1, §7)."""
    h = tx.bump_heights(16, 3, 0.5) + 0.5
    return tx.png_raw_bytes(np.stack([np.rint(h * 65535), np.rint((1 - h) * 65535)], -1).astype(np.int64), 16, 4)


def _gray_alpha8() -> bytes:
    """8-bit gray + alpha: no three color samples, so not a normal map (§6, RB-LOOK-003)."""
    return tx.png_raw_bytes(np.full((4, 4, 2), 200, np.int64), 8, 4)


def _height_exr_byte_order() -> bytes:
    """Height channel 'Z' (HALF): the UINT channel '1' is ignored and 'Z' (0x5A) sorts before 'a'
    and 'y' byte-wise (§7); 'a' and 'y' hold other height fields."""
    h = tx.bump_heights(16, 2, 1.5)
    return tx.exr_bytes({"1": np.full(h.shape, 7, np.uint32), "Z": h.astype(np.float16),
                         "a": (-h.T).astype(np.float32), "y": (2.0 * h[::-1]).astype(np.float32)})


def _height_exr_r_over_y() -> bytes:
    """Channels B, R, Y: a height map uses R (§7), not Y and not the first name."""
    h = tx.bump_heights(16, 3, 1.0).astype(np.float32)
    other = tx.bump_heights(16, 2, 1.5).astype(np.float32)  # another pattern (the bumps are symmetric in x, y)
    return tx.exr_bytes({"B": -other, "R": h, "Y": other})


def _height_exr_non_finite() -> bytes:
    """Y heights with NaN, +Inf and -Inf texels (one on the wrap edge): each flattens its four
    neighbours' normals, §7."""
    h = tx.bump_heights(16, 2, 1.5).astype(np.float32)
    h[3, 5], h[9, 12], h[12, 2], h[0, 15] = np.nan, np.inf, -np.inf, np.nan
    return tx.exr_bytes({"Y": h})


def _normal_exr_incomplete() -> bytes:
    """R, G, X, Y FLOAT and a UINT B: neither R G B nor X Y Z is a complete HALF/FLOAT set (§6)."""
    one = np.ones((4, 4), np.float32)
    return tx.exr_bytes({"R": 0 * one, "G": 0 * one, "B": np.ones((4, 4), np.uint32), "X": 0 * one, "Y": 0 * one})


def _height_exr_uint() -> bytes:
    """A height map EXR whose only channel is UINT (§7: no HALF/FLOAT channel, RB-LOOK-003)."""
    return tx.exr_bytes({"Y": np.full((4, 4), 3, np.uint32)})


def _subsample_at_camera() -> BundleData:
    """floor-disc with one covered geometry subsample moved to x = 0, the camera position (§11)."""
    data = build(floor_scene())
    cov = np.argwhere(data.geometry.surface_id != 0)
    j, i = cov[len(cov) // 2]
    data.geometry.P[j, i] = 0.0
    return data


#: /Bundle's transform for lights/bundle-prim-transform: 20° about +Y, then a translation (3, -1, 7);
#: USD row-vector form, rows = images of local X, Y, Z and the translation.
_BUNDLE_XFORM = "( (0.9396926207859084, 0, -0.3420201433256687, 0), (0, 1, 0, 0), " \
                "(0.3420201433256687, 0, 0.9396926207859084, 0), (3, -1, 7, 1) )"


def _mut_bundle_xform(p: Path) -> None:
    _edit_text(p, 'def Xform "Bundle"\n{\n', 'def Xform "Bundle"\n{\n'
               f"    matrix4d xformOp:transform = {_BUNDLE_XFORM}\n"
               '    uniform token[] xformOpOrder = ["xformOp:transform"]\n\n')


#: Light and material attributes authored with other numeric types than the tables' (bundle.md
#: §4.3): each value is read as a number, widened to float64.
_NUMBER_TYPES = (
    ("color3f inputs:color = (1, 0.95, 0.85)", "double3 inputs:color = (1, 0.95, 0.85)"),
    ("float inputs:exposure = 0", "half inputs:exposure = 0.5"),
    ("float inputs:intensity = 4", "int inputs:intensity = 3"),
    ("bool inputs:normalize = 0", "int inputs:normalize = 0"),
    ("float inputs:radius = 0.3", "double inputs:radius = 0.3"),
    ("custom double2[] relight:samples", "custom float2[] relight:samples"),
    ("custom color3f relight:baseColor = (0.6, 0.5, 0.4)", "custom color3d relight:baseColor = (0.6, 0.5, 0.4)"),
    ("custom float relight:r0 = 0.04", "custom double relight:r0 = 0.04"),
    ("custom float relight:reflectivity = 0.5", "custom half relight:reflectivity = 0.75"),
    ("custom float relight:shininess = 60", "custom int relight:shininess = 45"),
    ("custom int relight:surfaceId = 1", "custom int64 relight:surfaceId = 1"),
)


def _mut_number_types(p: Path) -> None:
    for old, new in _NUMBER_TYPES:
        _edit_text(p, old, new)


def _mut_duplicate_feature(p: Path) -> None:
    _edit_text(p, '"light:disk", ', '"light:disk", "light:disk", ')


def _mut_surface_not_scope(p: Path) -> None:
    """An Xform child of /Bundle/Surfaces with complete surface attributes (bundle.md §7)."""
    _edit_text(p, '    def Scope "Surfaces"\n    {\n', '    def Scope "Surfaces"\n    {\n'
               '        def Xform "Trim"\n        {\n'
               '            custom color3f relight:baseColor = (0.5, 0.5, 0.5)\n'
               '            custom float relight:r0 = 0.04\n            custom float relight:reflectivity = 0.5\n'
               '            custom float relight:shininess = 10\n            custom int relight:surfaceId = 2\n'
               '        }\n\n')


def _mut_energy_undeclared(p: Path) -> None:
    _edit_text(p, ', "material:energyCompensation"', "")


def _mut_energy_type(p: Path) -> None:
    _edit_text(p, "bool relight:energyCompensation = 1", 'string relight:energyCompensation = "yes"')


def _mut_radius_string(p: Path) -> None:
    _edit_text(p, "float inputs:radius = 0.3", 'string inputs:radius = "0.3"')


def _mut_aperture_inf(p: Path) -> None:
    s = (p / "bundle.usda").read_text()
    line = next(ln for ln in s.splitlines() if "float verticalAperture = " in ln)
    _edit_text(p, line, line.split("=")[0] + "= inf")


# ----------------------------------------------------------------------------------------------
# Bundles

BUNDLES: dict[str, BundleRecipe] = {
    # lights
    "floor-disc": BundleRecipe(lambda: build(floor_scene())),
    "floor-rect": BundleRecipe(lambda: build(floor_scene(lights=[rect_light(
        "Panel", 0, center=(-0.2, 1.2, -1.5), emit=(0.3, -1.0, 0.4), width=0.8, height=0.3, samples=64, seed=12,
        intensity=5.0, spin_deg=20.0)]))),
    "floor-three-lights": BundleRecipe(lambda: build(floor_scene(lights=_three_lights()))),
    "floor-radiance": BundleRecipe(lambda: build(floor_scene(lights=[
        _key_light(48, normalize=True, exposure=1.5, scale=2.5, radius=0.12, spin_deg=30.0, color=(1.0, 0.8, 0.6),
                   intensity=3.0),
        rect_light("Dim", 1, center=(-0.7, 0.9, -1.0), emit=(0.5, -1.0, -0.2), width=0.8, height=0.6, samples=32,
                   seed=13, intensity=4.0, exposure=-1.0, scale=0.5)]))),
    # visibility
    "floor-classes": BundleRecipe(lambda: build(floor_scene(page=2))),
    "floor-per-light": BundleRecipe(_per_light_classes),
    "floor-edge-pages": BundleRecipe(lambda: build(floor_scene(res=(17, 11), ss=(2, 2), page=5))),
    "floor-padding-bits": BundleRecipe(_padding_bits),
    "floor-page1": BundleRecipe(lambda: build(floor_scene(res=(8, 6), page=1, lights=[_key_light(36)]))),
    # materials
    "room-like": BundleRecipe(lambda: build(_room_like())),
    # maps
    "wall": BundleRecipe(lambda: build(wall_scene())),
    "wall-normal8": BundleRecipe(lambda: build(wall_scene(normal_map="maps/bumps8_rgba.png",
                                                          maps={"maps/bumps8_rgba.png": _bumps8_rgba()}))),
    "wall-height8": BundleRecipe(lambda: build(wall_scene(height_map="maps/height8.png", height_scale=4.0,
                                                          maps={"maps/height8.png": _height8()}))),
    # supersampling
    "ss-2-2": BundleRecipe(lambda: build(floor_scene(res=(12, 9), ss=(2, 2), split="two"))),
    "ss-1-3": BundleRecipe(lambda: build(floor_scene(res=(10, 8), ss=(1, 3), split="two", page=3,
                                                     normal_map="maps/bumps8.png", maps={"maps/bumps8.png": _bumps8()}))),
    "ss-4-2": BundleRecipe(lambda: build(floor_scene(res=(8, 6), ss=(4, 2), split="two", page=8))),
    "ss-16-2": BundleRecipe(lambda: build(floor_scene(res=(3, 2), ss=(16, 2), split="two", page=16, vfov=25.0,
                                                      target=(0.0, 0.0, -1.5), lights=[_key_light(16)]))),
    # precision
    "floor-float": BundleRecipe(lambda: build(floor_scene(precision={"position": "float", "normal": "float",
                                                                     "tangent": "float", "uv": "float"}))),
    "floor-half": BundleRecipe(lambda: build(_far_scene())),
    # composite (the analytic room)
    "room": BundleRecipe(lambda: _room(width=16, height=20, samples=32, page_size=8, rect_light=True)),
    "room-curved-split": BundleRecipe(lambda: _room(width=12, height=16, ss_geometry=1, ss_uv=2, samples=24,
                                                    page_size=6, curved=True)),
    # composite:indirect (the analytic room with synthetic indirect terms)
    "room-indirect": BundleRecipe(lambda: _room_indirect()),
    "room-indirect-high": BundleRecipe(lambda: _room_indirect(INDIRECT_TERMS_HIGH)),
    "room-indirect-black": BundleRecipe(lambda: _room_indirect(black_floor=True)),
    "room-indirect-float": BundleRecipe(lambda: _room_indirect(storage="float")),
    "neg-indirect-no-terms": BundleRecipe(base="room-indirect", mutate=_mut_indirect_no_terms),
    "neg-indirect-exponent-zero": BundleRecipe(base="room-indirect", mutate=_mut_indirect_exponent_zero),
    "neg-indirect-size": BundleRecipe(base="room-indirect", mutate=_mut_indirect_size),
    "neg-indirect-missing-channel": BundleRecipe(base="room-indirect", mutate=_mut_indirect_missing_channel),
    "neg-indirect-negative": BundleRecipe(base="room-indirect", mutate=_mut_indirect_negative),
    "neg-indirect-nan": BundleRecipe(base="room-indirect", mutate=_mut_indirect_nan),
    # extremes
    "grazing-view": BundleRecipe(lambda: build(_grazing_view())),
    "grazing-overhead": BundleRecipe(lambda: build(_grazing_overhead())),
    "grazing-overhead-energy": BundleRecipe(lambda: build(_grazing_overhead(energy_compensation=True))),
    "neg-energy-undeclared": BundleRecipe(base="grazing-overhead-energy", mutate=_mut_energy_undeclared),
    "neg-energy-type": BundleRecipe(base="grazing-overhead-energy", mutate=_mut_energy_type),
    "grazing-light": BundleRecipe(lambda: build(_grazing_light())),
    "touching-parallel": BundleRecipe(lambda: build(_touching_parallel())),
    "touching-edge": BundleRecipe(lambda: build(_touching_edge())),
    "sample-at-point": BundleRecipe(_sample_at_point),
    "tiny-light": BundleRecipe(lambda: build(floor_scene(lights=[_key_light(
        16, center=(0.2, 1.0, -1.2), emit=(0.0, -1.0, 0.3), radius=1e-5, normalize=True, intensity=2.0)]))),
    "huge-light": BundleRecipe(lambda: build(floor_scene(lights=[_key_light(
        256, center=(0.0, 50.0, -1.0), emit=(0.0, -1.0, 0.0), radius=1e4, intensity=20.0)]))),
    "floor-two-materials": BundleRecipe(lambda: build(floor_scene(split="two"))),
    "mirror-lobe": BundleRecipe(_mirror_lobe),
    "behind": BundleRecipe(lambda: build(_behind())),
    "tangent-near-normal": BundleRecipe(lambda: build(_tangent_near_normal())),
    "far-from-origin": BundleRecipe(lambda: build(_far_scene((8000.0, 0.0, -6000.0)))),
    "one-pixel": BundleRecipe(lambda: build(floor_scene(res=(1, 1), ss=(2, 2), vfov=8.0, target=(-0.3, 0.0, -1.8)))),
    "one-sample": BundleRecipe(lambda: build(floor_scene(lights=[_key_light(1)]))),
    "samples-4096": BundleRecipe(lambda: build(floor_scene(res=(4, 3), page=2, lights=[_key_light(4096)],
                                                           target=(-0.3, 0.0, -1.8), vfov=25.0))),
    # package
    "room.usdz": BundleRecipe(base="room", packed=True),
    "room-relocated": BundleRecipe(base="room", mutate=_mut_relocate_files),
    # spec 1.0.1 clarifications
    "subsample-at-camera": BundleRecipe(_subsample_at_camera),
    "floor-disc-bundle-xform": BundleRecipe(base="floor-disc", mutate=_mut_bundle_xform),
    "floor-disc-number-types": BundleRecipe(base="floor-disc", mutate=_mut_number_types),
    "neg-duplicate-feature": BundleRecipe(base="neg-base", mutate=_mut_duplicate_feature),
    "neg-surface-not-scope": BundleRecipe(base="neg-base", mutate=_mut_surface_not_scope),
    "neg-radius-string": BundleRecipe(base="neg-base", mutate=_mut_radius_string),
    "neg-aperture-inf": BundleRecipe(base="neg-base", mutate=_mut_aperture_inf),
    # negative
    "neg-base": BundleRecipe(_neg_base),
    "neg-version-too-new": BundleRecipe(base="neg-base", mutate=_mut_version),
    "neg-unknown-feature": BundleRecipe(base="neg-base", mutate=_mut_feature),
    "neg-undeclared-feature": BundleRecipe(base="neg-base", mutate=_mut_undeclared),
    "neg-page-past-pool": BundleRecipe(base="neg-base", mutate=_mut_page_past_pool),
    "neg-nan-position": BundleRecipe(base="neg-base", mutate=_mut_nan),
    "neg-normals-not-unit": BundleRecipe(base="neg-base", mutate=_lengthen("N")),
    "neg-no-camera": BundleRecipe(base="neg-base", mutate=_mut_no_camera),
    "neg-truncated-geometry": BundleRecipe(base="neg-base", mutate=_mut_truncate),
    "neg-missing-default-map": BundleRecipe(base="neg-base", mutate=_mut_missing_map),
    "neg-base-look-escapes": BundleRecipe(base="neg-base", mutate=_mut_escape),
    "neg-version-malformed": BundleRecipe(base="neg-base", mutate=_mut_version_malformed),
    "neg-version-too-old": BundleRecipe(base="neg-base", mutate=_mut_version_old),
    "neg-manifest-truncated": BundleRecipe(base="neg-base", mutate=_mut_manifest_truncated),
    "neg-default-prim": BundleRecipe(base="neg-base", mutate=_mut_default_prim),
    "neg-meters-per-unit": BundleRecipe(base="neg-base", mutate=_mut_meters_per_unit),
    "neg-no-page-size": BundleRecipe(base="neg-base", mutate=_mut_no_page_size),
    "neg-focal-length-zero": BundleRecipe(base="neg-base", mutate=_mut_focal_zero),
    "neg-resolution-zero": BundleRecipe(base="neg-base", mutate=_mut_resolution_zero),
    "neg-no-lights": BundleRecipe(base="neg-base", mutate=_mut_no_lights),
    "neg-radius-zero": BundleRecipe(base="neg-base", mutate=_mut_radius_zero),
    "neg-intensity-negative": BundleRecipe(base="neg-base", mutate=_mut_intensity_negative),
    "neg-exposure-over": BundleRecipe(base="neg-base", mutate=_mut_exposure_over),
    "bright-key": BundleRecipe(base="neg-base", mutate=_mut_exposure_bright),
    "neg-color-temperature": BundleRecipe(base="neg-base", mutate=_mut_color_temperature),
    "neg-light-shear": BundleRecipe(base="neg-base", mutate=_mut_light_shear),
    "neg-light-index-gap": BundleRecipe(base="neg-base", mutate=_mut_light_index_gap),
    "neg-no-samples": BundleRecipe(base="neg-base", mutate=_mut_no_samples),
    "neg-sample-outside": BundleRecipe(base="neg-base", mutate=_mut_sample_outside),
    "neg-sample-nan": BundleRecipe(base="neg-base", mutate=_mut_sample_nan),
    "neg-duplicate-surface-id": BundleRecipe(base="neg-base", mutate=_mut_duplicate_surface_id),
    "neg-undeclared-surface-id": BundleRecipe(base="neg-base", mutate=_mut_undeclared_surface_id),
    "neg-reflectivity-1.5": BundleRecipe(base="neg-base", mutate=_mut_reflectivity),
    "neg-missing-channel": BundleRecipe(base="neg-base", mutate=_mut_missing_channel),
    "neg-gbuffer-size": BundleRecipe(base="neg-base", mutate=_mut_gbuffer_size),
    # consistent data at factors 3 and 2 (neither divides the other): only RB-GB-003 is broken
    "neg-ss-not-dividing": BundleRecipe(lambda: build(floor_scene(res=(4, 3), ss=(3, 2), lights=[_key_light(8)]))),
    "neg-tangents-not-unit": BundleRecipe(base="neg-base", mutate=_lengthen("T")),
    "neg-tangent-parallel": BundleRecipe(base="neg-base", mutate=_mut_tangent_parallel),
    "neg-precision-mismatch": BundleRecipe(base="neg-base", mutate=_mut_precision_mismatch),
    "neg-uv-half": BundleRecipe(base="neg-base", mutate=_mut_uv_half),
    "neg-page-table-channel": BundleRecipe(base="neg-base", mutate=_mut_page_table_channel),
    "neg-page-class": BundleRecipe(base="neg-base", mutate=_mut_page_class),
    "neg-pool-words": BundleRecipe(base="neg-base", mutate=_mut_pool_words),
    "neg-pool-short": BundleRecipe(base="neg-base", mutate=_mut_mixed_pages(2)),
    "neg-page-size-zero": BundleRecipe(base="neg-base", mutate=_mut_page_size_zero),
    # consistent data at pageSize 1025 (one page, all lit: no pool): only RB-VIS-008 is broken
    "neg-page-size-1025": BundleRecipe(lambda: build(floor_scene(res=(4, 3), page=1025, occluder=False,
                                                                 lights=[_key_light(8)]))),
    "neg-beauty-nan": BundleRecipe(base="neg-base", mutate=_mut_beauty_nan),
    "neg-delta-no-beauty": BundleRecipe(base="neg-base", mutate=_mut_no_beauty),
    "neg-delta-no-base-look": BundleRecipe(base="neg-base", mutate=_mut_no_base_look),
    # 2^31 - 1 pool pages declared: 137 GB of pool, far over any reader's limit (the file has 1 page)
    "neg-memory-limit": BundleRecipe(base="neg-base", mutate=_mut_mixed_pages(2**31 - 1)),
    "neg-deflated.usdz": BundleRecipe(base="neg-base", mutate=_mut_zip(deflate=True)),
    "neg-unaligned.usdz": BundleRecipe(base="neg-base", mutate=_mut_zip(deflate=False)),
    "neg-base-look-maps-key": BundleRecipe(base="neg-base", mutate=_mut_base_look_maps_key),
}

# ----------------------------------------------------------------------------------------------
# Looks (looks/<name>.json; map paths relative to looks/)

_ROOM_SURFACES = ("Floor", "BackWall", "LeftWall", "RightWall")


def _room_identity_look() -> dict:
    data = _room(width=16, height=20, samples=1, page_size=8, rect_light=True, with_beauty=True)
    # samples do not change the base look numbers; only the materials matter here
    return {"relightLook": "1.0", "surfaces": {
        n: {k: v for k, v in e.items() if k in ("baseColor", "reflectivity", "r0", "shininess")}
        for n, e in data.base_look["surfaces"].items()}}


LOOKS: dict[str, dict | str | Callable[[], dict]] = {
    "empty": {"relightLook": "1.0"},
    "energy-on": {"relightLook": "1.0", "surfaces": {"Floor": {"energyCompensation": True}}},
    "energy-off": {"relightLook": "1.0", "surfaces": {"Floor": {"energyCompensation": False}}},
    "neg-energy-type": {"relightLook": "1.0", "surfaces": {"Floor": {"energyCompensation": 1}}},
    "multipliers": {"relightLook": "1.0", "lights": {
        "Key": {"colorMultiplier": [0.5, 1.0, 2.0], "intensityMultiplier": 1.5},
        "Strip": {"intensityMultiplier": 0.0}}},
    "normal16": {"relightLook": "1.0", "surfaces": {"Wall": {"normalMap": "maps/bumps16.png"}}},
    "normal-float": {"relightLook": "1.0", "surfaces": {"Wall": {"normalMap": "maps/bumps_float.exr"}}},
    "normal-half-xyz": {"relightLook": "1.0", "surfaces": {"Wall": {"normalMap": "maps/bumps_half_xyz.exr"}}},
    "flat8": {"relightLook": "1.0", "surfaces": {"Wall": {"normalMap": "maps/flat8.png", "shininess": 2000.0}}},
    "flat8-none": {"relightLook": "1.0", "surfaces": {"Wall": {"shininess": 2000.0}}},
    "height16-rgb": {"relightLook": "1.0", "surfaces": {"Wall": {"heightMap": "maps/height16_rgb.png",
                                                                  "heightScale": -3.0}}},
    "height-exr": {"relightLook": "1.0", "surfaces": {"Wall": {"heightMap": "maps/height.exr", "heightScale": 0.5}}},
    "normal-over-height": {"relightLook": "1.0", "surfaces": {"Wall": {"normalMap": "maps/bumps16.png",
                                                                        "heightMap": None}}},
    "uv-transform": {"relightLook": "1.0", "surfaces": {"Wall": {
        "normalMap": "maps/ridges8.png", "uvTransform": {"scale": [2.0, 1.5], "rotationDeg": 30.0,
                                                         "offset": [0.25, -0.5]}}}},
    "uv-rotate-90": {"relightLook": "1.0", "surfaces": {"Wall": {
        "normalMap": "maps/ridges8.png", "uvTransform": {"rotationDeg": 90.0}}}},
    "wrap-bilinear": {"relightLook": "1.0", "surfaces": {"Wall": {
        "normalMap": "maps/wrap_tiny.exr", "uvTransform": {"scale": [0.5, 0.5], "offset": [-2.3, -1.6]}}}},
    "bad-texels": {"relightLook": "1.0", "surfaces": {"Wall": {
        "normalMap": "maps/bad_texels.exr", "uvTransform": {"scale": [1.5, 2.0]}}}},
    "factors-at-bounds": {"relightLook": "1.0", "surfaces": {"Floor": {"baseColor": [4294967296.0, 0.5, 0.0]}},
                          "lights": {"Key": {"colorMultiplier": [4294967296.0, 1.0, 0.0],
                                             "intensityMultiplier": 4294967296.0}}},
    "shininess-0": {"relightLook": "1.0", "surfaces": {"Left": {"shininess": 0.0, "reflectivity": 1.0},
                                                        "Right": {"shininess": 0.0}}},
    "shininess-1e5": {"relightLook": "1.0", "surfaces": {"Left": {"shininess": 1e5, "reflectivity": 1.0},
                                                          "Right": {"shininess": 1e5, "reflectivity": 0.5}}},
    "r0-0-1": {"relightLook": "1.0", "surfaces": {"Left": {"r0": 0.0, "reflectivity": 1.0},
                                                   "Right": {"r0": 1.0, "reflectivity": 1.0}}},
    "reflectivity-0-1": {"relightLook": "1.0", "surfaces": {"Left": {"reflectivity": 0.0},
                                                             "Right": {"reflectivity": 1.0, "shininess": 80.0}}},
    "room-identity": _room_identity_look,
    "room-changes": {"relightLook": "1.0", "surfaces": {
        "Floor": {"baseColor": [0.3, 0.35, 0.5], "reflectivity": 0.8},
        "BackWall": {"normalMap": "maps/bumps8.png", "uvTransform": {"scale": [4.0, 4.0]}},
        "LeftWall": {"shininess": 20.0}},
        "lights": {"Window": {"colorMultiplier": [1.0, 0.8, 0.6]}, "CeilingLight": {"intensityMultiplier": 0.5}}},
    "indirect-floor-colour": {"relightLook": "1.0", "surfaces": {"Floor": {"baseColor": [0.25, 0.35, 0.8]}}},
    "indirect-two-surfaces": {"relightLook": "1.0", "surfaces": {
        "Floor": {"baseColor": [0.3, 0.6, 0.2], "reflectivity": 0.1},
        "BackWall": {"baseColor": [0.9, 0.5, 0.3], "r0": 0.25},
        "LeftWall": {"shininess": 20.0}}},
    "indirect-black-floor": {"relightLook": "1.0", "surfaces": {"Floor": {"baseColor": [0.5, 0.4, 0.3]}}},
    "room-curved": {"relightLook": "1.0", "surfaces": {
        "BackWall": {"baseColor": [0.8, 0.5, 0.3], "uvTransform": {"rotationDeg": 45.0, "scale": [2.0, 2.0]}},
        "Floor": {"heightMap": "maps/height16_rgb.png", "heightScale": 2.0}}},
    "normal-palette4": {"relightLook": "1.0", "surfaces": {"Wall": {"normalMap": "maps/palette4_normals.png",
                                                                     "uvTransform": {"scale": [2.0, 2.0]}}}},
    "height-gray4": {"relightLook": "1.0", "surfaces": {"Wall": {"heightMap": "maps/height_gray4.png",
                                                                  "heightScale": 3.0}}},
    "height-gray-alpha16": {"relightLook": "1.0", "surfaces": {"Wall": {"heightMap": "maps/height_gray_alpha16.png",
                                                                         "heightScale": -2.0}}},
    "height-byte-order": {"relightLook": "1.0", "surfaces": {"Wall": {"heightMap": "maps/height_byte_order.exr",
                                                                       "heightScale": 0.5}}},
    "height-r-over-y": {"relightLook": "1.0", "surfaces": {"Wall": {"heightMap": "maps/height_r_over_y.exr",
                                                                     "heightScale": 0.7}}},
    "height-non-finite": {"relightLook": "1.0", "surfaces": {"Wall": {"heightMap": "maps/height_non_finite.exr",
                                                                       "heightScale": 0.5}}},
    # negative looks
    "neg-normal-gray-alpha": {"relightLook": "1.0", "surfaces": {"Floor": {"normalMap": "maps/gray_alpha8.png"}}},
    "neg-normal-exr-incomplete": {"relightLook": "1.0", "surfaces": {"Floor": {
        "normalMap": "maps/normal_incomplete.exr"}}},
    "neg-height-exr-uint": {"relightLook": "1.0", "surfaces": {"Floor": {"heightMap": "maps/height_uint.exr"}}},
    "neg-not-json": '{"relightLook": "1.0", "surfaces": {"Floor": {"shininess": 10.0}',
    "neg-nan-number": '{"relightLook": "1.0", "surfaces": {"Floor": {"shininess": NaN}}}',
    "neg-number-overflow": '{"relightLook": "1.0", "surfaces": {"Floor": {"shininess": 1e400}}}',
    "neg-duplicate-member": '{"relightLook": "1.0", "surfaces": {"Floor": {"shininess": 10.0, "shininess": 20.0}}}',
    "neg-version-newline": '{"relightLook": "1.0\\n"}',
    "neg-shininess-over": {"relightLook": "1.0", "surfaces": {"Floor": {"shininess": 1000001.0}}},
    "neg-multiplier-over": {"relightLook": "1.0", "lights": {"Key": {"intensityMultiplier": 4294967297.0}}},
    "neg-image-overflow": {"relightLook": "1.0", "surfaces": {"Floor": {"baseColor": [4294967296.0] * 3}},
                           "lights": {"Key": {"colorMultiplier": [4294967296.0] * 3,
                                              "intensityMultiplier": 4294967296.0}}},
    "neg-unknown-member": {"relightLook": "1.0", "surfaces": {"Floor": {"shinyness": 10.0}}},
    "neg-unknown-surface": {"relightLook": "1.0", "surfaces": {"Ceiling": {"shininess": 10.0}}},
    "neg-missing-map": {"relightLook": "1.0", "surfaces": {"Floor": {"normalMap": "maps/does_not_exist.png"}}},
    "neg-corrupt-map": {"relightLook": "1.0", "surfaces": {"Floor": {"normalMap": "maps/corrupt.png"}}},
    "neg-both-maps": {"relightLook": "1.0", "surfaces": {"Wall": {"normalMap": "maps/bumps16.png"}}},
}

# ----------------------------------------------------------------------------------------------
# Cases

_S = "shading.md#"
_B = "bundle.md#"
_K = "look.md#"
_I = "indirect.md#"
_EST = (_S + "11-monte-carlo-estimator", _S + "12-supersample-resolve", _S + "9-light-geometry-and-radiance")
_BRDF = _S + "10-brdf"


def _c(id: str, description: str, bundle: str, look: str = "empty", spec: tuple[str, ...] = (), **kw) -> CaseSpec:
    return CaseSpec(id=id, description=description, bundle=bundle, look=look, spec=tuple(spec), **kw)


def _neg(id: str, description: str, bundle: str, rules: tuple[str, ...], look: str = "empty", mode: str = "direct",
         spec: tuple[str, ...] = ()) -> CaseSpec:
    if look != "empty":
        spec = (_K + "8-errors",) + tuple(spec)
    return CaseSpec(id=id, description=description, bundle=bundle, look=look, mode=mode, expect="reject",
                    rules=rules, spec=tuple(spec) + rules, tolerance=0.0, tolerance_reason="n/a (must be rejected)")


_GRAZE = dict(tolerance=TOL_GRAZING, tolerance_reason="TOL_GRAZING")
_NEAR = dict(tolerance=TOL_NEAR_CONTACT, tolerance_reason="TOL_NEAR_CONTACT")

CASES: list[CaseSpec] = [
    # -- lights
    _c("lights/disc", "one DiskLight over a floor with a floating occluder", "floor-disc",
       spec=_EST + (_S + "2-inputs-of-a-shading-subsample", _B + "63-emission-area-and-radiance", _B + "64-samples",
                    _BRDF)),
    _c("lights/rect", "one tilted, spun RectLight (0.8 x 0.3)", "floor-rect",
       spec=_EST + (_B + "62-transform", _B + "63-emission-area-and-radiance")),
    _c("lights/several", "three lights (disc, rect, disc) of different colors and sample counts (48, 40, 33)",
       "floor-three-lights", spec=_EST + (_B + "92-page-table-visibilitypage_tableexr",)),
    _c("lights/radiance", "normalize=true with exposure 1.5 and transform scale 2.5; normalize=false, exposure -1, "
       "scale 0.5", "floor-radiance", spec=(_S + "9-light-geometry-and-radiance", _B + "62-transform",
                                            _B + "63-emission-area-and-radiance", "RB-LIT-005")),
    _c("lights/multipliers", "look colorMultiplier/intensityMultiplier on one light, intensityMultiplier 0 switches "
       "another off", "floor-three-lights", "multipliers", spec=(_K + "4-light-entries", _S + "9-light-geometry-and-radiance")),
    # -- visibility
    _c("visibility/page-classes", "pageSize 2: occluded (umbra and empty), lit and mixed pages of one light",
       "floor-classes", spec=(_B + "92-page-table-visibilitypage_tableexr", _B + "93-page-pool-visibilitylight_nnnexr",
                              _B + "65-sample--bit", "RB-VIS-002", "RB-VIS-003")),
    _c("visibility/per-light-classes", "two lights with different page classes on the same pages", "floor-per-light",
       spec=(_B + "9-visibility", _B + "92-page-table-visibilitypage_tableexr")),
    _c("visibility/edge-pages", "17x11 pixels, ss 2, pageSize 5: edge pages extend past the G-buffer",
       "floor-edge-pages", spec=(_B + "91-pages", _B + "94-padding-and-dont-care-bits", _B + "96-worked-example-finding-a-bit")),
    _c("visibility/dont-care-bits", "40 samples; padding bits, bits of uncovered subsamples and spatial padding all "
       "set to 1: a reader must ignore them", "floor-padding-bits",
       spec=(_B + "94-padding-and-dont-care-bits", "RB-VIS-009", _B + "65-sample--bit")),
    _c("visibility/page-size-1", "pageSize 1: every subsample is its own page", "floor-page1",
       spec=(_B + "91-pages", "RB-VIS-008")),
    # -- materials
    _c("materials/surfaces", "floor, back wall and left wall with different default materials, two lights",
       "room-like", spec=(_B + "7-surfaces", _BRDF, _K + "5-effective-material")),
    # -- maps
    _c("maps/none", "the wall scene without any map (baseline of the map cases)", "wall",
       spec=(_S + "8-perturbed-normal", _BRDF)),
    _c("maps/normal-png8-rgba", "default normal map binding, 8-bit RGBA PNG with alpha 0.3 (alpha is ignored)",
       "wall-normal8",
       spec=(_S + "6-normal-maps", _S + "5-texture-addressing-and-filtering", _S + "3-tangent-frame",
             _S + "8-perturbed-normal", _B + "7-surfaces")),
    _c("maps/normal-png16", "normal map from the look, 16-bit PNG", "wall", "normal16",
       spec=(_S + "6-normal-maps", _K + "6-paths")),
    _c("maps/normal-exr-float", "normal map, FLOAT EXR R G B with non-unit texels (normalised)", "wall",
       "normal-float", spec=(_S + "6-normal-maps",)),
    _c("maps/normal-exr-half-xyz", "normal map, HALF EXR with channels X Y Z", "wall", "normal-half-xyz",
       spec=(_S + "6-normal-maps", _S + "15-numerical-guidance")),
    _c("maps/flat-png8-is-noop", "flat 8-bit map (128,128,255) at shininess 2000: identical to no map "
       "(the seed's c/255*2-1 tilts it by 0.32°)", "wall", "flat8",
       spec=(_S + "6-normal-maps", _S + "14-differences-from-the-seed-thesis")),
    _c("maps/height-png8-default", "default height map binding, 8-bit gray PNG, heightScale 4", "wall-height8",
       spec=(_S + "7-height-maps", _B + "7-surfaces")),
    _c("maps/height-png16-rgb", "height map, 16-bit RGB PNG (first channel is the height), heightScale -3",
       "wall", "height16-rgb", spec=(_S + "7-height-maps",)),
    _c("maps/height-exr", "a look replacing the default height map by an EXR height map (channel Y)",
       "wall-height8", "height-exr", spec=(_S + "7-height-maps", _K + "5-effective-material")),
    _c("maps/normal-over-height", "a look replacing the default height map by a normal map (heightMap null)",
       "wall-height8", "normal-over-height", spec=(_K + "5-effective-material", "RB-LOOK-004")),
    _c("maps/uv-transform", "uvTransform scale (2, 1.5), rotation 30°, offset (0.25, -0.5) on an asymmetric map",
       "wall", "uv-transform", spec=(_S + "4-uv-transform", _S + "8-perturbed-normal", _K + "3-surface-entries")),
    _c("maps/uv-rotate-90", "uvTransform rotation 90° (the map's +x runs along -v)", "wall", "uv-rotate-90",
       spec=(_S + "4-uv-transform", _S + "8-perturbed-normal")),
    _c("maps/wrap-bilinear", "a 3x2-texel map magnified, negative UVs: repeat wrap and bilinear weights",
       "wall", "wrap-bilinear", spec=(_S + "5-texture-addressing-and-filtering",)),
    # -- supersampling
    _c("supersampling/2-2", "ssGeometry 2, ssUV 2, two surfaces and an occluder edge inside pixels", "ss-2-2",
       spec=(_B + "85-supersampling-shading-subsamples-and-coverage", _S + "12-supersample-resolve")),
    _c("supersampling/split-1-3", "split, odd factor: ssGeometry 1, ssUV 3, with a normal map", "ss-1-3",
       spec=(_B + "85-supersampling-shading-subsamples-and-coverage", "RB-GB-003")),
    _c("supersampling/split-4-2", "split: ssGeometry 4 > ssUV 2 (coverage where the two buffers' ids differ)",
       "ss-4-2", spec=(_B + "85-supersampling-shading-subsamples-and-coverage",)),
    _c("supersampling/split-16-2", "ssGeometry 16 (the maximum), ssUV 2, 3x2 pixels", "ss-16-2",
       spec=(_B + "85-supersampling-shading-subsamples-and-coverage", "RB-GB-003")),
    # -- precision
    _c("precision/all-float", "position, normal and tangent stored as FLOAT", "floor-float",
       spec=(_B + "84-precision", "RB-GB-008")),
    _c("precision/all-half", "position, normal and tangent stored as HALF (positions within RB-GB-009)",
       "floor-half", spec=(_B + "84-precision", "RB-GB-009", _S + "15-numerical-guidance")),
    # -- composite
    _c("composite/room-direct", "analytic room, disc + window rect light, tile normal maps, direct mode, a look "
       "overriding some fields of three surfaces",
       "room", "room-changes", spec=(_S + "13-composite-modes", _B + "10-beauty-and-base-look",
                                     _K + "5-effective-material", _K + "3-surface-entries")),
    _c("composite/delta-identity", "delta with the base look itself: the image is the beauty, exactly", "room",
       "room-identity", mode="delta", tolerance=TOL_EXACT, tolerance_reason="TOL_EXACT",
       spec=(_S + "13-composite-modes", "RB-BTY-002")),
    _c("composite/delta-look", "delta with a look changing materials, a map, UV scale and light multipliers",
       "room", "room-changes", mode="delta", spec=(_S + "13-composite-modes", _K + "5-effective-material")),
    _c("composite/delta-curved-split", "delta on the curved-wall room with ssGeometry 1, ssUV 2, a height map",
       "room-curved-split", "room-curved", mode="delta",
       spec=(_S + "13-composite-modes", _B + "85-supersampling-shading-subsamples-and-coverage", _S + "7-height-maps")),
    _c("composite/indirect-identity", "delta with the base look on a bundle with indirect terms: kappa = 1, "
       "Dind = 0, the image is the beauty, exactly", "room-indirect", "room-identity", mode="delta",
       tolerance=TOL_EXACT, tolerance_reason="TOL_EXACT", spec=(_S + "13-composite-modes", _I + "4-evaluation")),
    _c("composite/indirect-colour", "delta re-shading the indirect light: one surface's colour changes (HALF "
       "terms: constant, first, second and third order, cross terms)", "room-indirect", "indirect-floor-colour",
       mode="delta", spec=(_S + "13-composite-modes", _I + "4-evaluation", _K + "5-effective-material")),
    _c("composite/indirect-two-surfaces", "two re-shaded surfaces (colour, reflectivity, R0) weighting the cross "
       "terms by both albedo ratios; a shininess change that leaves Dind alone", "room-indirect",
       "indirect-two-surfaces", mode="delta",
       spec=(_S + "13-composite-modes", _I + "4-evaluation", _K + "5-effective-material")),
    _c("composite/indirect-higher-order", "terms of order 2 and 3 only besides the constant one: the weights are "
       "powers of the albedo ratios", "room-indirect-high", "indirect-two-surfaces", mode="delta",
       spec=(_S + "13-composite-modes", _I + "4-evaluation")),
    _c("composite/indirect-black-base", "the base look's floor is black (rt = 0): kappa := 1 for it, its own "
       "bracket is the new albedo times the stored irradiance", "room-indirect-black", "indirect-black-floor",
       mode="delta", spec=(_S + "13-composite-modes", _I + "4-evaluation")),
    _c("composite/indirect-float", "composite/indirect-two-surfaces with the terms stored as FLOAT channels",
       "room-indirect-float", "indirect-two-surfaces", mode="delta", spec=(_S + "13-composite-modes", _I + "2-data",
                                                                     _I + "4-evaluation")),
    # -- extremes
    _c("extremes/grazing-view", "camera 0.02 above a 30-unit floor: n.wo down to ~1e-3, glossy reflection",
       "grazing-view", spec=(_S + "15-numerical-guidance", _S + "11-monte-carlo-estimator", _BRDF), **_GRAZE),
    _c("extremes/grazing-overhead", "a glossy floor seen at 76..89.9 degrees under an overhead light, the 1.0 model: "
       "its diffuse weight 1 - F keeps ~0.96 where the lobe reflects up to 0.77", "grazing-overhead",
       spec=(_S + "101-energy-at-grazing-view", _BRDF, _S + "15-numerical-guidance"), **_GRAZE),
    _c("extremes/grazing-overhead-energy", "extremes/grazing-overhead with energyCompensation set by the look: the "
       "diffuse weight is 1 - E_spec(n.wo) (the far floor up to a third darker)", "grazing-overhead", "energy-on",
       spec=(_S + "102-energy-compensation", _S + "101-energy-at-grazing-view", _K + "3-surface-entries",
             _S + "11-monte-carlo-estimator"), tolerance=TOL_ENERGY, tolerance_reason="TOL_ENERGY"),
    _c("materials/energy-default", "relight:energyCompensation true on the default material (feature "
       "material:energyCompensation): the grazing floor compensated with an empty look", "grazing-overhead-energy",
       spec=(_B + "7-surfaces", _B + "11-features", _S + "102-energy-compensation"), tolerance=TOL_ENERGY,
       tolerance_reason="TOL_ENERGY"),
    _c("materials/energy-look-off", "the default material is compensated, the look sets energyCompensation false: "
       "the 1.0 model", "grazing-overhead-energy", "energy-off", spec=(_K + "5-effective-material", _BRDF), **_GRAZE),
    _c("extremes/grazing-light", "a light strip 1e-3..7e-3 above the floor 2.5 units away: cos_i ~ 1e-3",
       "grazing-light", spec=(_S + "15-numerical-guidance", _S + "11-monte-carlo-estimator"), **_GRAZE),
    _c("extremes/light-touching-parallel", "a disc light 2e-4 (1e-4 of the scene size) above the floor, facing it",
       "touching-parallel", spec=(_S + "15-numerical-guidance",), **_NEAR),
    _c("extremes/light-touching-edge", "a tilted rect light whose lower edge is 2e-4 above the floor",
       "touching-edge", spec=(_S + "15-numerical-guidance",), **_NEAR),
    _c("extremes/sample-at-point", "a light sample exactly at a stored subsample position (dist = 0 is skipped)",
       "sample-at-point", spec=(_S + "11-monte-carlo-estimator", _S + "15-numerical-guidance")),
    _c("extremes/tiny-light", "radius 1e-5 disc, normalize=true (the point-light limit)", "tiny-light",
       spec=(_S + "9-light-geometry-and-radiance", _B + "63-emission-area-and-radiance")),
    _c("extremes/huge-light", "radius 1e4 disc 50 units above the floor (256 samples)", "huge-light",
       spec=(_S + "9-light-geometry-and-radiance", _S + "11-monte-carlo-estimator")),
    _c("extremes/factors-at-bounds", "baseColor, colorMultiplier and intensityMultiplier at their maximum 2^32 "
       "(look.md §3-§4): pixels near 1e28, finite in float32", "floor-disc", "factors-at-bounds",
       spec=(_K + "4-light-entries", _S + "13-composite-modes")),
    _c("extremes/shininess-0", "shininess 0 (constant D = 1/pi) on both halves", "floor-two-materials", "shininess-0",
       spec=(_BRDF, _S + "15-numerical-guidance")),
    _c("extremes/shininess-1e5", "shininess 1e5, one light sample exactly in a subsample's mirror direction "
       "(the lobe's peak, D = 1.6e4)", "mirror-lobe", "shininess-1e5",
       spec=(_BRDF, _S + "15-numerical-guidance"), tolerance=TOL_SHARP_LOBE, tolerance_reason="TOL_SHARP_LOBE"),
    _c("extremes/r0-0-and-1", "R0 0 on one surface, R0 1 on the other (reflectivity 1)", "floor-two-materials",
       "r0-0-1", spec=(_BRDF,)),
    _c("extremes/reflectivity-0-and-1", "reflectivity 0 (pure Lambert) and 1 (pure dielectric)",
       "floor-two-materials", "reflectivity-0-1", spec=(_BRDF,)),
    _c("extremes/bad-texels", "float EXR map with zero-length, NaN, Inf, inward and long texels", "wall",
       "bad-texels", spec=(_S + "6-normal-maps", _S + "8-perturbed-normal", _S + "15-numerical-guidance")),
    _c("extremes/lights-behind", "lights under the floor, emitting away, and below the horizon of a 45° normal map: "
       "only the front light counts", "behind",
       spec=(_S + "11-monte-carlo-estimator", _B + "63-emission-area-and-radiance", _S + "14-differences-from-the-seed-thesis")),
    _c("extremes/tangent-near-normal", "|N.T| = 0.9985 (validator limit 0.999), half tangents, 8-bit normal map",
       "tangent-near-normal", spec=(_S + "3-tangent-frame", "RB-GB-007")),
    _c("extremes/far-from-origin", "the precision/all-half scene moved 1e4 units from the origin, positions in half: "
       "works because positions are camera-relative", "far-from-origin",
       spec=(_B + "82-geometryexr", _B + "84-precision", _S + "15-numerical-guidance", "RB-GB-009")),
    _c("extremes/one-pixel", "a 1x1 image with ss 2 and one padded page", "one-pixel",
       spec=(_B + "85-supersampling-shading-subsamples-and-coverage", "RB-CAM-003")),
    _c("extremes/one-sample", "a light with 1 sample", "one-sample", spec=(_S + "11-monte-carlo-estimator", "RB-SMP-001")),
    _c("extremes/samples-4096", "a light with 4096 samples (128 visibility words)", "samples-4096",
       spec=(_B + "65-sample--bit", "RB-VIS-004", _S + "11-monte-carlo-estimator")),
    # -- package
    _c("package/usdz-delta", "composite/delta-look on its bundle packed as one .usdz (relight.pack): beauty, "
       "G-buffers, visibility and the base look's map read from the archive", "room.usdz", "room-changes",
       mode="delta", spec=(_B + "22-usdz", "RB-PKG-001", "RB-PKG-006", _S + "13-composite-modes")),
    _c("package/relocated-delta", "composite/delta-look on its bundle after UsdUtils.ModifyAssetPaths renamed every "
       "file (as usdzip does): the base look's map path resolves through baseLookMaps (spec 1.1)", "room-relocated",
       "room-changes", mode="delta", spec=(_B + "23-packaging-with-usds-own-tools", _B + "42-customlayerdata--relight",
                                           _S + "13-composite-modes")),
    # -- spec 1.0.1 clarifications (issue 10 §3)
    _c("maps/normal-png-palette", "normal map: a 4-bit palette PNG with tRNS alpha and gAMA/sRGB chunks (codes are "
       "the palette's RGB; no gamma, no alpha)", "wall", "normal-palette4", spec=(_S + "61-png-codes", _S + "6-normal-maps")),
    _c("maps/height-png-gray4", "height map: a 4-bit gray PNG with gAMA/sRGB chunks (Z = c/15)", "wall",
       "height-gray4", spec=(_S + "61-png-codes", _S + "7-height-maps")),
    _c("maps/height-png-gray-alpha16", "height map: a 16-bit gray+alpha PNG, alpha 0..65535 (the gray sample, "
       "never multiplied by alpha)", "wall", "height-gray-alpha16", spec=(_S + "61-png-codes", _S + "7-height-maps")),
    _c("maps/height-exr-byte-order", "height map EXR with channels '1' (UINT), 'Z' (HALF), 'a', 'y': 'Z' is used "
       "(UINT ignored; byte-wise name order)", "wall", "height-byte-order", spec=(_S + "7-height-maps",)),
    _c("maps/height-exr-r-over-y", "height map EXR with channels B, R, Y: R is used", "wall", "height-r-over-y",
       spec=(_S + "7-height-maps",)),
    _c("maps/height-exr-non-finite", "height map EXR with NaN, +Inf and -Inf heights: each flattens its four "
       "neighbours", "wall", "height-non-finite", spec=(_S + "7-height-maps", _S + "15-numerical-guidance")),
    _c("extremes/subsample-at-camera", "a covered subsample stored at x = 0 (the camera position) contributes 0",
       "subsample-at-camera", spec=(_S + "11-monte-carlo-estimator",)),
    _c("lights/bundle-prim-transform", "/Bundle has a transform (20° about +Y and a translation): camera and "
       "lights both use their computed local-to-world transforms", "floor-disc-bundle-xform",
       spec=(_B + "5-camera", _B + "43-prim-hierarchy", _B + "62-transform")),
    _c("materials/number-types", "light inputs and material attributes authored as double, half, int, int64, "
       "color3d/double3 and float2[] samples: read as numbers", "floor-disc-number-types",
       spec=(_B + "43-prim-hierarchy", _B + "7-surfaces", _B + "61-prims-and-attributes")),
    _neg("negative/duplicate-feature", "features lists 'light:disk' twice", "neg-duplicate-feature",
         ("RB-MAN-003",), spec=(_B + "11-features",)),
    _neg("negative/surface-not-scope", "an Xform child of /Bundle/Surfaces with complete surface attributes",
         "neg-surface-not-scope", ("RB-SRF-001",), spec=(_B + "7-surfaces",)),
    _neg("negative/light-radius-string", "a DiskLight's inputs:radius authored as the string \"0.3\"",
         "neg-radius-string", ("RB-MAN-003", "RB-LIT-002"), spec=(_B + "43-prim-hierarchy",)),
    _neg("negative/camera-aperture-inf", "the camera's verticalAperture is inf (focalLength and horizontalAperture "
         "fine)", "neg-aperture-inf", ("RB-CAM-002",), spec=(_B + "5-camera",)),
    _neg("negative/normal-map-gray-alpha", "the look binds an 8-bit gray+alpha PNG as a normal map", "floor-disc",
         ("RB-LOOK-003",), look="neg-normal-gray-alpha", spec=(_S + "6-normal-maps",)),
    _neg("negative/normal-map-exr-incomplete", "the look binds an EXR normal map with FLOAT R G X Y and a UINT B",
         "floor-disc", ("RB-LOOK-003",), look="neg-normal-exr-incomplete", spec=(_S + "6-normal-maps",)),
    _neg("negative/height-map-exr-uint", "the look binds an EXR height map whose only channel is UINT",
         "floor-disc", ("RB-LOOK-003",), look="neg-height-exr-uint", spec=(_S + "7-height-maps",)),
    # -- negative
    _neg("negative/look-not-json", "the look file is not valid JSON", "floor-disc", ("RB-LOOK-001",),
         look="neg-not-json"),
    _neg("negative/look-unknown-member", "a surface entry with the typo 'shinyness'", "floor-disc", ("RB-LOOK-001",),
         look="neg-unknown-member"),
    _neg("negative/look-energy-type", "energyCompensation given as the number 1, not a boolean", "floor-disc",
         ("RB-LOOK-001",), look="neg-energy-type", spec=(_K + "3-surface-entries",)),
    _neg("negative/energy-undeclared", "a default material sets relight:energyCompensation but the bundle does not "
         "declare material:energyCompensation", "neg-energy-undeclared", ("RB-FEA-003",),
         spec=(_B + "11-features", _B + "7-surfaces")),
    _neg("negative/energy-attr-type", "relight:energyCompensation authored as a string", "neg-energy-type",
         ("RB-MAN-003",), spec=(_B + "7-surfaces",)),
    _neg("negative/look-nan-number", "shininess written as the non-JSON literal NaN (RFC 8259 has no NaN)",
         "floor-disc", ("RB-LOOK-001",), look="neg-nan-number", spec=(_K + "1-encoding",)),
    _neg("negative/look-number-overflow", "shininess written as 1e400, beyond float64 (look.md §1)", "floor-disc",
         ("RB-LOOK-001",), look="neg-number-overflow", spec=(_K + "1-encoding",)),
    _neg("negative/look-duplicate-member", "a surface entry naming shininess twice (look.md §1)", "floor-disc",
         ("RB-LOOK-005",), look="neg-duplicate-member", spec=(_K + "1-encoding",)),
    _neg("negative/look-version-newline", "relightLook is \"1.0\" plus a newline: ECMA-262 $ matches only at the end",
         "floor-disc", ("RB-LOOK-001",), look="neg-version-newline", spec=(_K + "1-encoding",)),
    _neg("negative/look-shininess-over", "shininess 1000001, just above the maximum 1e6 (look.md §3)", "floor-disc",
         ("RB-LOOK-001",), look="neg-shininess-over"),
    _neg("negative/look-multiplier-over", "intensityMultiplier 2^32 + 1, just above the maximum (look.md §4)",
         "neg-base", ("RB-LOOK-001",), look="neg-multiplier-over"),
    _neg("negative/image-overflow", "every factor at its maximum (exposure 55, baseColor and both multipliers 2^32): "
         "the image exceeds float32 (shading.md §12)", "bright-key", ("RB-SHD-001",), look="neg-image-overflow"),
    _neg("negative/look-unknown-surface", "the look names a surface the bundle does not declare", "floor-disc",
         ("RB-LOOK-002",), look="neg-unknown-surface"),
    _neg("negative/look-missing-map", "the look binds a normal map file that does not exist", "floor-disc",
         ("RB-LOOK-003",), look="neg-missing-map"),
    _neg("negative/look-corrupt-map", "the look binds a PNG whose data is garbage", "floor-disc", ("RB-LOOK-003",),
         look="neg-corrupt-map"),
    _neg("negative/look-both-maps", "the effective material binds a normal map (look) and a height map (default)",
         "wall-height8", ("RB-LOOK-004",), look="neg-both-maps"),
    _neg("negative/delta-not-declared", "delta mode on a bundle that does not declare composite:delta",
         "floor-disc", ("RB-BTY-003",), mode="delta", spec=(_S + "13-composite-modes",)),
    _neg("negative/version-too-new", "specVersion 2.0.0", "neg-version-too-new", ("RB-VER-002",),
         spec=("README.md#3-versioning",)),
    _neg("negative/unknown-feature", "features lists 'light:sphere'", "neg-unknown-feature",
         ("RB-FEA-001", "RB-FEA-002"),
         spec=(_B + "11-features", "README.md#3-versioning")),
    _neg("negative/undeclared-feature", "a RectLight without 'light:rect' in features", "neg-undeclared-feature",
         ("RB-FEA-003",), spec=(_B + "11-features",)),
    _neg("negative/page-past-pool", "a mixed page pointing past the end of its light's pool", "neg-page-past-pool",
         ("RB-VIS-003",)),
    _neg("negative/nan-position", "a NaN in P.X of a covered subsample", "neg-nan-position", ("RB-GB-004",)),
    _neg("negative/normals-not-unit", "stored normals of length 1.5", "neg-normals-not-unit", ("RB-GB-005",)),
    _neg("negative/no-camera", "the manifest has no /Bundle/Camera", "neg-no-camera", ("RB-CAM-001",)),
    _neg("negative/truncated-geometry", "gbuffer/geometry.exr cut in half", "neg-truncated-geometry", ("RB-PKG-005",)),
    _neg("negative/missing-default-map", "a surface's default normal map file is missing", "neg-missing-default-map",
         ("RB-PKG-002", "RB-LOOK-003")),
    _neg("negative/base-look-escapes", "delta mode; the base look's map path '../outside.png' leaves the bundle",
         "neg-base-look-escapes", ("RB-PKG-003",), mode="delta", spec=(_B + "3-asset-paths", _K + "6-paths")),
    # one case per error rule (neg-base with one defect; ``rules`` lists every error rule the input breaks)
    _neg("negative/version-malformed", "specVersion '1.0' (not MAJOR.MINOR.PATCH)", "neg-version-malformed",
         ("RB-VER-001",)),
    _neg("negative/version-too-old", "specVersion 0.9.0 (major older than 1)", "neg-version-too-old",
         ("RB-VER-002",)),
    _neg("negative/manifest-truncated", "bundle.usda cut in half: USD cannot open it", "neg-manifest-truncated",
         ("RB-PKG-001",)),
    _neg("negative/default-prim", "defaultPrim 'Scene' (no such prim; /Bundle exists)", "neg-default-prim",
         ("RB-MAN-001",)),
    _neg("negative/meters-per-unit-zero", "stage metadata metersPerUnit = 0", "neg-meters-per-unit",
         ("RB-MAN-002",)),
    _neg("negative/page-size-missing", "customLayerData relight has no pageSize", "neg-no-page-size",
         ("RB-MAN-003",)),
    _neg("negative/focal-length-zero", "camera focalLength 0", "neg-focal-length-zero", ("RB-CAM-002",)),
    _neg("negative/resolution-zero", "resolution (0, 6); the parts keep their 8 x 6 sizes, so they no longer match it",
         "neg-resolution-zero", ("RB-CAM-003", "RB-GB-002", "RB-VIS-001", "RB-BTY-001")),
    _neg("negative/no-lights", "/Bundle/Lights is empty (page table channels and no pools left over)",
         "neg-no-lights", ("RB-LIT-001",)),
    _neg("negative/light-radius-zero", "a DiskLight of radius 0 (its samples all at its centre)",
         "neg-radius-zero", ("RB-LIT-002",)),
    _neg("negative/light-intensity-negative", "a light intensity of -1", "neg-intensity-negative", ("RB-LIT-003",)),
    _neg("negative/light-exposure-over", "a light exposure of 65 stops, above the range [-64, 64]",
         "neg-exposure-over", ("RB-LIT-007",)),
    _neg("negative/light-color-temperature", "a DiskLight with inputs:enableColorTemperature = true",
         "neg-color-temperature", ("RB-LIT-004",)),
    _neg("negative/light-shear", "a light transform scaling its local x axis by 2 (not a similarity)",
         "neg-light-shear", ("RB-LIT-005",)),
    _neg("negative/light-index-gap", "light indices 0 and 2 (page table channels L000, L002)",
         "neg-light-index-gap", ("RB-LIT-006",)),
    _neg("negative/no-samples", "a light with an empty relight:samples (its pool still has one word channel)",
         "neg-no-samples", ("RB-SMP-001", "RB-VIS-004")),
    _neg("negative/sample-outside", "a DiskLight sample at (0.6, 0) with radius 0.3", "neg-sample-outside",
         ("RB-SMP-002",)),
    _neg("negative/sample-nan", "a light sample (NaN, 0.1)", "neg-sample-nan", ("RB-SMP-003",)),
    _neg("negative/duplicate-surface-id", "two surfaces declare surfaceId 1", "neg-duplicate-surface-id",
         ("RB-SRF-001",)),
    _neg("negative/undeclared-surface-id", "surface_id 5 (undeclared) at one subsample of both G-buffers",
         "neg-undeclared-surface-id", ("RB-SRF-002",)),
    _neg("negative/reflectivity-out-of-range", "a default material with reflectivity 1.5", "neg-reflectivity-1.5",
         ("RB-SRF-004",)),
    _neg("negative/gbuffer-missing-channel", "geometry.exr without channel T.Z", "neg-missing-channel",
         ("RB-GB-001",)),
    _neg("negative/gbuffer-wrong-size", "geometry.exr one column narrower than resolution x ssGeometry",
         "neg-gbuffer-size", ("RB-GB-002",)),
    _neg("negative/ss-not-dividing", "ssGeometry 3, ssUV 2 (the smaller does not divide the larger), data "
         "consistent with them", "neg-ss-not-dividing", ("RB-GB-003",)),
    _neg("negative/tangents-not-unit", "stored tangents of length 1.5", "neg-tangents-not-unit", ("RB-GB-006",)),
    _neg("negative/tangent-parallel", "a covered subsample whose tangent equals its normal", "neg-tangent-parallel",
         ("RB-GB-007",)),
    _neg("negative/precision-mismatch", "precision.normal 'float', N stored as HALF", "neg-precision-mismatch",
         ("RB-GB-008",)),
    _neg("negative/uv-half", "UV declared and stored as HALF", "neg-uv-half", ("RB-GB-010",)),
    _neg("negative/page-table-missing-channel", "the page table lacks L001.page", "neg-page-table-channel",
         ("RB-VIS-001",)),
    _neg("negative/page-class-invalid", "a page of class 3", "neg-page-class", ("RB-VIS-002",)),
    _neg("negative/pool-extra-word", "a 24-sample light's pool with word channels w000 and w001",
         "neg-pool-words", ("RB-VIS-004",)),
    _neg("negative/pool-too-short", "mixedPages 2, the pool holds 1 page", "neg-pool-short", ("RB-VIS-005",)),
    _neg("negative/page-size-zero", "pageSize 0 (page table and pools then have no defined size)",
         "neg-page-size-zero", ("RB-VIS-008", "RB-VIS-001", "RB-VIS-005")),
    _neg("negative/page-size-1025", "pageSize 1025, data consistent with it (one lit page, no pool)",
         "neg-page-size-1025", ("RB-VIS-008",)),
    _neg("negative/beauty-nan", "delta mode; a NaN in the beauty", "neg-beauty-nan", ("RB-BTY-001",), mode="delta"),
    _neg("negative/delta-no-beauty", "delta mode; composite:delta declared, no beauty image", "neg-delta-no-beauty",
         ("RB-BTY-002",), mode="delta"),
    _neg("negative/delta-no-base-look", "delta mode; composite:delta declared, no base look",
         "neg-delta-no-base-look", ("RB-BTY-002",), mode="delta"),
    _neg("negative/memory-limit", "mixedPages 2^31 - 1 (137 GB of pool declared, one page stored)",
         "neg-memory-limit", ("RB-MEM-001", "RB-VIS-005")),
    _neg("negative/usdz-deflated", "neg-base as a .usdz whose members are deflate-compressed", "neg-deflated.usdz",
         ("RB-PKG-006", "RB-PKG-001")),
    _neg("negative/usdz-unaligned", "neg-base as a .usdz of stored members not aligned to 64 bytes",
         "neg-unaligned.usdz", ("RB-PKG-006",)),
    _neg("negative/indirect-no-terms", "composite:indirect and files.indirect without relight.indirectTerms",
         "neg-indirect-no-terms", ("RB-IND-001",), mode="delta", spec=(_I + "2-data",)),
    _neg("negative/indirect-exponent-zero", "an indirect term with exponent 0", "neg-indirect-exponent-zero",
         ("RB-IND-002", "RB-IND-001"), mode="delta", spec=(_I + "2-data",)),
    _neg("negative/indirect-size", "the indirect file is one column narrower than the image", "neg-indirect-size",
         ("RB-IND-003",), mode="delta", spec=(_I + "2-data",)),
    _neg("negative/indirect-missing-channel", "the indirect file lacks the channel E.2.5.G",
         "neg-indirect-missing-channel", ("RB-IND-004",), mode="delta", spec=(_I + "2-data",)),
    _neg("negative/indirect-negative", "a negative indirect irradiance value", "neg-indirect-negative",
         ("RB-IND-005",), mode="delta", spec=(_I + "2-data",)),
    _neg("negative/indirect-nan", "a NaN indirect irradiance value", "neg-indirect-nan", ("RB-IND-005",),
         mode="delta", spec=(_I + "2-data",)),
    _neg("negative/base-look-maps-key", "the base look binds maps/bumps8.png; baseLookMaps has only the key "
         "maps/bumps.png (spec 1.1)", "neg-base-look-maps-key", ("RB-PKG-007",)),
]

# ----------------------------------------------------------------------------------------------
# Spec 1.2 runtime requests (spec/analytic.md): the analytic estimator, prefiltered normal maps and
# the shading rate. Small images: the oracle integrates every (representative, light) pair to 1e-8.

#: Lambert-only looks (reflectivity 0): IB1 and the diffuse ratio R_d alone, where a runtime's only
#: approximation is a disc's polygon. Derivations in TOLERANCES.
TOL_ANALYTIC_DIFFUSE = 1e-4
#: Lambert-only, cosines ~1e-3 (grazing light).
TOL_ANALYTIC_GRAZING = 4e-3
#: Lambert-only, a disc of radius 1e-5 (angular size ~1e-5).
TOL_ANALYTIC_TINY = 2e-2
#: Lambert-only, lights 2e-4 from the surface.
TOL_ANALYTIC_NEAR = TOL_NEAR_CONTACT
#: Lambert-only, a disc 2e-4 above the floor facing it: the spec's 32-gon (spec/analytic.md §9) at contact.
TOL_ANALYTIC_DISC_CONTACT = 0.3
#: Glossy materials: IA1, IA2 by a linearly transformed cosine and IB3 by the form-factor direction
#: (spec/analytic.md §9); their measured error on each case (python -m relight_conformance.ltc_errors)
#: with a margin of 2.
TOL_ANALYTIC_LTC = 7e-2
#: Glossy, shininess 2e4 on a bump map (near-mirror lobes cut by the light in every direction).
TOL_ANALYTIC_LTC_SHARP = 1.5e-1
#: Glossy, grazing view (n.w_o ~ 1e-3, where the LTC fit is worst).
TOL_ANALYTIC_LTC_GRAZING = 4e-1

TOLERANCES.update({
    "TOL_ANALYTIC_DIFFUSE": (TOL_ANALYTIC_DIFFUSE, "spec/analytic.md §8: a Lambert look leaves IB1 and the diffuse ratio "
                             "R_d; a rect's IB1 is exact (§3.3) and the discs are unclipped and >= 2.8 radii from every "
                             "point, where the equal-area 32-gon is within 2.1e-6 (measured, analytic_errors); the rest is "
                             "float32 rounding as TOL_FLOAT32."),
    "TOL_ANALYTIC_GRAZING": (TOL_ANALYTIC_GRAZING, "Lambert, cos_i ~ 1e-3: Lambert's polygon formula sums edge terms of "
                             "~0.5 to a result ~1e-3 of the light's solid angle; float32 error ~2^-24 x 1e4 = 6e-4 "
                             "(measured with the torch renderer: 1.1e-3); margin 3.5."),
    "TOL_ANALYTIC_TINY": (TOL_ANALYTIC_TINY, "Lambert, disc radius 1e-5 at ~1.2: the polygon's edge terms of size "
                          "delta ~ 8e-6 cancel to a result of size delta^2, float32 error ~2^-24/delta = 7e-3; margin "
                          "2.7 (a point-light form for tiny lights needs only TOL_ANALYTIC_DIFFUSE)."),
    "TOL_ANALYTIC_NEAR": (TOL_ANALYTIC_NEAR, "Lambert, lights 2e-4 from the surface: float32 camera-relative coordinates "
                          "resolve 1.2e-7 of a scene of size 2, 6e-4 of the distance, as TOL_NEAR_CONTACT; a disc this "
                          "close needs an exact integral or a polygon fine enough (the 32-gon is off by 0.2 here, "
                          "spec/analytic.md §8.1)."),
    "TOL_ANALYTIC_DISC_CONTACT": (TOL_ANALYTIC_DISC_CONTACT, "Lambert, a disc 2e-4 above the floor facing it: the "
                                  "equal-area 32-gon that spec/analytic.md §9 allows is off by 0.198 of the peak here "
                                  "(measured in float64, and by both SDK runtimes); margin 1.5. An exact disc "
                                  "integral meets TOL_ANALYTIC_NEAR; this case only bounds the §9 approximation "
                                  "(a known limitation near contact, spec/analytic.md §8.1)."),
    "TOL_ANALYTIC_LTC": (TOL_ANALYTIC_LTC, "glossy materials: the §9 approximations (LTC table ltc_relight_1, IB3 by "
                         "the form-factor direction, the disc's 32-gon) against the exact integrals on these cases, in "
                         "float64: at most 3.3e-2 of the peak (analytic/half; ltc_errors); margin 2 (the table's own "
                         "validation: spec-term error <= 0.39 of the lobe's albedo, 95th percentile 0.11)."),
    "TOL_ANALYTIC_LTC_SHARP": (TOL_ANALYTIC_LTC_SHARP, "shininess 2e4 on a bump map: the §9 approximations' measured "
                               "error on the case is 6.6e-2 of the peak (ltc_errors); margin 2.3."),
    "TOL_ANALYTIC_LTC_GRAZING": (TOL_ANALYTIC_LTC_GRAZING, "grazing view (n.w_o ~ 1e-3), where LTC fits Blinn-Phong "
                                 "worst (the table's E1 alone is off by up to 5.7 % below mu = 0.05): measured 0.195 of "
                                 "the peak on the case (ltc_errors); margin 2."),
})

GROUPS["analytic"] = ("spec 1.2 runtime requests (spec/analytic.md): the analytic estimator with ratio-estimated "
                      "shadows, prefiltered normal maps and shading rates, each passed to the runtime as "
                      "--estimator analytic, --prefilter, --shading-rate K")

#: The tiled map of the prefilter cases: 16 x 16 texels of ridges (3 periods, so the pyramid's levels
#: all differ) repeated once per UV unit (3 x 2 times across the wall); a UV subsample spans ~3.3
#: texels, so shading rate 2 reads pyramid levels 1 and 2, rate 1 levels 2 and 3 (of 0..4). Measured:
#: leaving out Toksvig, the lerp between levels, a renormalisation of the levels or doubling the
#: footprint each moves these images by 1.6e-2 .. 0.39 of the peak.
_TILED = {"normalMap": "maps/ridges8.png", "uvTransform": {"scale": [1.0, 1.0]}}

BUNDLES.update({
    "wall-small": BundleRecipe(lambda: build(wall_scene(res=(12, 9), ss=(2, 2), page=4))),
    "room-small": BundleRecipe(lambda: _room(width=8, height=10, samples=16, page_size=4, rect_light=True)),
})

LOOKS.update({
    "lambert-floor": {"relightLook": "1.0", "surfaces": {"Floor": {"reflectivity": 0.0}}},
    "lambert-multipliers": {"relightLook": "1.0", "surfaces": {"Floor": {"reflectivity": 0.0}}, "lights": {
        "Key": {"colorMultiplier": [0.5, 1.0, 2.0], "intensityMultiplier": 1.5},
        "Strip": {"intensityMultiplier": 0.0}}},
    "tiled": {"relightLook": "1.0", "surfaces": {"Wall": dict(_TILED)}},
    # scale 1: the footprint's level lies mid-pyramid, where ssUV/S halves it visibly (5 % of the peak)
    "tiled-split": {"relightLook": "1.0", "surfaces": {"Left": {"normalMap": "maps/ridges8.png", "shininess": 300.0}}},
    "mirror-bumpy": {"relightLook": "1.0", "surfaces": {"Wall": {
        "normalMap": "maps/bumps16.png", "shininess": 20000.0, "reflectivity": 1.0, "r0": 0.5}}},
})

_A = "analytic.md#"

def _an(name: str) -> dict:
    return dict(estimator="analytic", tolerance=TOLERANCES[name][0], tolerance_reason=name)


_AN = _an("TOL_ANALYTIC_LTC")
_AN_DIFF = _an("TOL_ANALYTIC_DIFFUSE")
_AEST = (_A + "3-unshadowed-direct-light-four-integrals", _A + "4-shadows-the-ratio-estimator", _A + "7-the-image")
_APRE = (_A + "6-prefiltered-normal-maps", _A + "5-shading-cells-and-the-shading-rate")

CASES += [
    _c("analytic/disc-pages", "analytic estimator, Lambert look, two disc lights with different page classes: lit "
       "pages (R = 1), mixed pages (ratio estimator) and covered occluded pages (the light is skipped)",
       "floor-per-light", "lambert-floor", spec=_AEST, **_AN_DIFF),
    _c("analytic/rect-pages", "analytic estimator, one tilted spun rect light with an occluder, the default glossy "
       "material (IB1 of a polygon, LTC lobe, IB3)", "floor-rect", spec=_AEST, **_AN),
    _c("analytic/energy-compensation", "analytic estimator, the glossy floor with energy compensation (diffuse "
       "weight 1 - r E_spec(n.wo) on IB1)", "floor-rect", "energy-on",
       spec=_AEST + (_S + "102-energy-compensation",), **_AN),
    _c("analytic/several-lights", "analytic estimator, Lambert look, three lights (disc, rect, disc) with look "
       "multipliers (one light off)", "floor-three-lights", "lambert-multipliers",
       spec=_AEST + (_S + "9-light-geometry-and-radiance",), **_AN_DIFF),
    _c("analytic/grazing-view", "analytic estimator, camera 0.02 above a 30-unit floor (n.wo ~ 1e-3), a pure glossy "
       "reflection", "grazing-view", spec=_AEST, **_an("TOL_ANALYTIC_LTC_GRAZING")),
    _c("analytic/grazing-light", "analytic estimator, Lambert look, a light strip 1e-3..7e-3 above the floor "
       "(cos_i ~ 1e-3)", "grazing-light", "lambert-floor", spec=_AEST, **_an("TOL_ANALYTIC_GRAZING")),
    _c("analytic/light-touching-parallel", "analytic estimator, Lambert look, a disc 2e-4 above the floor facing it "
       "(1e-4 of the scene size; the disc fills the hemisphere, its rim passes just above points)",
       "touching-parallel", "lambert-floor", spec=_AEST, **_an("TOL_ANALYTIC_DISC_CONTACT")),
    _c("analytic/light-touching-edge", "analytic estimator, Lambert look, a tilted rect whose lower edge is 2e-4 above "
       "the floor", "touching-edge", "lambert-floor", spec=_AEST, **_an("TOL_ANALYTIC_NEAR")),
    _c("analytic/shininess-0", "analytic estimator, shininess 0 (the widest lobe, D = 1/pi) on both halves",
       "floor-two-materials", "shininess-0", spec=_AEST, **_AN),
    _c("analytic/shininess-1e5", "analytic estimator, shininess 1e5 with the mirror direction inside a small disc",
       "mirror-lobe", "shininess-1e5", spec=_AEST, **_AN),
    _c("analytic/mirror-bumpy", "analytic estimator, shininess 2e4, reflectivity 1 on a 16-bit bump map: "
       "near-mirror lobes in many directions", "wall-small", "mirror-bumpy", spec=_AEST,
       **_an("TOL_ANALYTIC_LTC_SHARP")),
    _c("analytic/far-from-origin", "analytic estimator, Lambert look, the half-precision scene 1e4 units from the "
       "origin", "far-from-origin", "lambert-floor", spec=_AEST + (_B + "84-precision",), **_AN_DIFF),
    _c("analytic/half", "analytic estimator, positions, normals and tangents stored as HALF, a glossy floor "
       "(shininess 400)", "floor-half", spec=_AEST + (_B + "84-precision",), **_AN),
    _c("analytic/tiny-light", "analytic estimator, Lambert look, a disc of radius 1e-5 (the point-light limit)",
       "tiny-light", "lambert-floor", spec=_AEST, **_an("TOL_ANALYTIC_TINY")),
    _c("analytic/prefilter-rate-2", "analytic estimator, prefiltered tiled map (3.3 texels per UV subsample), "
       "shading rate 2 = S", "wall-small", "tiled", prefilter=True, shading_rate=2, spec=_AEST + _APRE, **_AN),
    _c("analytic/prefilter-rate-1", "analytic estimator, prefiltered tiled map, shading rate 1 (one representative "
       "per surface and pixel)", "wall-small", "tiled", prefilter=True, shading_rate=1, spec=_AEST + _APRE, **_AN),
    _c("analytic/mc-prefilter-rate-1", "Monte Carlo estimator with the prefiltered tiled map at shading rate 1: the "
       "pyramid, footprint, trilinear lookup, Toksvig and cells at float32 tolerance", "wall-small", "tiled",
       prefilter=True, shading_rate=1, spec=_APRE + (_A + "7-the-image",)),
    _c("analytic/mc-rate-1", "Monte Carlo estimator at shading rate 1 with two surfaces and an occluder edge inside "
       "pixels: representatives and coverage weights", "ss-2-2", shading_rate=1,
       spec=(_A + "5-shading-cells-and-the-shading-rate", _A + "7-the-image")),
    _c("analytic/mc-prefilter-split", "Monte Carlo estimator, prefiltered normal map on ssGeometry 4 > ssUV 2 at shading "
       "rate 2 (a cell of 2 x 2 shading subsamples spans one UV subsample)", "ss-4-2", "tiled-split", prefilter=True,
       shading_rate=2,
       spec=_APRE + (_A + "7-the-image",)),
    _c("analytic/delta-identity", "delta mode, analytic estimator with prefiltering, the base look itself: the image "
       "is the beauty exactly (the request applies to both terms)", "room-small", "room-identity", mode="delta",
       estimator="analytic", prefilter=True, tolerance=TOL_EXACT, tolerance_reason="TOL_EXACT",
       spec=(_A + "7-the-image", _S + "13-composite-modes")),
    _c("analytic/delta-look", "delta mode, analytic estimator with prefiltering, a look changing materials, a map and "
       "light multipliers", "room-small", "room-changes", mode="delta", prefilter=True,
       spec=(_A + "7-the-image", _S + "13-composite-modes") + _APRE, **_AN),
]


#: Error rules without a reject case of their own, each with why no bundle can break it for a
#: complete runtime (one that implements every feature of this spec version). Everything else in
#: the registry with severity error has a case (tests/test_conformance_cases.py checks both ways).
NO_REJECT_CASE: dict[str, str] = {
    "RB-FEA-002": "a runtime that lacks a known feature breaks it, not a bundle: a complete runtime implements "
                  "every feature, and a feature no runtime knows is RB-FEA-001",
}


def write_look(path: Path, look: dict | str | Callable[[], dict]) -> None:
    """Write a look document (a dict as JSON, a str verbatim)."""
    doc = look() if callable(look) else look
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc, indent=1, sort_keys=True) + "\n")


def copy_tree(src: Path, dst: Path) -> None:
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
