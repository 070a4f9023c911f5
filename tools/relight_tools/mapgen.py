"""Procedural height maps and the normal maps derived from them (``relight maps``).

Every pattern is a height field :math:`Z \\in [0, 1]` on a square, seamlessly tiling texture (row 0 =
top, as the spec's maps). Its normal map is the spec's height-map normal (spec/shading.md §7) for the
kind's ``height_scale`` :math:`k` (height units per texel), computed in float64:

.. math:: t = \\operatorname{normalize}\\big(-k\\,\\partial Z/\\partial x,\\ -k\\,\\partial Z/\\partial y,\\ 1\\big)

with wrapped central differences and :math:`y` up the image, so binding ``<kind>_normal.png`` or
``<kind>_height.png`` with ``heightScale`` = k shades the same (up to 16-bit quantisation).

Files per kind (``write_maps``):

* ``<kind>_height.png`` 16-bit gray (c = round(Z * 65535)), ``<kind>_height.exr`` float ``Y``;
* ``<kind>_normal.png`` 16-bit RGB, c = round(v * 32767 + 32768): the spec's 16-bit decoding
  (c - 32768) / 32767 gives back v, and flat texels are exactly (32768, 32768, 65535) → (0, 0, 1);
* ``<kind>_normal.exr`` float ``R G B`` (the unit vectors as computed);
* ``<kind>_albedo.png`` 8-bit sRGB color and ``<kind>_mask.png`` 8-bit gray grout/seam mask
  (255 = grout), for DCC use (a Look's material has one base color, no albedo texture);
* ``maps.json``: every kind with its ``heightScale`` and file names.

Flat regions are exactly constant in Z (tile tops 1, grout 0), so their central differences are
exactly 0 and their normals exactly (0, 0, 1).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = [
    "MapSet",
    "KINDS",
    "make_map",
    "normals_from_height64",
    "encode_normals16",
    "write_maps",
    "write_png16",
]


@dataclass
class MapSet:
    """One generated pattern. ``height``: float64 [S, S] in [0, 1]; ``albedo``: float64 [S, S, 3]
    linear RGB in [0, 1]; ``mask``: bool [S, S] grout/seam; ``height_scale``: k of the normals."""

    kind: str
    height: np.ndarray
    albedo: np.ndarray
    mask: np.ndarray
    height_scale: float

    @property
    def normals(self) -> np.ndarray:
        """float64 [S, S, 3] unit tangent-space normals (shading.md §7 with k = height_scale)."""
        return normals_from_height64(self.height, self.height_scale)


def normals_from_height64(z: np.ndarray, k: float) -> np.ndarray:
    """Spec height-map normals in float64: wrapped central differences in texel units, y up."""
    z = np.asarray(z, dtype=np.float64)
    dzdx = (np.roll(z, -1, axis=1) - np.roll(z, 1, axis=1)) * 0.5
    dzdy = (np.roll(z, 1, axis=0) - np.roll(z, -1, axis=0)) * 0.5
    v = np.stack([-k * dzdx, -k * dzdy, np.ones_like(z)], axis=-1)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def encode_normals16(n: np.ndarray) -> np.ndarray:
    """Unit vectors float [..., 3] → uint16 codes round(v * 32767 + 32768); exact for 0 and 1."""
    return np.rint(np.clip(n, -1.0, 1.0) * 32767.0 + 32768.0).astype(np.uint16)


# ------------------------------------------------------------------------------------------------
# Profiles and signed distances (texel units; texel centres at half-integers)


def _grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5, indexing="ij")
    return cols, rows


def _bevel(d: np.ndarray, width: float) -> np.ndarray:
    """Rounded edge: 0 at the tile outline (d = 0), rising as a quarter sine to 1 at d = width; flat 1
    beyond, flat 0 outside (d < 0). Continuous, so the normal map has no spikes."""
    t = np.clip(d / width, 0.0, 1.0)
    z = np.sin(0.5 * np.pi * t)
    z[t >= 1.0] = 1.0
    z[t <= 0.0] = 0.0
    return z


def _rounded_rect_inside(qx: np.ndarray, qy: np.ndarray, hx: float, hy: float, corner: float) -> np.ndarray:
    """Distance inside a rounded rectangle (half sizes hx, hy, corner radius) centred at 0; < 0 outside."""
    dx = np.abs(qx) - (hx - corner)
    dy = np.abs(qy) - (hy - corner)
    outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    return -(outside + np.minimum(np.maximum(dx, dy), 0.0) - corner)


def _tint(size: int, cells_id: np.ndarray, base: tuple[float, float, float], spread: float, seed: int) -> np.ndarray:
    """Per-tile color variation: each tile id gets base * (1 + spread * uniform(-1, 1))."""
    rng = np.random.default_rng(seed)
    ids = cells_id.astype(np.int64)
    lut = 1.0 + spread * rng.uniform(-1.0, 1.0, size=int(ids.max()) + 1)
    return np.clip(np.asarray(base)[None, None, :] * lut[ids][..., None], 0.0, 1.0)


def _compose(kind: str, z: np.ndarray, tile_rgb: np.ndarray, grout: np.ndarray, grout_rgb, k: float) -> MapSet:
    albedo = np.where(grout[..., None], np.asarray(grout_rgb)[None, None, :], tile_rgb)
    return MapSet(kind, z, albedo, grout, k)


def _square_tiles(size: int, n: int, seed: int, kind: str) -> MapSet:
    cell = size / n
    cols, rows = _grid(size)
    qx = np.mod(cols, cell) - 0.5 * cell
    qy = np.mod(rows, cell) - 0.5 * cell
    grout = 0.05 * cell
    d = _rounded_rect_inside(qx, qy, 0.5 * cell - grout, 0.5 * cell - grout, 0.12 * cell)
    z = _bevel(d, 0.1 * cell)
    ids = np.floor(rows / cell) * n + np.floor(cols / cell)
    rgb = _tint(size, ids, (0.80, 0.81, 0.82), 0.04, seed)
    # k = 0.05 cell: the bevel rises by k texels over 0.1 cell texels, steepest slope pi/4 (38 degrees)
    return _compose(kind, z, rgb, d <= 0, (0.35, 0.34, 0.32), 0.05 * cell)


def _subway(size: int, seed: int) -> MapSet:
    rows_n = 8  # 8 courses of 2:1 bricks, 4 per course; odd courses shifted by half a brick
    h = size / rows_n
    w = 2.0 * h
    cols, rows = _grid(size)
    course = np.floor(rows / h)
    shift = np.where(np.mod(course, 2) == 1, 0.5 * w, 0.0)
    x = np.mod(cols + shift, size)
    qx = np.mod(x, w) - 0.5 * w
    qy = np.mod(rows, h) - 0.5 * h
    grout = 0.06 * h
    d = _rounded_rect_inside(qx, qy, 0.5 * w - grout, 0.5 * h - grout, 0.15 * h)
    z = _bevel(d, 0.2 * h)
    ids = course * (size // int(w) + 1) + np.floor(x / w)
    rgb = _tint(size, ids, (0.86, 0.86, 0.84), 0.03, seed)
    return _compose("subway", z, rgb, d <= 0, (0.30, 0.30, 0.30), 0.06 * h)


def _hexagon(size: int, seed: int) -> MapSet:
    # Pointy-top hexagons: horizontal period sqrt(3) R, vertical period 3 R. A square map holds 7
    # columns and 4 double rows; sqrt(3) * 7 / (3 * 4 * ...) differs from square by ~1%, absorbed by
    # scaling x, so the hexagons are 1% wider than regular ones and the map tiles exactly.
    nx, ny = 7, 4
    px = size / nx  # horizontal period in texels
    py = size / ny  # vertical period (two rows)
    R = py / 3.0
    cols, rows = _grid(size)
    # candidate centres: lattice A at (i px, j py), lattice B shifted by (px/2, py/2)
    best = np.full(cols.shape, np.inf)
    dist_edge = np.zeros(cols.shape)
    ids = np.zeros(cols.shape)
    sx = (math.sqrt(3.0) * R) / px  # x scale making the cells regular hexagons in (x*sx, y)
    for lattice, (ox, oy) in enumerate(((0.0, 0.0), (0.5 * px, 0.5 * py))):
        ci = np.round((cols - ox) / px)
        cj = np.round((rows - oy) / py)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                cx = (ci + di) * px + ox
                cy = (cj + dj) * py + oy
                dx = (cols - cx) * sx
                dy = rows - cy
                r2 = dx * dx + dy * dy
                # distance to the hexagon's edge: apothem minus the largest projection on the 3 normals
                a = R * math.sqrt(3.0) / 2.0
                proj = np.maximum.reduce([np.abs(dx), np.abs(0.5 * dx + math.sqrt(3) / 2 * dy),
                                          np.abs(0.5 * dx - math.sqrt(3) / 2 * dy)])
                closer = r2 < best
                best = np.where(closer, r2, best)
                dist_edge = np.where(closer, a - proj, dist_edge)
                ids = np.where(closer, (np.mod(cj + dj, ny) * nx + np.mod(ci + di, nx)) * 2 + lattice, ids)
    grout = 0.07 * R
    d = dist_edge - grout
    z = _bevel(d, 0.15 * R)
    rgb = _tint(size, ids, (0.70, 0.74, 0.78), 0.05, seed)
    return _compose("hexagon", z, rgb, d <= 0, (0.32, 0.31, 0.30), 0.05 * R)


def _pyramids(size: int, seed: int) -> MapSet:
    n = 8
    cell = size / n
    cols, rows = _grid(size)
    qx = np.abs(np.mod(cols, cell) - 0.5 * cell)
    qy = np.abs(np.mod(rows, cell) - 0.5 * cell)
    half = 0.42 * cell  # pyramid base half-width; the rest of the cell is a flat base at 0
    z = np.clip(1.0 - np.maximum(qx, qy) / half, 0.0, 1.0)
    base = z <= 0.0
    rgb = np.broadcast_to(np.array([0.75, 0.75, 0.75]), z.shape + (3,)).copy()
    return _compose("pyramid", z, rgb, base, (0.55, 0.55, 0.55), 0.3 * half)


def _spheres(size: int, seed: int) -> MapSet:
    n = 8
    cell = size / n
    cols, rows = _grid(size)
    qx = np.mod(cols, cell) - 0.5 * cell
    qy = np.mod(rows, cell) - 0.5 * cell
    R = 0.4 * cell
    r2 = qx * qx + qy * qy
    z = np.sqrt(np.maximum(R * R - r2, 0.0)) / R
    base = z <= 0.0
    rgb = np.broadcast_to(np.array([0.75, 0.75, 0.75]), z.shape + (3,)).copy()
    return _compose("sphere", z, rgb, base, (0.55, 0.55, 0.55), 0.25 * R)


def _periodic_noise(size: int, rng: np.random.Generator, octaves: int = 4) -> np.ndarray:
    """Smooth noise that tiles exactly: a sum of sinusoids with integer frequencies per map."""
    cols, rows = _grid(size)
    u = cols / size * 2 * np.pi
    v = rows / size * 2 * np.pi
    out = np.zeros(cols.shape)
    for o in range(octaves):
        f = 2 ** o
        for _ in range(3):
            a, b = rng.integers(-f, f + 1, size=2)
            if a == 0 and b == 0:
                continue
            out += rng.uniform(0.5, 1.0) / f * np.sin(a * u + b * v + rng.uniform(0, 2 * np.pi))
    return out / max(np.abs(out).max(), 1e-12)


def _wood(size: int, seed: int) -> MapSet:
    rng = np.random.default_rng(seed)
    planks = 4  # planks run along x (u); seams every size/planks rows
    cols, rows = _grid(size)
    ph = size / planks
    plank = np.floor(rows / ph)
    noise = _periodic_noise(size, rng)
    # grain: rings of a log cut along its length, bent by noise; integer ring count keeps it tiling
    rings = 12
    phase = rng.uniform(0, 2 * np.pi, size=planks)[plank.astype(int)]
    g = 0.5 + 0.5 * np.sin(2 * np.pi * rings * (rows / size) + 3.0 * noise + phase)
    qy = np.mod(rows, ph) - 0.5 * ph
    seam_d = 0.5 * ph - np.abs(qy) - 0.02 * ph  # distance inside the plank, < 0 in the seam
    seam = seam_d <= 0
    z = _bevel(seam_d, 0.05 * ph) * (0.85 + 0.15 * g)  # grain relief on the plank, 0 in the seam
    light = np.array([0.55, 0.38, 0.22])
    dark = np.array([0.36, 0.22, 0.12])
    tone = (1.0 + 0.08 * rng.uniform(-1, 1, size=planks))[plank.astype(int)][..., None]
    rgb = np.clip((dark + (light - dark) * g[..., None]) * tone, 0.0, 1.0)
    return _compose("wood", z, rgb, seam, (0.12, 0.08, 0.05), 0.02 * ph)


#: kind -> generator(size, seed)
KINDS: dict[str, Callable[[int, int], MapSet]] = {
    "tiles": lambda size, seed: _square_tiles(size, 4, seed, "tiles"),
    "tiles-small": lambda size, seed: _square_tiles(size, 8, seed, "tiles-small"),
    "tiles-large": lambda size, seed: _square_tiles(size, 2, seed, "tiles-large"),
    "subway": _subway,
    "hexagon": _hexagon,
    "pyramid": _pyramids,
    "sphere": _spheres,
    "wood": _wood,
}


def make_map(kind: str, size: int = 512, seed: int = 0) -> MapSet:
    """Generate one pattern (``KINDS``); ``size`` texels per side (>= 16)."""
    if kind not in KINDS:
        raise ValueError(f"unknown map kind {kind!r}; choose from {', '.join(KINDS)}")
    if not isinstance(size, int) or size < 16:
        raise ValueError(f"map size must be an integer >= 16, got {size!r}")
    return KINDS[kind](size, seed)


def write_png16(path: str | os.PathLike, img: np.ndarray) -> None:
    """Write uint16 [H, W] or [H, W, C] as a 16-bit PNG (zlib level 9)."""
    from relight.imageio import write_png

    write_png(path, np.asarray(img, dtype=np.uint16), compression=9)


def _srgb8(linear: np.ndarray) -> np.ndarray:
    from relight.imageio import to_srgb8

    return to_srgb8(linear)


def write_maps(out_dir: str | os.PathLike, kinds: list[str] | None = None, size: int = 512, seed: int = 0,
               formats: tuple[str, ...] = ("png", "exr")) -> dict:
    """Write the files of every kind to ``out_dir``; returns the ``maps.json`` index (also written)."""
    from relight.exrio import write_exr
    from relight.files import write_text
    from relight.imageio import write_png

    kinds = list(kinds or KINDS)
    for k in kinds:
        if k not in KINDS:
            raise ValueError(f"unknown map kind {k!r}; choose from {', '.join(KINDS)}")
    for f in formats:
        if f not in ("png", "exr"):
            raise ValueError(f"unknown map format {f!r}; use png and/or exr")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    index: dict = {"size": size, "seed": seed, "maps": {}}
    for k in kinds:
        m = make_map(k, size, seed)
        n = m.normals
        files: dict[str, str] = {}
        if "png" in formats:
            write_png16(out / f"{k}_height.png", np.rint(m.height * 65535.0).astype(np.uint16))
            write_png16(out / f"{k}_normal.png", encode_normals16(n))
            files.update(height_png=f"{k}_height.png", normal_png=f"{k}_normal.png")
        if "exr" in formats:
            write_exr(out / f"{k}_height.exr", {"Y": m.height.astype(np.float32)})
            write_exr(out / f"{k}_normal.exr", {c: n[..., i].astype(np.float32) for i, c in enumerate("RGB")})
            files.update(height_exr=f"{k}_height.exr", normal_exr=f"{k}_normal.exr")
        write_png(out / f"{k}_albedo.png", _srgb8(m.albedo))
        write_png(out / f"{k}_mask.png", (m.mask * 255).astype(np.uint8))
        files.update(albedo=f"{k}_albedo.png", mask=f"{k}_mask.png")
        index["maps"][k] = {"heightScale": m.height_scale, "files": files}
    write_text(out / "maps.json", json.dumps(index, indent=2) + "\n")  # last: the index of complete files
    return index
