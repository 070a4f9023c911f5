"""Constants of the Relight Bundle 1.2 format: names, versions, features and tolerances."""

from __future__ import annotations

__all__ = [
    "SPEC_VERSION", "SUPPORTED_MAJOR", "MANIFEST_NAME", "FEATURES", "GEOMETRY_FILE", "UV_FILE",
    "PAGE_TABLE_FILE", "BEAUTY_FILE", "INDIRECT_FILE", "indirect_channel", "MAX_INDIRECT_EXPONENT", "pool_file", "GEOMETRY_CHANNELS",
    "UV_CHANNELS", "WORD_CHANNEL", "class_channel", "page_channel", "UNIT_TOLERANCE",
    "PARALLEL_LIMIT", "SAMPLE_SHAPE_TOLERANCE", "HALF_POSITION_RATIO", "HALF_EPSILON",
    "MAX_SS", "MAX_PAGE_SIZE", "DEFAULT_MEMORY_LIMIT",
]

SPEC_VERSION = "1.2.0"
SUPPORTED_MAJOR = 1
SUPPORTED_MINOR = 2
MANIFEST_NAME = "bundle.usda"

#: Every feature a 1.0 reader knows (spec/bundle.md, features).
FEATURES = frozenset({
    "light:disk", "light:rect", "visibility:paged", "composite:delta", "precision:half",
    "gbuffer:splitSS", "maps:normal", "maps:height", "composite:indirect", "material:energyCompensation",
})

GEOMETRY_FILE = "gbuffer/geometry.exr"
UV_FILE = "gbuffer/uv.exr"
PAGE_TABLE_FILE = "visibility/page_table.exr"
BEAUTY_FILE = "beauty/beauty.exr"
#: composite:indirect (spec/indirect.md): the indirect irradiance terms at pixel resolution.
INDIRECT_FILE = "indirect/indirect.exr"


def indirect_channel(surface_id: int, term: int, component: str) -> str:
    """Channel name of E_{surface_id, term}, component "R", "G" or "B" (spec/indirect.md §2)."""
    return f"E.{surface_id}.{term}.{component}"


#: Largest exponent of a surface in an indirect term (spec/indirect.md §2): a term of exponent e
#: holds paths with e diffuse bounces on that surface; bakes store orders of a few bounces (the
#: series falls with the albedo per bounce), so 255 is far beyond use and keeps exponents in 8 bits.
MAX_INDIRECT_EXPONENT = 255


def pool_file(light_index: int) -> str:
    return f"visibility/light_{light_index:03d}.exr"


GEOMETRY_CHANNELS = {
    "position": ("P.X", "P.Y", "P.Z"),
    "normal": ("N.X", "N.Y", "N.Z"),
    "tangent": ("T.X", "T.Y", "T.Z"),
}
UV_CHANNELS = ("UV.U", "UV.V")
ID_CHANNEL = "surface_id"


def WORD_CHANNEL(k: int) -> str:  # noqa: N802 - reads like the channel name it builds
    return f"w{k:03d}"


def class_channel(light_index: int) -> str:
    return f"L{light_index:03d}.class"


def page_channel(light_index: int) -> str:
    return f"L{light_index:03d}.page"


#: | |N| - 1 | bound for stored normals and tangents. Half rounding of a unit vector changes its
#: length by at most ~3 * 2^-11 (5e-4 relative per component); 1e-2 leaves a 20x margin while still
#: catching vectors that were never normalised.
UNIT_TOLERANCE = 1e-2
#: |N.T| above this means the tangent is (nearly) parallel to the normal: the Gram-Schmidt step
#: would divide by sqrt(1 - 0.999^2) ~ 0.045, amplifying half-precision noise ~22x; worse is refused.
PARALLEL_LIMIT = 0.999
#: Samples may sit on the light's rim; float32 round trips of local coordinates move them by
#: ~1e-7 relative, so 1e-5 relative to the light size is generous and still catches real errors.
SAMPLE_SHAPE_TOLERANCE = 1e-5
#: Half stores 11 significant bits: relative rounding error 2^-11.
HALF_EPSILON = 2.0 ** -11
#: Half positions are acceptable while rounding error / distance to the light stays below this:
#: an angular error of 1e-3 rad shifts a shininess-1000 highlight lobe (width ~ 1/sqrt(s) ~ 0.03)
#: by ~3% of its width.
HALF_POSITION_RATIO = 1e-3
MAX_SS = 16
MAX_PAGE_SIZE = 1024
#: Default budget for what a reader may allocate when opening a bundle (bytes): 16 GiB, below this
#: project's 24 GiB machines. Override with open_bundle(..., memory_limit=...).
DEFAULT_MEMORY_LIMIT = 16 * 2**30
