"""Seed corpora and dictionaries, generated at run time from the conformance suite.

Inputs that target one file of a bundle start with a selector byte (or two), so one harness can
mutate the parts of every conformance bundle against that bundle's own manifest:

- manifest: ``[bundle] + bundle.usda``
- exr:      ``[bundle, part] + EXR bytes`` (part: index into that bundle's sorted EXR files)
- maps:     ``[mode] + PNG/EXR bytes`` (mode: bit 0 EXR, bit 1 height map, bits 2-4 height scale,
  bit 5 recompute the PNG chunk CRCs first, so mutations reach the decoder past libpng's checks)
- look:     ``[bundle] + look JSON`` (the look is resolved against that bundle's manifest)
- usdz:     the whole package, no selector.

A selector is taken modulo the number of choices, so every byte value is meaningful. EXR seeds
come twice: as stored (ZIP) and re-encoded uncompressed, so that mutations reach pixel values
(ids, page classes, NaNs) instead of only breaking the compressed stream.
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import tempfile
import zipfile
from pathlib import Path

__all__ = [
    "ROOT", "CASES", "bundle_names", "exr_parts", "HEIGHT_SCALES", "make_workspace", "seeds", "dictionary",
    "MAX_LEN",
]

ROOT = Path(__file__).resolve().parent.parent
CASES = ROOT / "conformance" / "cases"

#: Height scales the maps harness picks from (bits 2-4 of its mode byte): the ordinary 1, zero,
#: negative, and magnitudes that overflow float32 gradients (spec/look.md has no upper bound).
HEIGHT_SCALES = (1.0, 0.0, 8.0, -1.0, 1e3, 1e-30, 3.4e38, 1e300)

#: libFuzzer's -max_len per harness: the largest seed plus room to grow. Manifests and packages
#: above this are left out of the seeds (samples-4096's 186 KB manifest would slow every run by
#: 50x and adds no branch the other bundles lack).
MAX_LEN = {"manifest": 32 << 10, "exr": 16 << 10, "maps": 24 << 10, "usdz": 96 << 10, "look": 8 << 10}


def bundle_names() -> list[str]:
    return sorted(p.name for p in (CASES / "bundles").iterdir() if (p / "bundle.usda").is_file())


def exr_parts(bundle: Path) -> list[str]:
    """A bundle's EXR parts (G-buffers, page table, pools, beauty), bundle-relative, sorted."""
    return sorted(p.relative_to(bundle).as_posix() for p in bundle.rglob("*.exr") if p.parts[-2] != "maps")


def make_workspace(dest: str | os.PathLike) -> Path:
    """Copy the conformance bundles and looks into ``dest`` (harnesses write into the copies)."""
    dest = Path(dest)
    for sub in ("bundles", "looks"):
        if (dest / sub).exists():
            shutil.rmtree(dest / sub)
        shutil.copytree(CASES / sub, dest / sub)
    return dest


def uncompressed_exr(path: Path) -> bytes | None:
    """The EXR at ``path`` re-encoded with NO_COMPRESSION (same header, channels and pixels);
    None for a file that does not decode (the negative cases' truncated parts)."""
    import OpenEXR

    try:
        f = OpenEXR.File(str(path), separate_channels=True)
    except RuntimeError:
        return None
    header = dict(f.header())
    header["compression"] = OpenEXR.NO_COMPRESSION
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "u.exr"
        OpenEXR.File(header, {k: v.pixels for k, v in f.channels().items()}).write(str(out))
        return out.read_bytes()


def _look_bundles() -> dict[str, str]:
    """Look file name -> the bundle the conformance suite pairs it with (first case that uses it)."""
    man = json.loads((CASES / "manifest.json").read_text())
    out: dict[str, str] = {}
    for c in man["cases"]:
        look, bundle = c.get("look"), c.get("bundle")
        if look and bundle:
            out.setdefault(Path(look).name, Path(bundle).name)
    return out


