"""Read a Relight Bundle: ``open_bundle(path)`` for a directory or a .usdz.

Parsing is separate from validation: the loaders here check what they need to return well-formed
arrays (channels, pixel types, sizes) and raise :class:`RelightError` otherwise; the validator
(:mod:`relight.validate`) calls the same loaders in collecting mode and adds the deeper checks.
Parts are loaded lazily, on first use, and cached.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .codes import Severity
from .errors import Finding, Location, RelightError, finding
from .exrio import ExrFormatError, ExrHeader, parse_header, read_channels
from .format import (
    DEFAULT_MEMORY_LIMIT, GEOMETRY_CHANNELS, ID_CHANNEL, UV_CHANNELS, WORD_CHANNEL, class_channel,
    indirect_channel, page_channel,
)
from .manifest import parse_manifest
from .model import NO_PAGE, PAGE_MIXED, GeometryBuffer, IndirectIrradiance, LightVisibility, Manifest, UVBuffer
from .source import Source, UsdzSource, open_source

__all__ = ["Bundle", "open_bundle", "declared_bytes"]

_NP = {"float": np.float32, "half": np.float16, "uint": np.uint32}


def declared_bytes(man: Manifest) -> dict[str, int]:
    """Bytes each part takes once loaded, computed from the manifest alone (before allocating)."""
    w, h = man.width, man.height
    sg, su, p = man.ss_geometry, man.ss_uv, man.page_size
    # As loaded: P, N, T are widened to float32 whatever their stored precision; plus the uint32 id.
    geo = w * sg * h * sg * (3 * 3 * 4 + 4)
    uv = w * su * h * su * (2 * 4 + 4)
    px, py = man.pages
    out = {"geometry": geo, "uv": uv, "pageTable": px * py * 8 * len(man.lights)}
    for l in man.lights:
        out[f"pool:{l.name}"] = man.mixed_pages.get(l.index, 0) * p * p * 4 * l.num_words
    if "beauty" in man.files:
        out["beauty"] = w * h * 3 * 4
    if "indirect" in man.files and man.indirect_terms is not None:
        # loaded as float32 whatever the stored type: 3 channels per (surface, term)
        out["indirect"] = w * h * 3 * 4 * len(man.surfaces) * len(man.indirect_terms)
    return out


@dataclass
class _Ctx:
    """Collects findings; in strict mode the first error raises."""

    strict: bool
    findings: list[Finding]

    def add(self, code: str, loc: Location, **fields: object) -> None:
        f = finding(code, loc, **fields)
        if self.strict and f.severity == Severity.ERROR:
            raise RelightError.from_finding(f)
        self.findings.append(f)


class Bundle:
    """An opened bundle. ``manifest`` is read at open; parts load on first access."""

    def __init__(self, source: Source, manifest: Manifest, base_look: dict | None, memory_limit: int) -> None:
        self.source = source
        self.manifest = manifest
        self.base_look = base_look
        self.memory_limit = memory_limit
        self._cache: dict[str, object] = {}

    @property
    def path(self) -> str:
        return self.source.root

    # -- parts -----------------------------------------------------------------------------
    def _cached(self, key: str, make: Callable[[], object]) -> object:
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    def geometry(self) -> GeometryBuffer:
        """Geometry G-buffer (see :class:`GeometryBuffer`); P, N, T widened to float32."""
        return self._cached("geometry", lambda: load_geometry(self, _Ctx(True, [])))  # type: ignore[return-value]

    def uv(self) -> UVBuffer:
        return self._cached("uv", lambda: load_uv(self, _Ctx(True, [])))  # type: ignore[return-value]

    def visibility(self, light_index: int) -> LightVisibility:
        """Sparse visibility of one light: page classes, page indices and its pool."""
        table = self._cached("pageTable", lambda: load_page_table(self, _Ctx(True, [])))
        return self._cached(f"vis{light_index}", lambda: load_light_visibility(self, light_index, table, _Ctx(True, [])))  # type: ignore[return-value]

    def beauty(self) -> np.ndarray | None:
        """float32 [H, W, 3] beauty image, or None when the bundle has none."""
        return self._cached("beauty", lambda: load_beauty(self, _Ctx(True, [])))  # type: ignore[return-value]

    def indirect(self) -> IndirectIrradiance | None:
        """The indirect irradiance terms (spec/indirect.md): terms and, per declared surface id,
        float32 [T, H, W, 3]; None when the bundle has no ``files.indirect``."""
        return self._cached("indirect", lambda: load_indirect(self, _Ctx(True, [])))  # type: ignore[return-value]

    def read_file(self, rel: str) -> bytes:
        return self.source.read(rel)

    def loaded_bytes(self) -> int:
        total = 0
        for v in self._cache.values():
            if isinstance(v, np.ndarray):
                total += v.nbytes
            elif v is not None and hasattr(v, "__dict__"):
                total += sum(a.nbytes for a in vars(v).values() if isinstance(a, np.ndarray))
        return total


def open_bundle(path: str | os.PathLike, memory_limit: int = DEFAULT_MEMORY_LIMIT) -> Bundle:
    """Open a bundle directory (or its bundle.usda) or a .usdz. Reads and checks the manifest and
    the declared part sizes against ``memory_limit`` (bytes) before anything is allocated; raises
    :class:`RelightError` with a rule code on the first error."""
    try:
        source = open_source(path)
    except FileNotFoundError:
        raise RelightError("RB-PKG-001", Location(file=str(path)), detail=f"{path} is not a bundle directory, bundle.usda or .usdz")
    except Exception as e:  # a corrupt .usdz (zipfile.BadZipFile, OSError)
        raise RelightError("RB-PKG-001", Location(file=str(path)), detail=f"cannot open package: {e}")
    man, base_look, found = _parse(source)
    for f in found:
        if f.severity == Severity.ERROR:
            raise RelightError.from_finding(f)
    if man is None:  # parse reports an error whenever it returns no manifest; this guards that promise
        raise RelightError("RB-PKG-001", Location(file=str(path)), detail="manifest unreadable")
    check_memory(man, memory_limit, _Ctx(True, []))
    if base_look is not None:
        from .look import check_look  # cheap: schema and names only, no file access

        found = check_look(base_look, man, "bundle.usda#baseLook")
        if found:
            raise RelightError.from_finding(found[0])
    return Bundle(source, man, base_look, memory_limit)


def _parse(source: Source) -> tuple[Manifest | None, dict | None, list[Finding]]:
    if isinstance(source, UsdzSource):
        if not source.exists("bundle.usda"):
            return None, None, [finding("RB-PKG-001", Location(file=source.root), detail="no bundle.usda in the package")]
        if source.first_member() != "bundle.usda":
            return None, None, [finding("RB-PKG-006", Location(file=source.root), path=source.first_member(),
                                        detail="the first member must be bundle.usda")]
    elif not os.path.isfile(source.manifest_path):
        return None, None, [finding("RB-PKG-001", Location(file="bundle.usda"), detail=f"no bundle.usda in {source.root}")]
    return parse_manifest(source.manifest_path)


def check_memory(man: Manifest, limit: int, ctx: _Ctx) -> None:
    need = declared_bytes(man)
    total = sum(need.values())
    if total > limit:
        ctx.add("RB-MEM-001", Location(file="bundle.usda"), what="the bundle's parts", need=total, limit=limit)


# -- loaders (shared by the reader and the validator) -----------------------------------------


def _header(b: Bundle, key: str, ctx: _Ctx) -> tuple[str, ExrHeader] | None:
    rel = b.manifest.files.get(key) if key in ("geometry", "uv", "pageTable", "beauty", "indirect") else key
    if rel is None:
        return None
    if not b.source.exists(rel):
        ctx.add("RB-PKG-002", Location(file=rel), path=rel)
        return None
    try:
        return rel, parse_header(b.source.head(rel))
    except (ExrFormatError, OSError) as e:
        ctx.add("RB-PKG-005", Location(file=rel), path=rel, detail=str(e))
        return None


def _decode(b: Bundle, rel: str, hdr: ExrHeader, ctx: _Ctx) -> dict[str, np.ndarray] | None:
    if hdr.nbytes() > b.memory_limit:
        ctx.add("RB-MEM-001", Location(file=rel), what=rel, need=hdr.nbytes(), limit=b.memory_limit)
        return None
    try:
        size = b.source.size(rel)  # the whole file is read: a file padded far past its header is refused first
        if size > b.memory_limit:
            ctx.add("RB-MEM-001", Location(file=rel), what=f"{rel} (file size)", need=size, limit=b.memory_limit)
            return None
        return read_channels(b.source.read(rel), hdr)
    except (ExrFormatError, OSError) as e:
        ctx.add("RB-PKG-005", Location(file=rel), path=rel, detail=str(e))
        return None


def _need(hdr: ExrHeader, rel: str, names: tuple[str, ...], typ: tuple[str, ...], ctx: _Ctx) -> bool:
    ok = True
    for n in names:
        t = hdr.channels.get(n)
        if t is None:
            ctx.add("RB-GB-001", Location(file=rel, channel=n), channel=n, detail="missing")
            ok = False
        elif t not in typ:
            ctx.add("RB-GB-001", Location(file=rel, channel=n), channel=n, detail=f"is {t}, expected {' or '.join(typ)}")
            ok = False
    return ok


def _size(hdr: ExrHeader, rel: str, expected: tuple[int, int], code: str, ctx: _Ctx) -> bool:
    if (hdr.width, hdr.height) != expected:
        ctx.add(code, Location(file=rel), found=f"{hdr.width}x{hdr.height}", expected=f"{expected[0]}x{expected[1]}")
        return False
    return True


def load_geometry(b: Bundle, ctx: _Ctx) -> GeometryBuffer | None:
    m = b.manifest
    got = _header(b, "geometry", ctx)
    if got is None:
        return None
    rel, hdr = got
    names = sum(GEOMETRY_CHANNELS.values(), ())
    ok = _need(hdr, rel, names, ("half", "float"), ctx) & _need(hdr, rel, (ID_CHANNEL,), ("uint",), ctx)
    for key, chans in GEOMETRY_CHANNELS.items():
        for c in chans:
            t = hdr.channels.get(c)
            if t in ("half", "float") and t != m.precision[key]:
                ctx.add("RB-GB-008", Location(file=rel, channel=c), channel=c, found=t, expected=m.precision[key])
    ok &= _size(hdr, rel, (m.width * m.ss_geometry, m.height * m.ss_geometry), "RB-GB-002", ctx)
    if not ok:
        return None
    ch = _decode(b, rel, hdr, ctx)
    if ch is None:
        return None

    def vec(key: str) -> np.ndarray:
        return np.stack([ch[c].astype(np.float32) for c in GEOMETRY_CHANNELS[key]], axis=-1)

    return GeometryBuffer(vec("position"), vec("normal"), vec("tangent"), ch[ID_CHANNEL])


def load_uv(b: Bundle, ctx: _Ctx) -> UVBuffer | None:
    m = b.manifest
    got = _header(b, "uv", ctx)
    if got is None:
        return None
    rel, hdr = got
    ok = _need(hdr, rel, UV_CHANNELS, ("half", "float"), ctx) & _need(hdr, rel, (ID_CHANNEL,), ("uint",), ctx)
    if m.precision.get("uv") != "float" or any(hdr.channels.get(c) == "half" for c in UV_CHANNELS):
        ctx.add("RB-GB-010", Location(file=rel, channel="UV"), found="half")
    ok &= _size(hdr, rel, (m.width * m.ss_uv, m.height * m.ss_uv), "RB-GB-002", ctx)
    if not ok:
        return None
    ch = _decode(b, rel, hdr, ctx)
    if ch is None:
        return None
    return UVBuffer(np.stack([ch[c].astype(np.float32) for c in UV_CHANNELS], axis=-1), ch[ID_CHANNEL])


def load_page_table(b: Bundle, ctx: _Ctx) -> dict[int, tuple[np.ndarray, np.ndarray]] | None:
    m = b.manifest
    got = _header(b, "pageTable", ctx)
    if got is None:
        return None
    rel, hdr = got
    px, py = m.pages
    ok = True
    if (hdr.width, hdr.height) != (px, py):
        ctx.add("RB-VIS-001", Location(file=rel), detail=f"size {hdr.width}x{hdr.height}, expected {px}x{py} pages")
        ok = False
    for l in m.lights:
        for c in (class_channel(l.index), page_channel(l.index)):
            t = hdr.channels.get(c)
            if t != "uint":
                ctx.add("RB-VIS-001", Location(file=rel, channel=c), detail=f"channel {c} is {t or 'missing'}, expected uint")
                ok = False
    if not ok:
        return None
    ch = _decode(b, rel, hdr, ctx)
    if ch is None:
        return None
    return {l.index: (ch[class_channel(l.index)], ch[page_channel(l.index)]) for l in m.lights}


def load_light_visibility(b: Bundle, index: int, table: dict | None, ctx: _Ctx) -> LightVisibility | None:
    """One light's visibility with its pool; checks classes, page indices and the pool layout."""
    m = b.manifest
    light = next((l for l in m.lights if l.index == index), None)
    if light is None:
        raise IndexError(f"no light with index {index}")
    if table is None:
        return None
    cls, idx = table[index]
    ptab = m.files.get("pageTable", "")
    p = m.page_size
    n_mixed = m.mixed_pages.get(index, 0)
    words = light.num_words
    bad = cls > PAGE_MIXED
    if bad.any():
        y, x = np.argwhere(bad)[0]
        ctx.add("RB-VIS-002", Location(file=ptab, channel=class_channel(index), pixel=(int(x), int(y))),
                count=int(bad.sum()), light=light.name, found=int(cls[y, x]), pixel=(int(x), int(y)))
        return None
    mixed = cls == PAGE_MIXED
    out_of_range = mixed & (idx >= max(n_mixed, 0))
    if out_of_range.any():
        y, x = np.argwhere(out_of_range)[0]
        ctx.add("RB-VIS-003", Location(file=ptab, channel=page_channel(index), pixel=(int(x), int(y))),
                pixel=(int(x), int(y)), light=light.name,
                detail=f"points at pool page {int(idx[y, x])}, but the pool has {n_mixed} pages")
        return None
    stray = ~mixed & (idx != NO_PAGE)
    if stray.any():
        y, x = np.argwhere(stray)[0]
        ctx.add("RB-VIS-003", Location(file=ptab, channel=page_channel(index), pixel=(int(x), int(y))),
                pixel=(int(x), int(y)), light=light.name, detail=f"is not mixed but holds page index {int(idx[y, x])}")
    rel = m.light_pool_files.get(index)
    if n_mixed == 0:
        if rel is not None:
            ctx.add("RB-VIS-005", Location(file=rel), light=light.name, detail="a pool file is referenced but mixedPages is 0")
        return LightVisibility(cls.astype(np.uint8), idx, np.zeros((0, p, p, words), np.uint32))
    if rel is None:
        ctx.add("RB-VIS-005", Location(file="bundle.usda", prim=f"/Bundle/Lights/{light.name}"), light=light.name,
                detail=f"mixedPages is {n_mixed} but relight:visibility is not set")
        return None
    got = _header(b, rel, ctx)
    if got is None:
        return None
    rel, hdr = got
    wchans = sorted(c for c in hdr.channels if c.startswith("w"))
    expected_names = [WORD_CHANNEL(k) for k in range(words)]
    if len(wchans) != words or wchans != expected_names:
        ctx.add("RB-VIS-004", Location(file=rel), light=light.name, found=len(wchans), expected=words, samples=light.num_samples)
        return None
    if any(hdr.channels[c] != "uint" for c in wchans):
        ctx.add("RB-VIS-004", Location(file=rel), light=light.name, found=f"{len(wchans)} non-uint", expected=words, samples=light.num_samples)
        return None
    if (hdr.width, hdr.height) != (p, p * n_mixed):
        ctx.add("RB-VIS-005", Location(file=rel), light=light.name,
                detail=f"size {hdr.width}x{hdr.height}, expected {p}x{p * n_mixed} ({n_mixed} pages of {p}x{p})")
        return None
    ch = _decode(b, rel, hdr, ctx)
    if ch is None:
        return None
    pool = np.stack([ch[c] for c in expected_names], axis=-1).reshape(n_mixed, p, p, words)
    return LightVisibility(cls.astype(np.uint8), idx, pool)


