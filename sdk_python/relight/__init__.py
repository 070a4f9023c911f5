"""relight: the Relight Bundle format and SDK (bundle I/O, validator; renderers build on it)."""

from .codes import RULES, Severity
from .errors import Finding, Location, RelightError, Report
from .features import require_features
from .format import FEATURES, SPEC_VERSION
from .info import bundle_info
from .look import ResolvedLook, load_look
from .model import (
    BundleData, Camera, GeometryBuffer, Light, LightVisibility, Manifest, Material, Surface, UVBuffer,
)
from .package import pack
from .reader import Bundle, open_bundle
from .validate import validate
from .visibility import PageBuilder, pack_bits, unpack_bits
from .writer import write_bundle

__version__ = "0.1.0"

__all__ = [
    "SPEC_VERSION", "FEATURES", "require_features", "RULES", "Severity", "Finding", "Location", "RelightError", "Report",
    "Bundle", "open_bundle", "validate", "write_bundle", "pack", "bundle_info", "load_look",
    "ResolvedLook", "BundleData", "Camera", "Light", "Surface", "Material", "Manifest",
    "GeometryBuffer", "UVBuffer", "LightVisibility", "PageBuilder", "pack_bits", "unpack_bits",
]
