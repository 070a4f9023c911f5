"""Plain data types of a Relight Bundle: what the manifest says, independent of files.

All arrays are numpy. Shapes use H, W for the image in pixels, sg/su for the supersampling factors,
L for lights and N_l for the samples of light l.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

__all__ = [
    "Camera",
    "Light",
    "Material",
    "Surface",
    "Manifest",
    "GeometryBuffer",
    "UVBuffer",
    "LightVisibility",
    "IndirectIrradiance",
    "BundleData",
    "PAGE_OCCLUDED",
    "PAGE_LIT",
    "PAGE_MIXED",
    "NO_PAGE",
]

PAGE_OCCLUDED = 0
PAGE_LIT = 1
PAGE_MIXED = 2
NO_PAGE = 0xFFFFFFFF

Precision = Literal["float", "half"]


@dataclass
class Camera:
    """A perspective camera. ``transform`` is camera-to-world, 4x4 float64, column-vector convention
    (``world = transform @ [x, y, z, 1]``); the camera looks along its local -Z with +Y up (USD)."""

    transform: np.ndarray
    focal_length: float = 50.0
    horizontal_aperture: float = 36.0
    vertical_aperture: float = 24.0
    clipping_range: tuple[float, float] = (0.01, 10000.0)

    @property
    def position(self) -> np.ndarray:
        """Camera world position, float64 [3]."""
        return np.asarray(self.transform, dtype=np.float64)[:3, 3].copy()


@dataclass
class Light:
    """A UsdLux DiskLight (``shape='disk'``, size ``radius``) or RectLight (``shape='rect'``, ``width``,
    ``height``). ``transform`` is local-to-world 4x4 float64 (column-vector convention); the light emits
    from its local XY plane towards local -Z. ``samples`` are float64 [N, 2] local XY positions."""

    name: str
    shape: Literal["disk", "rect"]
    transform: np.ndarray
    samples: np.ndarray
    radius: float = 0.5
    width: float = 1.0
    height: float = 1.0
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    exposure: float = 0.0
    normalize: bool = False
    index: int = 0

    @property
    def num_samples(self) -> int:
        return int(self.samples.shape[0])

    @property
    def num_words(self) -> int:
        """Visibility words per subsample: ceil(N / 32)."""
        return (self.num_samples + 31) // 32


@dataclass
class Material:
    """The spec's material: Lambert + Torrance-Sparrow dielectric blended by reflectivity r.
    ``energy_compensation``: the diffuse weight 1 - E_spec(n.w_o) of spec/shading.md §10.2 instead
    of 1 - F (spec 1.2; False is the 1.0 model)."""

    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    reflectivity: float = 0.5
    r0: float = 0.04
    shininess: float = 200.0
    energy_compensation: bool = False


@dataclass
class Surface:
    """A re-shadable surface: its id in the G-buffers, its default material and map binding.
    ``normal_map`` / ``height_map`` are bundle-relative paths (or None)."""

    name: str
    surface_id: int
    material: Material = field(default_factory=Material)
    normal_map: str | None = None
    height_map: str | None = None
    height_scale: float = 1.0


@dataclass
class Manifest:
    """Everything bundle.usda says."""

    spec_version: str
    features: list[str]
    resolution: tuple[int, int]  # (W, H)
    ss_geometry: int
    ss_uv: int
    page_size: int
    precision: dict[str, str]
    files: dict[str, str]
    camera: Camera
    lights: list[Light]
    surfaces: list[Surface]
    meters_per_unit: float = 1.0
    up_axis: str = "Y"
    light_pool_files: dict[int, str] = field(default_factory=dict)
    mixed_pages: dict[int, int] = field(default_factory=dict)
    #: customLayerData relight.baseLookMaps (spec 1.1, bundle.md §4.2): each map path string of the
    #: base look -> the bundle-relative file it names. None when the field is absent (a 1.0 bundle):
    #: then the strings are the file paths themselves.
    base_look_maps: dict[str, str] | None = None
    #: customLayerData relight.indirectTerms (spec 1.2, spec/indirect.md): term t = {surface id:
    #: exponent >= 1}, {} the constant term. None when the bundle has no indirect terms.
    indirect_terms: list[dict[int, int]] | None = None
    extra: dict[str, object] = field(default_factory=dict)

    @property
    def width(self) -> int:
        return self.resolution[0]

    @property
    def height(self) -> int:
        return self.resolution[1]

    @property
    def pages(self) -> tuple[int, int]:
        """(pages_x, pages_y) of the visibility page grid."""
        p = self.page_size
        return (-(-self.width * self.ss_geometry // p), -(-self.height * self.ss_geometry // p))

    def surface_by_name(self, name: str) -> Surface | None:
        return next((s for s in self.surfaces if s.name == name), None)

    def light_by_name(self, name: str) -> Light | None:
        return next((l for l in self.lights if l.name == name), None)

    def base_look_file(self, key: str) -> str | None:
        """The bundle-relative file a base-look map path string names (bundle.md §4.2): its
        ``baseLookMaps`` entry, or the string itself when the bundle has no ``baseLookMaps``.
        None when ``baseLookMaps`` exists but lacks the key (RB-PKG-007)."""
        if self.base_look_maps is None:
            return key
        return self.base_look_maps.get(key)


@dataclass
class GeometryBuffer:
    """Geometry G-buffer at (H*sg, W*sg). ``P``: float32 [Hs, Ws, 3], camera-relative position
    (world minus camera position, world axes); ``N``, ``T``: float32 [Hs, Ws, 3] unit shading normal
    and tangent (dP/du direction); ``surface_id``: uint32 [Hs, Ws], 0 = no re-shadable surface."""

    P: np.ndarray
    N: np.ndarray
    T: np.ndarray
    surface_id: np.ndarray


@dataclass
class UVBuffer:
    """UV G-buffer at (H*su, W*su). ``uv``: float32 [Hs, Ws, 2]; ``surface_id``: uint32 [Hs, Ws]."""

    uv: np.ndarray
    surface_id: np.ndarray


@dataclass
class LightVisibility:
    """The sparse visibility of one light. ``page_class``: uint8 [pages_y, pages_x] (0 occluded,
    1 lit, 2 mixed); ``page_index``: uint32 [pages_y, pages_x] (pool page or NO_PAGE);
    ``pool``: uint32 [n_mixed, P, P, words], bit k%32 of word k//32 is sample k (1 = visible)."""

    page_class: np.ndarray
    page_index: np.ndarray
    pool: np.ndarray