def load_beauty(b: Bundle, ctx: _Ctx) -> np.ndarray | None:
    m = b.manifest
    if "beauty" not in m.files:
        return None
    got = _header(b, "beauty", ctx)
    if got is None:
        return None
    rel, hdr = got
    miss = [c for c in "RGB" if hdr.channels.get(c) not in ("half", "float")]
    if miss:
        ctx.add("RB-BTY-001", Location(file=rel), detail=f"channels {miss} missing or not float/half")
        return None
    if (hdr.width, hdr.height) != m.resolution:
        ctx.add("RB-BTY-001", Location(file=rel), detail=f"size {hdr.width}x{hdr.height}, expected {m.width}x{m.height}")
        return None
    ch = _decode(b, rel, hdr, ctx)
    if ch is None:
        return None
    return np.stack([ch[c].astype(np.float32) for c in "RGB"], axis=-1)


def load_indirect(b: Bundle, ctx: _Ctx) -> IndirectIrradiance | None:
    """The indirect file (spec/indirect.md §2): size (RB-IND-003), channels (RB-IND-004) and values
    (RB-IND-005) checked; None when the bundle has no ``files.indirect`` or the part is unusable."""
    m = b.manifest
    if "indirect" not in m.files:
        return None
    terms = m.indirect_terms
    if terms is None:
        if not any(f.code == "RB-IND-002" for f in ctx.findings):  # malformed terms are reported once, there
            ctx.add("RB-IND-001", Location(file="bundle.usda", pointer="/customLayerData/relight"),
                    detail="files.indirect is set but relight.indirectTerms is missing")
        return None
    got = _header(b, "indirect", ctx)
    if got is None:
        return None
    rel, hdr = got
    ok = _size(hdr, rel, m.resolution, "RB-IND-003", ctx)
    sids = sorted(s.surface_id for s in m.surfaces)
    expected = [indirect_channel(sid, t, c) for sid in sids for t in range(len(terms)) for c in "RGB"]
    missing = [c for c in expected if c not in hdr.channels]
    wrong = [c for c in expected if c in hdr.channels and hdr.channels[c] not in ("half", "float")]
    extra = sorted(set(c for c in hdr.channels if c.startswith("E.")) - set(expected))
    for what, names in (("missing", missing), ("not HALF or FLOAT", wrong), ("not a (surface, term) of the manifest", extra)):
        if names:
            more = f" and {len(names) - 4} more" if len(names) > 4 else ""
            ctx.add("RB-IND-004", Location(file=rel, channel=names[0]),
                    detail=f"{', '.join(names[:4])}{more} {'are' if len(names) > 1 else 'is'} {what} "
                    f"({len(sids)} surfaces x {len(terms)} terms x RGB expected)")
            ok = False
    if not ok:
        return None
    ch = _decode(b, rel, hdr, ctx)
    if ch is None:
        return None
    h, w = m.height, m.width
    E: dict[int, np.ndarray] = {}
    for sid in sids:
        arr = np.empty((len(terms), h, w, 3), np.float32)
        for t in range(len(terms)):
            for k, c in enumerate("RGB"):
                name = indirect_channel(sid, t, c)
                v = ch[name].astype(np.float32)
                bad = ~(np.isfinite(v) & (v >= 0))
                if bad.any():
                    y, x = np.argwhere(bad)[0]
                    ctx.add("RB-IND-005", Location(file=rel, channel=name, pixel=(int(x), int(y))), channel=name,
                            count=int(bad.sum()), pixel=(int(x), int(y)))
                    ok = False
                arr[t, :, :, k] = v
        E[sid] = arr
    if not ok:
        return None
    storage = "half" if all(hdr.channels[c] == "half" for c in expected) else "float"
    return IndirectIrradiance([dict(t) for t in terms], E, storage)