def _usdz_seeds(names: list[str]) -> list[tuple[str, bytes]]:
    from relight import pack  # needs usd-core only; imported late so harness.py instruments it first

    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in names:
            p = Path(tmp) / f"{n}.usdz"
            pack(CASES / "bundles" / n, p, check=False)
            data = p.read_bytes()
            if len(data) <= MAX_LEN["usdz"]:
                out.append((n, data))
        # Members compressed with each method zipfile knows: USDZ forbids them (RB-PKG-006), so
        # the reader must refuse them with a finding, whatever the decompressor makes of the bytes.
        src = CASES / "bundles" / "floor-float"
        for method, tag in ((zipfile.ZIP_DEFLATED, "deflate"), (zipfile.ZIP_BZIP2, "bzip2"), (zipfile.ZIP_LZMA, "lzma")):
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", compression=method) as z:
                z.write(src / "bundle.usda", "bundle.usda")
                for rel in exr_parts(src):
                    z.write(src / rel, rel)
            out.append((f"floor-float-{tag}", buf.getvalue()))
    return out


def seeds(harness: str) -> list[tuple[str, bytes]]:
    """(name, input) pairs for one harness, built from the conformance suite."""
    names = bundle_names()
    bundles = CASES / "bundles"
    out: list[tuple[str, bytes]] = []
    if harness == "manifest":
        for i, n in enumerate(names):
            text = (bundles / n / "bundle.usda").read_bytes()
            if len(text) < MAX_LEN["manifest"]:
                out.append((n, bytes([i]) + text))
    elif harness == "exr":
        for i, n in enumerate(names):
            for j, rel in enumerate(exr_parts(bundles / n)):
                tag = f"{n}-{rel.replace('/', '-')}"
                out.append((tag, bytes([i, j]) + (bundles / n / rel).read_bytes()))
                raw = uncompressed_exr(bundles / n / rel)
                if raw is not None and len(raw) + 2 <= MAX_LEN["exr"]:
                    out.append((f"{tag}-raw", bytes([i, j]) + raw))
    elif harness == "maps":
        files = sorted({p.name: p for p in CASES.rglob("*") if p.suffix in (".png", ".exr") and "maps" in p.parts}.values())
        for p in files:
            ext = 1 if p.suffix == ".exr" else 0
            data = p.read_bytes()
            variants = [("", data)]
            raw = uncompressed_exr(p) if ext else None
            if raw is not None:
                variants.append(("-raw", raw))
            for kind in (0, 2):
                for tag, body in variants:
                    out.append((f"{p.name}{tag}-{'height' if kind else 'normal'}", bytes([ext | kind]) + body))
                    if not ext:  # the same PNG with CRC repair on (mode bit 5)
                        out.append((f"{p.name}-crc-{'height' if kind else 'normal'}", bytes([kind | 32]) + body))
    elif harness == "look":
        pairs = _look_bundles()
        fallback = names.index("neg-base") if "neg-base" in names else 0
        for p in sorted((CASES / "looks").glob("*.json")):
            b = pairs.get(p.name)
            i = names.index(b) if b in names else fallback
            out.append((p.stem, bytes([i]) + p.read_bytes()))
    elif harness == "usdz":
        out = _usdz_seeds(names)
    else:
        raise KeyError(harness)
    return out


_TOKEN = re.compile(rb'"[^"\n\\]{1,48}"|[A-Za-z_][A-Za-z0-9_:.]{1,48}')
#: Values at the edges of what the readers convert (int32/uint32 bounds, float overflow, signs).
_EDGES = [b"-1", b"0", b"2147483648", b"4294967296", b"-2147483649", b"1e400", b"-1e400", b"1e-400",
          b"3.5e38", b"nan", b"inf", b"-0.0", b"NaN", b"Infinity", b"null", b"true", b"[]", b"{}", b"\\u0000"]


def dictionary(harness: str, seed_list: list[tuple[str, bytes]]) -> bytes | None:
    """A libFuzzer dictionary for the text harnesses: the tokens of their seeds plus edge values."""
    if harness not in ("manifest", "look"):
        return None
    toks: dict[bytes, None] = {}
    for _name, data in seed_list:
        for m in _TOKEN.finditer(data[1:]):
            toks.setdefault(m.group(0), None)
    toks.update(dict.fromkeys(_EDGES))
    lines = []
    for t in list(toks)[:800]:
        esc = "".join(c if 32 <= ord(c) < 127 and c not in '"\\' else f"\\x{ord(c):02x}" for c in t.decode("latin-1"))
        lines.append(f'"{esc}"')
    return ("\n".join(lines) + "\n").encode()
