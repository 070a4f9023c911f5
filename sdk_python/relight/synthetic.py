"""Analytic synthetic scenes: physically consistent bundles built in numpy, no renderer needed.

:func:`make_room` ray casts a small tiled bathroom-like room with exact analytic intersections
(bounded planes, an axis-aligned box, a vertical cylinder section) in float64 and returns a
:class:`relight.model.BundleData` whose G-buffers, light samples, paged visibility, base look,
normal map and (synthetic) beauty all agree with each other and with the shading equations of the
format contract. It stands in for the Mitsuba converter in tests and demos.

Scene (metres, world +Y up, the camera looks along world -Z)::

    x in [-1.2, 1.2], y in [0, 2.5], z in [-2.4, 0]   (open at z = 0, the camera stands inside)

    Floor      y = 0          surface id 1   u = (x + 1.2) / 1.2, v = -z / 1.2
    BackWall   z = -2.4       surface id 2   u = (x + 1.2) / 1.2, v = y / 1.2
               (curved=True: concave cylinder section, axis x = 0, z = -1.5, radius 1.5,
                meeting the side walls at z = -2.4; u = arc length / 1.2, v = y / 1.2)
    LeftWall   x = -1.2       surface id 3   u = -z / 1.2,        v = y / 1.2
    RightWall  x = +1.2       surface id 4   u = (z + 2.4) / 1.2, v = y / 1.2
    ceiling    y = 2.5        surface id 0   (not re-shadable, but occludes)
    Cabinet    box [-1.1, -0.5] x [0, 0.9] x [-2.3, -1.7], surface id 0 (static occluder)
    CeilingLight  DiskLight, radius 0.2, centre (0.1, 2.45, -1.3), emitting towards -Y
    Window        RectLight 0.9 (along z) x 0.7 (along y), centre (1.19, 1.45, -1.25), emitting towards -X
                  (only with rect_light=True)

One UV unit is 1.2 m; the tile normal map holds 4 x 4 tiles, so the tiles are 0.3 m.
"""

from __future__ import annotations

import math
import os
import tempfile

import numpy as np

from .model import (BundleData, Camera, GeometryBuffer, IndirectIrradiance, Light, LightVisibility, Material, Surface,
                    UVBuffer)
from .visibility import PageBuilder

__all__ = [
    "make_room",
    "make_indirect",
    "make_tile_normal_map",
    "ROOM_HALF_WIDTH",
    "ROOM_HEIGHT",
    "ROOM_DEPTH",
    "CABINET_MIN",
    "CABINET_MAX",
    "CYLINDER_CENTER_Z",
    "CYLINDER_RADIUS",
    "UV_METRES",
    "SHADOW_RAY_OFFSET",
    "SURFACE_NAMES",
    "TILE_MAP_PATH",
    "BASE_LOOK_MAP_PREFIX",
]

# ----------------------------------------------------------------------------------------------
# Scene constants (public so that tests can check the data against an independent implementation)

ROOM_HALF_WIDTH = 1.2  #: the side walls are at x = -/+ this
ROOM_HEIGHT = 2.5  #: the ceiling is at y = this
ROOM_DEPTH = 2.4  #: the flat back wall is at z = -this; the room is open at z = 0
CABINET_MIN = np.array([-1.1, 0.0, -2.3])  #: cabinet box lower corner (world)
CABINET_MAX = np.array([-0.5, 0.9, -1.7])  #: cabinet box upper corner (world)
#: curved back wall: vertical cylinder around (x=0, z=CYLINDER_CENTER_Z); the wall is its z <= centre half
CYLINDER_CENTER_Z = -1.5
CYLINDER_RADIUS = 1.5
UV_METRES = 1.2  #: metres per UV unit on every re-shadable surface
#: Shadow rays start at hit + SHADOW_RAY_OFFSET * geometric normal. A ray starting exactly on its own
#: surface can re-hit that surface at t ~ 0 through rounding ("shadow acne"), most visibly on the
#: concave cylinder and for grazing rays. 1e-4 * room size (0.25 mm) is ~1e11 float64 ulps and ~1000
#: float32 ulps of a camera-relative position, so it also absorbs re-computation from the stored
#: float32 P, yet it is far below every geometric feature (the cabinet stands 10 cm off the walls), so
#: it does not let light leak under or behind the cabinet.
SHADOW_RAY_OFFSET = 1e-4 * ROOM_HEIGHT
SURFACE_NAMES = {1: "Floor", 2: "BackWall", 3: "LeftWall", 4: "RightWall"}
TILE_MAP_PATH = "maps/tiles.png"  #: bundle-relative path of the tile normal map
#: Prefix of the map paths in ``base_look``: the base look is embedded in bundle.usda and its map
#: paths are bundle-root-relative (spec/bundle.md), so none.
BASE_LOOK_MAP_PREFIX = ""

_CAMERA_POS = np.array([0.0, 1.45, -0.05])
_CAMERA_PITCH_DEG = -12.0  # looking slightly down
_FOCAL = 18.0
_V_APERTURE = 32.0  # horizontal aperture = V * W / H, square pixels

