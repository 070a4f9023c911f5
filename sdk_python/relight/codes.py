"""The one registry of issue codes (rule ids) of the Relight Bundle spec.

Every problem the reader, the validator or a runtime reports carries one of these codes.
``spec/rules.md`` is generated from this table (``python -m relight.codes > spec/rules.md``) and a
test checks that the committed file matches, so the spec and the code never drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

__all__ = ["Severity", "Rule", "RULES", "rule", "render_rules_markdown"]


class Severity(str, Enum):
    """How bad a finding is. ``error`` breaks a MUST rule; ``warning`` a SHOULD; ``info`` is a note."""

    ERROR = "error"
    WARNING = "warning"
    INFO = "info"


@dataclass(frozen=True)
class Rule:
    """One numbered rule: its id, severity, the normative sentence and a message template."""

    code: str
    severity: Severity
    section: str
    statement: str
    template: str

    def format(self, **fields: object) -> str:
        """Fill the message template; unknown placeholders are left visible rather than raising."""
        try:
            return self.template.format(**fields)
        except (KeyError, IndexError, ValueError):
            return self.template + " " + repr(fields)


E, W, I = Severity.ERROR, Severity.WARNING, Severity.INFO

_TABLE: list[tuple[str, Severity, str, str, str]] = [
    # --- versioning -------------------------------------------------------------------------
    ("RB-VER-001", E, "versioning",
     "The manifest MUST carry customLayerData relight.specVersion as 'MAJOR.MINOR.PATCH'.",
     "specVersion is missing or malformed: {found!r}; expected e.g. '1.0.0'"),
    ("RB-VER-002", E, "versioning",
     "A reader MUST reject a bundle whose major version differs from the one it implements (newer, or older than 1).",
     "bundle needs spec {found}, this reader implements {supported}: upgrade relight"),
    ("RB-VER-003", I, "versioning",
     "A reader MUST accept a newer minor version of its major version and ignore what it does not know.",
     "bundle is spec {found}, newer than this reader's {supported}; unknown optional fields are ignored"),
    ("RB-VER-004", I, "versioning",
     "Unknown optional fields in customLayerData relight MUST be ignored by readers.",
     "unknown optional field {field!r} ignored"),
    # --- package and files ------------------------------------------------------------------
    ("RB-PKG-001", E, "package",
     "A bundle MUST have a bundle.usda at its root (in a .usdz: a bundle.usda member) that USD can open.",
     "no readable manifest: {detail}"),
    ("RB-PKG-002", E, "package",
     "Every file the manifest references MUST exist in the bundle.",
     "referenced file {path!r} does not exist"),
    ("RB-PKG-003", E, "package",
     "Asset paths MUST be relative and stay inside the bundle: no absolute paths, no '..', no URL schemes (security).",
     "asset path {path!r} leaves the bundle; use a relative path inside it"),
    ("RB-PKG-004", W, "package",
     "A bundle SHOULD contain no file the manifest does not reference.",
     "file {path!r} is not referenced by the manifest"),
    ("RB-PKG-005", E, "package",
     "Every referenced data file MUST be a readable file of its declared kind (OpenEXR or JSON).",
     "cannot read {path!r}: {detail}"),
    ("RB-PKG-006", E, "package",
     "A .usdz bundle MUST have bundle.usda as its first member and store every member uncompressed with its data 64-byte aligned.",
     "usdz member {path!r}: {detail}"),
    ("RB-PKG-007", E, "package",
     "When the manifest has relight.baseLookMaps, its keys MUST be exactly the map paths of the base look.",
     "baseLookMaps: {detail}"),
    ("RB-PKG-008", W, "package",
     "A bundle of spec 1.1 or later whose base look binds maps SHOULD carry relight.baseLookMaps, so that USD packaging tools see and relocate those maps.",
     "the base look binds {count} map path(s) but the manifest has no baseLookMaps; USD packaging tools cannot relocate them (rewrite the bundle with a 1.1 writer)"),
    # --- manifest ---------------------------------------------------------------------------
    ("RB-MAN-001", E, "manifest",
     "The stage MUST name defaultPrim 'Bundle' and that prim MUST exist.",
     "defaultPrim is {found!r}; it must be 'Bundle' and exist"),
    ("RB-MAN-002", E, "manifest",
     "The stage MUST author metersPerUnit > 0 and upAxis 'Y' or 'Z'.",
     "stage metadata {field} is {found!r}"),
    ("RB-MAN-003", E, "manifest",
     "Every required manifest field MUST be present with its declared type and a valid value.",
     "{field}: {detail}"),
    # --- camera -----------------------------------------------------------------------------
    ("RB-CAM-001", E, "camera",
     "The manifest MUST hold exactly one UsdGeom.Camera at /Bundle/Camera.",
     "no camera at /Bundle/Camera"),
    ("RB-CAM-002", E, "camera",
     "The camera MUST be perspective, with focalLength, horizontalAperture and verticalAperture each finite and > 0, "
     "and an invertible transform (finite, nonsingular upper 3x3 block).",
     "camera {field} is {found!r}"),
    ("RB-CAM-003", E, "camera",
     "resolution MUST be two integers >= 1.",
     "resolution is {found!r}"),
    # --- lights -----------------------------------------------------------------------------
    ("RB-LIT-001", E, "lights",
     "The manifest MUST hold at least one light under /Bundle/Lights.",
     "no light under /Bundle/Lights"),
    ("RB-LIT-002", E, "lights",
     "Light sizes (DiskLight radius, RectLight width and height) MUST be finite and > 0.",
     "light size {field} is {found!r}; it must be > 0"),
    ("RB-LIT-003", E, "lights",
     "Light color components and intensity MUST be finite and >= 0; exposure MUST be finite.",
     "light {field} is {found!r}"),
    ("RB-LIT-004", E, "lights",
     "Lights MUST be UsdLux DiskLight or RectLight without color temperature, texture or shaping.",
     "unsupported light: {detail}"),
    ("RB-LIT-005", E, "lights",
     "A light's transform MUST be finite and a rotation times a uniform scale (> 0) plus a translation.",
     "light transform is not a similarity: {detail}"),
    ("RB-LIT-006", E, "lights",
     "relight:lightIndex MUST be unique and the indices MUST be 0..L-1.",
     "light indices {found!r} are not 0..{last}"),
    ("RB-LIT-007", E, "lights",
     "A light's inputs:exposure MUST lie in [-64, 64] and each component of its sample radiance (A_l / N_l) L_e,l MUST be at most 2^60.",
     "light {field} is {found!r}; {detail}"),
    ("RB-SMP-001", E, "lights",
     "Every light MUST have relight:samples with at least 1 sample.",
     "light has {found} samples"),
    ("RB-SMP-002", E, "lights",
     "Every sample MUST lie inside its light's shape (within 1e-5 relative to the light size).",
     "sample {index} at {found} lies outside the light's shape"),
    ("RB-SMP-003", E, "lights",
     "Sample coordinates MUST be finite.",
     "sample {index} is not finite: {found}"),
    # --- surfaces ---------------------------------------------------------------------------
    ("RB-SRF-001", E, "surfaces",
     "At least one surface MUST be declared; every child of /Bundle/Surfaces MUST be a Scope; surfaceId values MUST "
     "be unique integers >= 1.",
     "surface ids {detail}"),
    ("RB-SRF-002", E, "surfaces",
     "Every nonzero surface_id in a G-buffer MUST be declared in the manifest.",
     "surface id {found} at subsample {pixel} is not declared ({count} subsamples carry it)"),
    ("RB-SRF-003", W, "surfaces",
     "A declared surface SHOULD cover at least one subsample.",
     "surface id {found} covers no subsample"),
    ("RB-SRF-004", E, "surfaces",
     "A surface's default material MUST be in range: baseColor in [0, 2^32], reflectivity and r0 in [0,1], shininess in [0, 1e6].",
     "default material {field} is {found!r}"),
    # --- G-buffers --------------------------------------------------------------------------
    ("RB-GB-001", E, "gbuffers",
     "Each G-buffer MUST have its required channels with the required pixel types.",
     "channel {channel!r}: {detail}"),
    ("RB-GB-002", E, "gbuffers",
     "A G-buffer MUST be exactly resolution times its supersampling factor in each axis.",
     "size is {found}, expected {expected}"),
    ("RB-GB-003", E, "gbuffers",
     "ssGeometry and ssUV MUST be integers in 1..16 and the smaller MUST divide the larger.",
     "supersampling factors {found} are invalid"),
    ("RB-GB-004", E, "gbuffers",
     "Float channels MUST hold no NaN or Inf.",
     "{count} non-finite values in {channel!r}, first at subsample {pixel}"),
    ("RB-GB-005", E, "gbuffers",
     "Normals of covered subsamples MUST be unit length within 1e-2.",
     "{count} normals are not unit, worst length {found} at subsample {pixel}"),
    ("RB-GB-006", E, "gbuffers",
     "Tangents of covered subsamples MUST be unit length within 1e-2.",
     "{count} tangents are not unit, worst length {found} at subsample {pixel}"),
    ("RB-GB-007", E, "gbuffers",
     "A tangent MUST NOT be parallel to its normal: |N.T| <= 0.999 on covered subsamples.",
     "{count} tangents are (nearly) parallel to the normal, |N.T| = {found} at subsample {pixel}"),
    ("RB-GB-008", E, "gbuffers",
     "A channel's stored pixel type MUST match the precision the manifest declares for it.",
     "channel {channel!r} is {found}, manifest declares {expected}"),
    ("RB-GB-009", W, "gbuffers",
     "Positions SHOULD be float unless half rounding (|P| * 2^-11) stays below 1e-3 of the distance to the nearest light sample.",
     "half-precision positions too coarse: error/distance up to {found} at subsample {pixel}; store positions as float"),
    ("RB-GB-010", E, "gbuffers",
     "UV channels MUST be stored as 32-bit float.",
     "UV precision {found!r} is not allowed; use float"),
    # --- visibility -------------------------------------------------------------------------
    ("RB-VIS-001", E, "visibility",
     "The page table MUST be ceil(W*sg/P) x ceil(H*sg/P) with UINT channels Lnnn.class and Lnnn.page for every light.",
     "page table: {detail}"),
    ("RB-VIS-002", E, "visibility",
     "Page classes MUST be 0 (occluded), 1 (lit) or 2 (mixed).",
     "{count} pages of light {light} have invalid class values, e.g. {found} at page {pixel}"),
    ("RB-VIS-003", E, "visibility",
     "A mixed page MUST point at an existing pool page; non-mixed pages MUST hold 0xFFFFFFFF.",
     "page {pixel} of light {light}: {detail}"),
    ("RB-VIS-004", E, "visibility",
     "A light's pool MUST have exactly ceil(N/32) UINT word channels w000.. for its N samples.",
     "light {light}: pool has {found} word channels, {expected} needed for {samples} samples"),
    ("RB-VIS-005", E, "visibility",
     "A pool MUST be P wide and P * mixedPages high, and exist exactly when mixedPages > 0.",
     "light {light} pool: {detail}"),
    ("RB-VIS-006", W, "visibility",
     "Every pool page SHOULD be referenced by exactly one page table entry.",
     "light {light}: pool pages {detail}"),
    ("RB-VIS-007", W, "visibility",
     "A page SHOULD be classified mixed only when its covered bits are neither all 0 nor all 1.",
     "light {light}: {count} mixed pages are in fact uniform (e.g. page {pixel}); store them as lit/occluded"),
    ("RB-VIS-008", E, "visibility",
     "pageSize MUST be an integer in 1..1024.",
     "pageSize is {found!r}"),
    ("RB-VIS-009", W, "visibility",
     "Padding bits (sample index >= N) SHOULD be 0; readers MUST ignore them.",
     "light {light}: {count} subsamples have nonzero padding bits"),
    # --- beauty, base look ------------------------------------------------------------------
    ("RB-BTY-001", E, "beauty",
     "The beauty image MUST be resolution-sized with finite R, G, B channels.",
     "beauty: {detail}"),
    ("RB-BTY-002", E, "beauty",
     "A bundle declaring composite:delta MUST reference both a beauty image and a base look.",
     "composite:delta declared but {detail}"),
    ("RB-BTY-003", E, "beauty",
     "A runtime asked for delta mode MUST refuse a bundle that does not declare composite:delta.",
     "delta mode needs a bundle that declares composite:delta ({detail}); render in direct mode"),
    # --- indirect irradiance terms (spec/indirect.md, since 1.2) -----------------------------
    ("RB-IND-001", E, "indirect",
     "A bundle declaring composite:indirect MUST also declare composite:delta and have both files.indirect and "
     "relight.indirectTerms.",
     "composite:indirect declared but {detail}"),
    ("RB-IND-002", E, "indirect",
     "relight.indirectTerms MUST be a string holding a JSON array of distinct objects, each mapping declared "
     "surface ids (decimal strings) to integer exponents in 1..255 (the empty object is the constant term).",
     "indirectTerms: {detail}"),
    ("RB-IND-003", E, "indirect",
     "The indirect file MUST be resolution-sized (W x H).",
     "indirect file is {found}, expected {expected}"),
    ("RB-IND-004", E, "indirect",
     "The indirect file MUST have exactly the channels E.<sid>.<t>.R, .G, .B, HALF or FLOAT, for every declared "
     "surface id sid and every term index t, and no other channel named E.*.",
     "indirect channels: {detail}"),
    ("RB-IND-005", E, "indirect",
     "Every indirect irradiance value MUST be finite and >= 0.",
     "indirect channel {channel}: {count} value(s) negative or not finite, first at {pixel}"),
    ("RB-IND-006", W, "indirect",
     "E.<sid>.<t> SHOULD be 0 at every pixel that surface sid does not cover (no geometry subsample of the pixel has that id).",
     "surface {sid}: {count} pixel(s) it does not cover hold nonzero indirect irradiance, first at {pixel}"),
    # --- looks ------------------------------------------------------------------------------
    ("RB-LOOK-001", E, "looks",
     "A look MUST validate against spec/look.schema.json.",
     "look {pointer}: {detail}"),
    ("RB-LOOK-002", E, "looks",
     "A look MUST name only surfaces and lights the bundle declares.",
     "look names unknown {kind} {name!r}; known: {known}"),
    ("RB-LOOK-003", E, "looks",
     "Every map a look or default material names MUST exist and decode (PNG 8/16-bit, or OpenEXR with HALF or FLOAT "
     "channels).",
     "map {path!r}: {detail}"),
    ("RB-LOOK-004", E, "looks",
     "A surface MUST NOT bind both a normal map and a height map.",
     "surface {name!r} binds both normalMap and heightMap"),
    ("RB-LOOK-005", E, "looks",
     "A look's JSON text MUST NOT repeat a member name within an object, MUST NOT nest arrays and objects more than 64 deep, and MUST NOT be larger than 16 MiB.",
     "look {pointer}: {detail}"),
    # --- features ---------------------------------------------------------------------------
    ("RB-FEA-001", E, "features",
     "A reader MUST refuse a bundle that lists a feature it does not know.",
     "unknown feature {found!r}; this reader knows {known}"),
    ("RB-FEA-002", E, "features",
     "A runtime MUST refuse a bundle that needs a feature it does not implement.",
     "runtime {runtime!r} lacks feature(s) {found}"),
    ("RB-FEA-003", E, "features",
     "A bundle MUST declare every feature it uses.",
     "bundle uses feature {found!r} but does not declare it"),
    # --- shading ----------------------------------------------------------------------------
    ("RB-SHD-001", E, "shading",
     "A runtime MUST NOT return an image with a non-finite value: where a pixel's value is not finite or exceeds the largest float32, it refuses the render.",
     "the image is not finite in float32: {count} pixel(s), first at {pixel}; {detail}"),
    # --- resources --------------------------------------------------------------------------
    ("RB-MEM-001", E, "resources",
     "A reader MUST refuse, before allocating, a bundle whose declared sizes exceed its memory limit.",
     "loading {what} needs {need} bytes, over the limit of {limit} bytes"),
]

RULES: dict[str, Rule] = {c: Rule(c, s, sec, st, t) for c, s, sec, st, t in _TABLE}


def rule(code: str) -> Rule:
    """The rule with this id; raises KeyError for an unregistered code (a programming error)."""
    return RULES[code]


def render_rules_markdown() -> str:
    """The spec's rule list, generated from this registry."""
    out = [
        "# Relight Bundle 1.1 — rule and issue-code registry",
        "",
        "Generated from `sdk_python/relight/codes.py` by `python -m relight.codes`; do not edit by hand",
        "(a test fails when this file and the registry differ).",
        "",
    ]
    section = None
    for r in RULES.values():
        if r.section != section:
            section = r.section
            out += ["", f"## {section}", "", "| id | severity | rule | message |", "|---|---|---|---|"]
        msg = r.template.replace("|", "\\|")
        out.append(f"| `{r.code}` | {r.severity.value} | {r.statement.replace('|', chr(92) + '|')} | {msg} |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(render_rules_markdown(), end="")