@dataclass
class IndirectIrradiance:
    """The indirect irradiance terms of ``composite:indirect`` (spec/indirect.md). ``terms``: term t =
    {surface id: exponent >= 1}, {} the constant term; ``E``: surface id -> float32 [T, H, W, 3]
    (T = len(terms)), ``E[sid][t]`` the irradiance E_{sid,t} at pixel resolution, 0 where the surface
    does not cover the pixel, one entry for every declared surface. ``storage``: the channel type a
    writer stores (``"half"`` or ``"float"``); a reader reports the stored type."""

    terms: list[dict[int, int]]
    E: dict[int, np.ndarray]
    storage: Precision = "half"


@dataclass
class BundleData:
    """Everything a writer needs to write a bundle. ``beauty``: float32 [H, W, 3] or None;
    ``base_look``: a look dict (spec/look.schema.json) or None; ``maps``: bundle-relative path ->
    file bytes of maps to include; ``visibility``: one per light, in light index order;
    ``indirect``: the indirect irradiance terms (written with ``composite:indirect``) or None."""

    camera: Camera
    lights: list[Light]
    surfaces: list[Surface]
    resolution: tuple[int, int]
    ss_geometry: int
    ss_uv: int
    page_size: int
    geometry: GeometryBuffer
    uv: UVBuffer
    visibility: list[LightVisibility]
    precision: dict[str, str] = field(
        default_factory=lambda: {"position": "float", "normal": "half", "tangent": "half", "uv": "float"}
    )
    beauty: np.ndarray | None = None
    base_look: dict | None = None
    maps: dict[str, bytes] = field(default_factory=dict)
    meters_per_unit: float = 1.0
    up_axis: str = "Y"
    indirect: IndirectIrradiance | None = None