_DISK_CENTER = np.array([0.1, 2.45, -1.3])
_DISK_RADIUS = 0.2
_DISK_COLOR = (1.0, 0.95, 0.85)
_DISK_INTENSITY = 22.0
_RECT_CENTER = np.array([ROOM_HALF_WIDTH - 0.01, 1.45, -1.25])
_RECT_SIZE = (0.9, 0.7)  # light-local (x, y) = world (-z, +y)
_RECT_COLOR = (0.85, 0.92, 1.0)
_RECT_INTENSITY = 6.0

# internal primitive ids: 1..4 = surface ids, 5 = ceiling, 6 = cabinet
_PRIM_CEILING = 5
_PRIM_CABINET = 6
_AMBIENT = 0.03
_TOL = 1e-9  # inclusive tolerance on rectangle bounds so primary rays do not slip through edges
_RAYS_PER_CHUNK = 1 << 18  # bounded memory: shadow / shading work arrays are ~ this many rays

_WALL_MATERIAL = Material(base_color=(0.78, 0.79, 0.80), reflectivity=0.6, r0=0.04, shininess=300.0)
_FLOOR_MATERIAL = Material(base_color=(0.56, 0.52, 0.46), reflectivity=0.3, r0=0.04, shininess=40.0)
_CEILING_COLOR = (0.9, 0.9, 0.9)
_CABINET_COLOR = (0.55, 0.40, 0.28)

_TILE_MAP_SIZE = 256
_TILES_PER_MAP = 4


# ----------------------------------------------------------------------------------------------
# Normal map


def make_tile_normal_map(size: int = _TILE_MAP_SIZE, tiles: int = _TILES_PER_MAP) -> np.ndarray:
    """Procedural square-tile normal map: flat tile tops, rounded bevels, flat grout.

    Returns uint16 [size, size, 3], tangent-space normals encoded as c = round(v * 32767 + 32768)
    (OpenGL convention: red = +T / +u, green = +B / +v, image row 0 = top, i.e. v = 1). Flat texels
    are exactly (32768, 32768, 65535), which decodes to (0, 0, 1).
    """
    if size < 1 or tiles < 1:
        raise ValueError("size and tiles must be >= 1")
    cell = size / tiles
    grout = 0.05 * cell  # grout half-width around each tile, in texels
    bevel = 0.1 * cell  # width of the rounded bevel
    corner = 0.1 * cell  # corner radius of the tile top outline
    amplitude = 0.05 * cell  # bevel height in texels

    def height(col: np.ndarray, row: np.ndarray) -> np.ndarray:
        qx = np.abs(np.mod(col, cell) - 0.5 * cell)
        qy = np.abs(np.mod(row, cell) - 0.5 * cell)
        half = 0.5 * cell - grout - corner
        dx = qx - half
        dy = qy - half
        outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
        sd = outside + np.minimum(np.maximum(dx, dy), 0.0) - corner  # rounded-square SDF, < 0 inside
        t = np.clip(-sd / bevel, 0.0, 1.0)
        return amplitude * np.sin(0.5 * np.pi * t)

    rows, cols = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5, indexing="ij")
    e = 0.5
    dh_dcol = (height(cols + e, rows) - height(cols - e, rows)) / (2 * e)
    dh_drow = (height(cols, rows + e) - height(cols, rows - e)) / (2 * e)
    # tangent space: x = +u = +col, y = +v = -row  ->  n = (-dh/dx, -dh/dy, 1) = (-dh/dcol, +dh/drow, 1)
    n = np.stack([-dh_dcol, dh_drow, np.ones_like(dh_dcol)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    enc = np.rint(np.clip(n, -1.0, 1.0) * 32767.0 + 32768.0).astype(np.uint16)
    flat = (dh_dcol == 0.0) & (dh_drow == 0.0)
    enc[flat] = (32768, 32768, 65535)
    return enc


def _png16_bytes(img: np.ndarray) -> bytes:
    """Encode uint16 [H, W, C] as a 16-bit PNG with OpenImageIO (via a temporary file)."""
    import OpenImageIO as oiio

    fd, path = tempfile.mkstemp(suffix=".png")
    os.close(fd)
    try:
        out = oiio.ImageOutput.create(path)
        if out is None:
            raise RuntimeError(f"OpenImageIO cannot write PNG: {oiio.geterror()}")
        spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.UINT16)
        if not out.open(path, spec) or not out.write_image(np.ascontiguousarray(img)):
            err = out.geterror()
            out.close()
            raise RuntimeError(f"OpenImageIO failed to write PNG: {err}")
        out.close()
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.unlink(path)


def _decode_normal_map(enc: np.ndarray) -> np.ndarray:
    """uint16 [h, w, 3] -> float64 [h, w, 3] unit tangent-space normals (design: 16-bit decode)."""
    v = np.clip((enc.astype(np.float64) - 32768.0) / 32767.0, -1.0, 1.0)
    ln = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = np.isfinite(ln) & (ln > 0)
    return np.where(ok, v / np.where(ok, ln, 1.0), np.array([0.0, 0.0, 1.0]))


def _sample_bilinear_repeat(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear, repeat-wrapped lookup of float64 tex [h, w, C] at uv [n, 2]; texel space
    (u * w, (1 - v) * h), texel centres at half-integers. Returns float64 [n, C]."""
    th, tw = tex.shape[:2]
    fx = uv[:, 0] * tw - 0.5
    fy = (1.0 - uv[:, 1]) * th - 0.5
    x0 = np.floor(fx)
    y0 = np.floor(fy)
    wx = (fx - x0)[:, None]
    wy = (fy - y0)[:, None]
    x0 = x0.astype(np.int64) % tw
    y0 = y0.astype(np.int64) % th
    x1 = (x0 + 1) % tw
    y1 = (y0 + 1) % th
    top = tex[y0, x0] * (1 - wx) + tex[y0, x1] * wx
    bot = tex[y1, x0] * (1 - wx) + tex[y1, x1] * wx
    return top * (1 - wy) + bot * wy


# ----------------------------------------------------------------------------------------------
# Geometry: analytic intersections (float64, broadcasting over leading axes)


def _footprint_zmin(x: np.ndarray, curved: bool) -> np.ndarray:
    """Back edge of the room footprint at x (the back wall's z)."""
    if not curved:
        return np.full_like(x, -ROOM_DEPTH)
    return CYLINDER_CENTER_Z - np.sqrt(np.maximum(CYLINDER_RADIUS**2 - x * x, 0.0))


def _t_plane(o: np.ndarray, d: np.ndarray, axis: int, value: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray parameter of the plane coordinate[axis] = value, and the hit's two other coordinates."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (value - o[..., axis]) / d[..., axis]
    a, b = [k for k in range(3) if k != axis]
    return t, o[..., a] + t * d[..., a], o[..., b] + t * d[..., b]


def _in(v: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray) -> np.ndarray:
    return (v >= lo - _TOL) & (v <= hi + _TOL)


def _hit_floor_ceiling(o, d, y: float, curved: bool):
    t, hx, hz = _t_plane(o, d, 1, y)
    ok = _in(hx, -ROOM_HALF_WIDTH, ROOM_HALF_WIDTH) & _in(hz, _footprint_zmin(hx, curved), 0.0)
    return t, ok


def _hit_side_wall(o, d, x: float):
    t, hy, hz = _t_plane(o, d, 0, x)
    ok = _in(hy, 0.0, ROOM_HEIGHT) & _in(hz, -ROOM_DEPTH, 0.0)
    return t, ok


def _hit_back_plane(o, d):
    t, hx, hy = _t_plane(o, d, 2, -ROOM_DEPTH)
    ok = _in(hx, -ROOM_HALF_WIDTH, ROOM_HALF_WIDTH) & _in(hy, 0.0, ROOM_HEIGHT)
    return t, ok


def _hit_cylinder(o, d, tmin: float, tmax: float):
    """First hit in (tmin, tmax) with the back (z <= centre) half of the cylinder, |x| <= half width,
    0 <= y <= height. Returns t (inf where none)."""
    ox = o[..., 0]
    oz = o[..., 2] - CYLINDER_CENTER_Z
    dx = d[..., 0]
    dz = d[..., 2]
    a = dx * dx + dz * dz
    b = ox * dx + oz * dz  # half of the usual b
    c = ox * ox + oz * oz - CYLINDER_RADIUS**2
    disc = b * b - a * c
    best = np.full(np.broadcast_shapes(ox.shape, dx.shape), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        for sign in (-1.0, 1.0):
            t = (-b + sign * sq) / a
            hx = ox + t * dx
            hz = oz + t * dz
            hy = o[..., 1] + t * d[..., 1]
            ok = (
                (disc >= 0)
                & (a > 0)
                & (t > tmin)
                & (t < tmax)
                & (hz <= 0.0)
                & _in(hx, -ROOM_HALF_WIDTH, ROOM_HALF_WIDTH)
                & _in(hy, 0.0, ROOM_HEIGHT)
            )
            best = np.where(ok & (t < best), t, best)
    return best


def _hit_box(o, d, lo: np.ndarray, hi: np.ndarray):
    """Slab test. Returns (t_near, t_far, entry axis); no hit where t_near > t_far."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (lo - o) * inv
        t2 = (hi - o) * inv
    # 0 * inf = nan for rays parallel to a slab starting on its plane: treat as inside the slab
    tl = np.nan_to_num(np.minimum(t1, t2), nan=-np.inf)
    th = np.nan_to_num(np.maximum(t1, t2), nan=np.inf)
    return tl.max(axis=-1), th.min(axis=-1), tl.argmax(axis=-1)


def _segment_occluded(o: np.ndarray, d: np.ndarray, curved: bool) -> np.ndarray:
    """Any-hit test of the segments o + t d, 0 < t < 1, against every occluder of the room.

    o: float64 [n, 1, 3] (offset origins), d: float64 [n, k, 3] (to the light samples).
    Returns bool [n, k], True = blocked.
    """
    def seg(t):
        return (t > 0.0) & (t < 1.0)

    t, ok = _hit_floor_ceiling(o, d, 0.0, curved)
    occ = ok & seg(t)
    t, ok = _hit_floor_ceiling(o, d, ROOM_HEIGHT, curved)
    occ |= ok & seg(t)
    for x in (-ROOM_HALF_WIDTH, ROOM_HALF_WIDTH):
        t, ok = _hit_side_wall(o, d, x)
        occ |= ok & seg(t)
    if curved:
        occ |= np.isfinite(_hit_cylinder(o, d, 0.0, 1.0))
    else:
        t, ok = _hit_back_plane(o, d)
        occ |= ok & seg(t)
    tn, tf, _ = _hit_box(o, d, CABINET_MIN, CABINET_MAX)
    occ |= (tn <= tf) & (tf > 0.0) & (tn < 1.0)
    return occ


def _cast(orig: np.ndarray, dirs: np.ndarray, curved: bool) -> dict[str, np.ndarray]:
    """Nearest hit of primary rays. orig float64 [3], dirs float64 [n, 3] (unit).

    Returns dict with 'prim' int8 [n] (0 = miss, 1..4 surfaces, 5 ceiling, 6 cabinet), 'P' world
    position, 'N' unit normal facing the camera, 'T' unit dP/du tangent (float64 [n, 3]) and 'uv'
    float64 [n, 2] (0 for non-re-shadable prims).
    """
    n = dirs.shape[0]
    o = np.broadcast_to(orig, dirs.shape)
    cands = []

    def keep(t, ok):
        return np.where(ok & (t > 1e-9), t, np.inf)

    cands.append(keep(*_hit_floor_ceiling(o, dirs, 0.0, curved)))  # 1 floor
    if curved:
        cands.append(_hit_cylinder(o, dirs, 1e-9, np.inf))  # 2 back wall
    else:
        cands.append(keep(*_hit_back_plane(o, dirs)))
    cands.append(keep(*_hit_side_wall(o, dirs, -ROOM_HALF_WIDTH)))  # 3 left
    cands.append(keep(*_hit_side_wall(o, dirs, ROOM_HALF_WIDTH)))  # 4 right
    cands.append(keep(*_hit_floor_ceiling(o, dirs, ROOM_HEIGHT, curved)))  # 5 ceiling
    tn, tf, axis = _hit_box(o, dirs, CABINET_MIN, CABINET_MAX)
    cands.append(np.where((tn <= tf) & (tn > 1e-9), tn, np.inf))  # 6 cabinet
    ts = np.stack(cands)
    best = ts.argmin(axis=0)
    tbest = ts[best, np.arange(n)]
    hit = np.isfinite(tbest)
    prim = np.where(hit, best + 1, 0).astype(np.int8)
    t = np.where(hit, tbest, 0.0)
    P = orig + t[:, None] * dirs
    N = np.zeros((n, 3))
    T = np.zeros((n, 3))
    uv = np.zeros((n, 2))
    x, y, z = P[:, 0], P[:, 1], P[:, 2]

    m = prim == 1  # floor: N +y, T +x, B = N x T = -z, v = -z
    N[m] = (0, 1, 0)
    T[m] = (1, 0, 0)
    uv[m, 0] = (x[m] + ROOM_HALF_WIDTH) / UV_METRES
    uv[m, 1] = -z[m] / UV_METRES
    m = prim == 2
    if curved:  # x = R sin(phi), z = zc - R cos(phi); inward normal, T = dP/dphi direction (+x at phi=0)
        phi = np.arctan2(x[m], CYLINDER_CENTER_Z - z[m])
        s, c = np.sin(phi), np.cos(phi)
        N[m] = np.stack([-s, np.zeros_like(s), c], axis=-1)
        T[m] = np.stack([c, np.zeros_like(s), s], axis=-1)
        phi_max = math.asin(ROOM_HALF_WIDTH / CYLINDER_RADIUS)
        uv[m, 0] = CYLINDER_RADIUS * (phi + phi_max) / UV_METRES
    else:  # N +z, T +x, B = +y
        N[m] = (0, 0, 1)
        T[m] = (1, 0, 0)
        uv[m, 0] = (x[m] + ROOM_HALF_WIDTH) / UV_METRES
    uv[m, 1] = y[m] / UV_METRES
    m = prim == 3  # left wall: N +x, T -z, B = x cross -z = +y
    N[m] = (1, 0, 0)
    T[m] = (0, 0, -1)
    uv[m, 0] = -z[m] / UV_METRES
    uv[m, 1] = y[m] / UV_METRES
    m = prim == 4  # right wall: N -x, T +z, B = -x cross z = +y
    N[m] = (-1, 0, 0)
    T[m] = (0, 0, 1)
    uv[m, 0] = (z[m] + ROOM_DEPTH) / UV_METRES
    uv[m, 1] = y[m] / UV_METRES
    m = prim == _PRIM_CEILING
    N[m] = (0, -1, 0)
    T[m] = (1, 0, 0)
    m = prim == _PRIM_CABINET
    if m.any():
        ax = axis[m]
        nrm = np.zeros((int(m.sum()), 3))
        nrm[np.arange(ax.size), ax] = -np.sign(dirs[m][np.arange(ax.size), ax])
        N[m] = nrm
        # any unit vector orthogonal to the face normal
        T[m] = np.where((ax == 0)[:, None], np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    return {"prim": prim, "P": P, "N": N, "T": T, "uv": uv}


def _camera(width: int, height: int) -> Camera:
    a = math.radians(_CAMERA_PITCH_DEG)
    c, s = math.cos(a), math.sin(a)
    m = np.eye(4)
    m[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]  # rotation about +X (negative angle: look down)
    m[:3, 3] = _CAMERA_POS
    return Camera(
        transform=m,
        focal_length=_FOCAL,
        horizontal_aperture=_V_APERTURE * width / height,
        vertical_aperture=_V_APERTURE,
        clipping_range=(0.01, 100.0),
    )


def _primary_rays(cam: Camera, width: int, height: int, s: int) -> np.ndarray:
    """Unit world directions float64 [H*s * W*s, 3] (row-major, row 0 = top) through subsample centres."""
    hs, ws = height * s, width * s
    px = (np.arange(ws) + 0.5) / s
    py = (np.arange(hs) + 0.5) / s
    lx = (px / width - 0.5) * cam.horizontal_aperture
    ly = (0.5 - py / height) * cam.vertical_aperture
    d = np.empty((hs, ws, 3))
    d[..., 0] = lx[None, :]
    d[..., 1] = ly[:, None]
    d[..., 2] = -cam.focal_length
    d = d.reshape(-1, 3) @ cam.transform[:3, :3].T
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


# ----------------------------------------------------------------------------------------------
# Lights


def _strata(n: int) -> tuple[int, int]:
    """Near-square factorisation n = a * b with a <= b."""
    a = int(math.isqrt(n))
    while n % a:
        a -= 1
    return a, n // a


def _disk_samples(n: int, radius: float, rng: np.random.Generator) -> np.ndarray:
    """Stratified in (r^2 / R^2, phi): a x b strata, one jittered sample each; r = R sqrt(u)."""
    nu, nphi = _strata(n)
    i, j = np.meshgrid(np.arange(nu), np.arange(nphi), indexing="ij")
    u = (i.ravel() + rng.random(n)) / nu
    phi = 2.0 * np.pi * (j.ravel() + rng.random(n)) / nphi
    r = radius * np.sqrt(u)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


def _rect_samples(n: int, w: float, h: float, rng: np.random.Generator) -> np.ndarray:
    """Jittered grid: a x b cells (the longer side of the rect gets the larger count)."""
    a, b = _strata(n)
    nx, ny = (b, a) if w >= h else (a, b)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x = ((i.ravel() + rng.random(n)) / nx - 0.5) * w
    y = ((j.ravel() + rng.random(n)) / ny - 0.5) * h
    return np.stack([x, y], axis=-1)


def _light_transform(rot_cols: list[tuple[float, float, float]], pos: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = np.array(rot_cols, dtype=np.float64).T  # columns = world images of local X, Y, Z
    m[:3, 3] = pos
    return m


def _make_lights(samples: int, rect_light: bool, rng: np.random.Generator) -> list[Light]:
    # local X -> +X, local Y -> -Z, local Z -> +Y: light-local -Z (emission) points down (-Y)
    disk = Light(
        name="CeilingLight",
        shape="disk",
        transform=_light_transform([(1, 0, 0), (0, 0, -1), (0, 1, 0)], _DISK_CENTER),
        samples=_disk_samples(samples, _DISK_RADIUS, rng),
        radius=_DISK_RADIUS,
        color=_DISK_COLOR,
        intensity=_DISK_INTENSITY,
        exposure=0.0,
        normalize=True,
        index=0,
    )
    lights = [disk]
    if rect_light:
        w, h = _RECT_SIZE
        # local X -> -Z, local Y -> +Y, local Z -> +X: emission (-Z local) points into the room (-X)
        lights.append(
            Light(
                name="Window",
                shape="rect",
                transform=_light_transform([(0, 0, -1), (0, 1, 0), (1, 0, 0)], _RECT_CENTER),
                samples=_rect_samples(samples, w, h, rng),
                width=w,
                height=h,
                color=_RECT_COLOR,
                intensity=_RECT_INTENSITY,
                exposure=0.0,
                normalize=True,
                index=1,
            )
        )
    return lights


def _light_area(light: Light) -> float:
    s = float(np.cbrt(abs(np.linalg.det(light.transform[:3, :3]))))
    if light.shape == "disk":
        return math.pi * (light.radius * s) ** 2
    return light.width * s * light.height * s


# ----------------------------------------------------------------------------------------------
# Shading (the contract's equations, float64)


def _shade(
    x: np.ndarray,
    N: np.ndarray,
    n: np.ndarray,
    rho: np.ndarray,
    r: np.ndarray,
    r0: np.ndarray,
    s: np.ndarray,
    vis: np.ndarray | None,
    y: np.ndarray,
    n_l: np.ndarray,
    le_sum: np.ndarray,
) -> np.ndarray:
    """Direct radiance of one light at m shading points.

    x, N, n: float64 [m, 3] camera-relative position, geometric/shading normal and perturbed normal;
    rho [m, 3], r, r0, s [m]: material; vis: bool [m, k] or None (all visible); y: float64 [k, 3]
    camera-relative sample positions; n_l [3]: emitting direction; le_sum [3] = (A / N_l) * L_e.
    Returns float64 [m, 3].
    """
    wo = -x / np.linalg.norm(x, axis=-1, keepdims=True)
    d = y[None, :, :] - x[:, None, :]
    dist2 = (d * d).sum(-1)
    wi = d / np.sqrt(dist2)[..., None]
    cos_i = (wi * n[:, None, :]).sum(-1)
    cos_g = (wi * N[:, None, :]).sum(-1)
    cos_l = -(wi @ n_l)
    valid = (cos_i > 0) & (cos_g > 0) & (cos_l > 0)
    if vis is not None:
        valid &= vis
    h = wi + wo[:, None, :]
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    hwi = (h * wi).sum(-1)
    nh = (h * n[:, None, :]).sum(-1)
    woh = (h * wo[:, None, :]).sum(-1)
    nwo = (n * wo).sum(-1)[:, None]
    r0c = r0[:, None]
    F = r0c + (1.0 - r0c) * (1.0 - np.maximum(0.0, hwi)) ** 5
    D = (s[:, None] + 2.0) / (2.0 * np.pi) * np.maximum(0.0, nh) ** s[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.minimum(np.minimum(1.0 / (4.0 * nwo), nh / (2.0 * woh)), nh * cos_i / (2.0 * woh * nwo))
        spec_cos = np.where((nwo > 0) & valid, F * D * g, 0.0)
    rc = r[:, None]
    diff_w = np.where(valid, cos_i * (rc * (1.0 - F) + (1.0 - rc)) / np.pi, 0.0)
    w = np.where(valid, cos_l / dist2, 0.0)
    spec = (rc * spec_cos * w).sum(-1)  # [m]
    diff = (diff_w * w).sum(-1)  # [m]
    return (spec[:, None] + diff[:, None] * rho) * le_sum


# ----------------------------------------------------------------------------------------------
# The generator


def make_room(
    width: int = 96,
    height: int = 128,
    ss_geometry: int = 1,
    ss_uv: int = 1,
    samples: int = 64,
    page_size: int = 32,
    rect_light: bool = False,
    curved: bool = False,
    seed: int = 0,
    position_precision: str = "float",
    with_beauty: bool = True,
) -> BundleData:
    """Build a complete, physically consistent bundle of the synthetic tiled room (module docstring).

    Args:
        width, height: image resolution W x H in pixels (>= 1).
        ss_geometry, ss_uv: supersampling factors sg, su per axis (>= 1; the smaller must divide the
            larger). The UV buffer is ray cast separately at its own rate.
        samples: light samples per light (>= 1): disk stratified in (r^2, phi), rect jittered grid.
        page_size: visibility page edge P in geometry subsamples (>= 1).
        rect_light: add the RectLight "Window" (light index 1) on the right wall.
        curved: replace the flat back wall by a concave cylinder section (still "BackWall", id 2).
        seed: seed of ``numpy.random.default_rng`` for the sample jitter (fully deterministic).
        position_precision: "float" or "half", recorded in ``precision['position']`` (P itself is
            always returned as float32; the writer converts).
        with_beauty: compute the synthetic beauty and base look (else both are None).

    Returns:
        BundleData with
          geometry: P (camera-relative), N, T float32 [H*sg, W*sg, 3], surface_id uint32 [H*sg, W*sg];
            channels are 0 where surface_id == 0 (ceiling, cabinet);
          uv: uv float32 [H*su, W*su, 2], surface_id uint32 [H*su, W*su];
          lights: CeilingLight (disk, index 0) [+ Window (rect, index 1)], samples float64 [N, 2];
          visibility: one LightVisibility per light, classified over covered (surface_id != 0)
            geometry subsamples;
          surfaces: Floor 1, BackWall 2, LeftWall 3, RightWall 4; walls bind maps/tiles.png;
          maps: {"maps/tiles.png": 16-bit PNG bytes};
          beauty: float32 [H, W, 3] or None; base_look: Look dict or None.

    The beauty is SYNTHETIC, not path traced: per shading subsample (rate max(sg, su)) it is the
    direct light of the contract's shading equations for the default materials (normal map sampled
    bilinearly with repeat wrap, paged visibility), plus a constant ambient 0.03 * baseColor on every
    hit including the ceiling and cabinet, which get their own unshadowed Lambert direct light;
    box-filtered to pixels. At covered shading subsamples, beauty - direct(base_look) is therefore
    exactly the ambient term, up to the G-buffers' storage precision; uncovered ones (ceiling,
    cabinet, and surface-id mismatches between the two buffers at split SS) keep their full shading.
    """
    for nm, v in (("width", width), ("height", height), ("ss_geometry", ss_geometry), ("ss_uv", ss_uv),
                  ("samples", samples), ("page_size", page_size)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{nm} must be an integer >= 1, got {v!r}")
    if position_precision not in ("float", "half"):
        raise ValueError(f"position_precision must be 'float' or 'half', got {position_precision!r}")
    sg, su = int(ss_geometry), int(ss_uv)
    S = max(sg, su)
    if S % min(sg, su):
        raise ValueError(f"the smaller of ss_geometry={sg} and ss_uv={su} must divide the larger")
    W, H, P = int(width), int(height), int(page_size)
    rng = np.random.default_rng(seed)

    cam = _camera(W, H)
    c = cam.position
    hg, wg = H * sg, W * sg
    hu, wu = H * su, W * su
    geo = _cast(c, _primary_rays(cam, W, H, sg), curved)
    uvh = geo if su == sg else _cast(c, _primary_rays(cam, W, H, su), curved)
    prim_g = geo["prim"].reshape(hg, wg)
    Pw = geo["P"].reshape(hg, wg, 3)
    Ng = geo["N"].reshape(hg, wg, 3)
    Tg = geo["T"].reshape(hg, wg, 3)
    uv_geo = geo["uv"].reshape(hg, wg, 2)
    prim_u = uvh["prim"].reshape(hu, wu)
    uv_u = uvh["uv"].reshape(hu, wu, 2)

    sid_g = np.where(prim_g <= 4, prim_g, 0).astype(np.uint32)
    sid_u = np.where(prim_u <= 4, prim_u, 0).astype(np.uint32)
    cov_g = sid_g != 0
    geometry = GeometryBuffer(
        P=np.where(cov_g[..., None], Pw - c, 0.0).astype(np.float32),
        N=np.where(cov_g[..., None], Ng, 0.0).astype(np.float32),
        T=np.where(cov_g[..., None], Tg, 0.0).astype(np.float32),
        surface_id=sid_g,
    )
    uvbuf = UVBuffer(uv=np.where((sid_u != 0)[..., None], uv_u, 0.0).astype(np.float32), surface_id=sid_u)

    lights = _make_lights(samples, rect_light, rng)
    ys = [(l.transform @ np.c_[l.samples, np.zeros(l.num_samples), np.ones(l.num_samples)].T).T[:, :3]
          for l in lights]
    pages = (-(-wg // P), -(-hg // P))
    builders = [PageBuilder(l.num_samples, pages, P) for l in lights]

    # materials per internal prim id (0..6)
    rho_t = np.zeros((7, 3))
    r_t = np.zeros(7)
    r0_t = np.zeros(7)
    s_t = np.zeros(7)
    for pid in (1, 2, 3, 4):
        mat = _FLOOR_MATERIAL if pid == 1 else _WALL_MATERIAL
        rho_t[pid] = mat.base_color
        r_t[pid], r0_t[pid], s_t[pid] = mat.reflectivity, mat.r0, mat.shininess
    rho_t[_PRIM_CEILING] = _CEILING_COLOR
    rho_t[_PRIM_CABINET] = _CABINET_COLOR
    mapped_t = np.array([False, False, True, True, True, False, False])

    tiles_enc = make_tile_normal_map()
    tiles = _decode_normal_map(tiles_enc)
    shade_img = np.zeros((H * S, W * S, 3)) if with_beauty else None
    emit = []
    for l in lights:
        n_l = -l.transform[:3, 2] / np.linalg.norm(l.transform[:3, 2])
        le = np.array(l.color) * l.intensity * 2.0**l.exposure
        if l.normalize:
            le = le / _light_area(l)
        emit.append((n_l, le * _light_area(l) / l.num_samples))

    jg = np.arange(W * S) * sg // S
    ju = np.arange(W * S) * su // S
    for py in range(pages[1]):
        r0_, r1_ = py * P, min(hg, (py + 1) * P)
        band_cov = cov_g[r0_:r1_]
        idx = np.nonzero(band_cov.ravel())[0]
        o = (Pw[r0_:r1_].reshape(-1, 3)[idx] + SHADOW_RAY_OFFSET * Ng[r0_:r1_].reshape(-1, 3)[idx])
        band_bits = []
        for li, l in enumerate(lights):
            k = l.num_samples
            bits = np.zeros(((r1_ - r0_) * wg, k), dtype=bool)
            if idx.size:
                vis = np.empty((idx.size, k), dtype=bool)
                kc = max(1, min(k, _RAYS_PER_CHUNK))
                nc = max(1, _RAYS_PER_CHUNK // kc)
                for a in range(0, idx.size, nc):
                    oo = o[a:a + nc, None, :]
                    for b in range(0, k, kc):
                        vis[a:a + nc, b:b + kc] = ~_segment_occluded(oo, ys[li][None, b:b + kc] - oo, curved)
                bits[idx] = vis
            bits = bits.reshape(r1_ - r0_, wg, k)
            for px in range(pages[0]):
                cs = slice(px * P, (px + 1) * P)
                builders[li].add_page(px, py, bits[:, cs], band_cov[:, cs])
            band_bits.append(bits)

        if shade_img is None:
            continue
        # shading subsamples of this band (S is a multiple of sg, so pages map to whole rows)
        si = np.arange(r0_ * S // sg, r1_ * S // sg)
        gi = si * sg // S
        ui = si * su // S
        GI, GJ = np.meshgrid(gi, jg, indexing="ij")
        UI, UJ = np.meshgrid(ui, ju, indexing="ij")
        GI, GJ, UI, UJ = GI.ravel(), GJ.ravel(), UI.ravel(), UJ.ravel()
        prim = prim_g[GI, GJ].astype(np.int64)
        x = Pw[GI, GJ] - c
        N = Ng[GI, GJ]
        T = Tg[GI, GJ]
        covered = (prim <= 4) & (prim >= 1) & (prim_u[UI, UJ] == prim)
        uv = np.where(covered[:, None], uv_u[UI, UJ], uv_geo[GI, GJ])
        # perturbed normal: n = normalize(m.x T' + m.y B + m.z N), T' = normalize(T - (N.T) N)
        nrm = N.copy()
        mp = mapped_t[prim]
        if mp.any():
            Nm, Tm = N[mp], T[mp]
            Tp = Tm - (Nm * Tm).sum(-1, keepdims=True) * Nm
            Tp /= np.linalg.norm(Tp, axis=-1, keepdims=True)
            Bm = np.cross(Nm, Tp)
            m = _sample_bilinear_repeat(tiles, uv[mp])
            nn = m[:, :1] * Tp + m[:, 1:2] * Bm + m[:, 2:] * Nm
            nrm[mp] = nn / np.linalg.norm(nn, axis=-1, keepdims=True)
        hit = prim != 0
        rows = np.zeros((si.size * W * S, 3))
        rows[hit] = _AMBIENT * rho_t[prim[hit]]
        resh = (prim >= 1) & (prim <= 4)
        for li, l in enumerate(lights):
            k = l.num_samples
            yrel = ys[li] - c
            n_l, le_sum = emit[li]
            bb = band_bits[li]
            mc = max(1, _RAYS_PER_CHUNK // k)
            sel = np.nonzero(hit)[0]
            for a in range(0, sel.size, mc):
                e = sel[a:a + mc]
                pe = prim[e]
                vis = np.where(resh[e][:, None], bb[GI[e] - r0_, GJ[e]], True)
                rows[e] += _shade(x[e], N[e], nrm[e], rho_t[pe], r_t[pe], r0_t[pe], s_t[pe], vis,
                                  yrel, n_l, le_sum)
        shade_img[si[0]:si[-1] + 1] = rows.reshape(si.size, W * S, 3)

    visibility: list[LightVisibility] = [b.finish() for b in builders]

    surfaces = []
    for sid, name in SURFACE_NAMES.items():
        mat = _FLOOR_MATERIAL if sid == 1 else _WALL_MATERIAL
        surfaces.append(
            Surface(
                name=name,
                surface_id=sid,
                material=Material(tuple(mat.base_color), mat.reflectivity, mat.r0, mat.shininess),
                normal_map=None if sid == 1 else TILE_MAP_PATH,
            )
        )

    beauty = None
    base_look = None
    if shade_img is not None:
        beauty = shade_img.reshape(H, S, W, S, 3).mean(axis=(1, 3)).astype(np.float32)
        base_look = {
            "relightLook": "1.0",
            "surfaces": {
                s_.name: {
                    "baseColor": [float(v) for v in s_.material.base_color],
                    "reflectivity": float(s_.material.reflectivity),
                    "r0": float(s_.material.r0),
                    "shininess": float(s_.material.shininess),
                    # the base look is embedded in bundle.usda: its paths are bundle-root-relative
                    "normalMap": None if s_.normal_map is None else BASE_LOOK_MAP_PREFIX + s_.normal_map,
                    "heightMap": None,
                }
                for s_ in surfaces
            },
            "lights": {l.name: {"colorMultiplier": [1.0, 1.0, 1.0], "intensityMultiplier": 1.0} for l in lights},
        }

    return BundleData(
        camera=cam,
        lights=lights,
        surfaces=surfaces,
        resolution=(W, H),
        ss_geometry=sg,
        ss_uv=su,
        page_size=P,
        geometry=geometry,
        uv=uvbuf,
        visibility=visibility,
        precision={"position": position_precision, "normal": "half", "tangent": "half", "uv": "float"},
        beauty=beauty,
        base_look=base_look,
        maps={TILE_MAP_PATH: _png16_bytes(tiles_enc)},
        meters_per_unit=1.0,
        up_axis="Y",
    )


def make_indirect(data: BundleData, terms: list[dict[int, int]], storage: str = "half", seed: int = 3) -> IndirectIrradiance:
    """Smooth positive E_{sigma,t} for every declared surface (spec/indirect.md: tests and conformance
    cases need well-defined inputs, not a light transport solution), 0 on pixels sigma does not cover (no
    geometry subsample with its id, RB-IND-006), falling by 0.4 per order like a path series, a
    different pattern and tint per (surface, term) so that a swapped weight shows."""
    W, H = data.resolution
    sg = data.ss_geometry
    gid = np.asarray(data.geometry.surface_id).reshape(H, sg, W, sg)
    yy, xx = np.mgrid[0:H, 0:W]
    rng = np.random.default_rng(seed)
    E = {}
    for s in data.surfaces:
        covers = (gid == s.surface_id).any(axis=(1, 3))
        arr = np.zeros((len(terms), H, W, 3), np.float32)
        for t, term in enumerate(terms):
            amp = rng.uniform(0.2, 1.0, 3)
            fx, fy, ph = rng.uniform(0.5, 3.0), rng.uniform(0.5, 3.0), rng.uniform(0.0, 2 * math.pi)
            wave = 1.0 + 0.5 * np.sin(2 * math.pi * fx * xx / W + ph) * np.cos(2 * math.pi * fy * yy / H)
            arr[t] = np.where(covers[..., None], amp * wave[..., None] * 0.4 ** sum(term.values()), 0.0)
        E[s.surface_id] = arr
    return IndirectIrradiance([dict(t) for t in terms], E, storage)
