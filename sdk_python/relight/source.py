"""Where a bundle's files come from: a directory or a .usdz package, behind one small interface."""

from __future__ import annotations

import lzma
import os
import zipfile
import zlib
from pathlib import Path

from .format import MANIFEST_NAME

__all__ = ["Source", "DirSource", "UsdzSource", "open_source", "HEADER_PROBE_BYTES"]

#: Bytes read to parse an EXR header; headers of bundle parts are a few KB (a page table for 200
#: lights has 400 channel entries, ~8 KB), so 1 MiB bounds the read with a wide margin.
HEADER_PROBE_BYTES = 1 << 20
#: Every way zipfile fails on a damaged member: a bad header or CRC (BadZipFile), a compression
#: method it does not know (NotImplementedError), broken deflate / LZMA / bzip2 data (zlib.error,
#: LZMAError, OSError, EOFError), an encrypted member (RuntimeError), a bad offset (ValueError).
#: The reader turns each into RB-PKG-005 for that member (bundle.md §2.2).
MEMBER_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, EOFError, OSError, NotImplementedError,
                 RuntimeError, zlib.error, lzma.LZMAError)


class Source:
    root: str
    manifest_path: str

    def exists(self, rel: str) -> bool:
        raise NotImplementedError

    def read(self, rel: str) -> bytes:
        raise NotImplementedError

    def head(self, rel: str, n: int = HEADER_PROBE_BYTES) -> bytes:
        return self.read(rel)[:n]

    def size(self, rel: str) -> int:
        raise NotImplementedError

    def files(self) -> list[str]:
        """Every file in the bundle, bundle-relative with '/' separators."""
        raise NotImplementedError


class DirSource(Source):
    def __init__(self, root: str | os.PathLike) -> None:
        self.root = str(root)
        self.manifest_path = os.path.join(self.root, MANIFEST_NAME)
        self._real_root = os.path.realpath(self.root)

    def _path(self, rel: str) -> str:
        try:  # an unpaired surrogate (from a JSON string) names no file; os.* would raise ValueError
            os.fsencode(rel)
        except UnicodeEncodeError:
            raise FileNotFoundError(ascii(rel)) from None
        p = os.path.realpath(os.path.join(self.root, rel))
        # Defence in depth beside RB-PKG-003: a symlink inside the bundle must not escape it either.
        if os.path.commonpath([p, self._real_root]) != self._real_root:
            raise FileNotFoundError(rel)
        return p

    def exists(self, rel: str) -> bool:
        try:
            return os.path.isfile(self._path(rel))
        except FileNotFoundError:
            return False

    def read(self, rel: str) -> bytes:
        with open(self._path(rel), "rb") as f:
            return f.read()

    def head(self, rel: str, n: int = HEADER_PROBE_BYTES) -> bytes:
        with open(self._path(rel), "rb") as f:
            return f.read(n)

    def size(self, rel: str) -> int:
        return os.path.getsize(self._path(rel))

    def files(self) -> list[str]:
        out = []
        for dp, _dn, fn in os.walk(self.root):
            for f in fn:
                out.append(Path(os.path.relpath(os.path.join(dp, f), self.root)).as_posix())
        return sorted(out)


class UsdzSource(Source):
    def __init__(self, path: str | os.PathLike) -> None:
        self.root = str(path)
        self.manifest_path = self.root
        self._zip = zipfile.ZipFile(self.root)
        self._names = {i.filename: i for i in self._zip.infolist() if not i.is_dir()}

    def exists(self, rel: str) -> bool:
        return rel in self._names

    def read(self, rel: str) -> bytes:
        if rel not in self._names:
            raise FileNotFoundError(rel)
        try:
            return self._zip.read(rel)
        except MEMBER_ERRORS as e:
            raise OSError(f"corrupt package member {rel!r}: {type(e).__name__}: {e}") from e

    def head(self, rel: str, n: int = HEADER_PROBE_BYTES) -> bytes:
        if rel not in self._names:
            raise FileNotFoundError(rel)
        try:
            with self._zip.open(rel) as f:
                return f.read(n)
        except MEMBER_ERRORS as e:
            raise OSError(f"corrupt package member {rel!r}: {type(e).__name__}: {e}") from e

    def size(self, rel: str) -> int:
        return self._names[rel].file_size

    def first_member(self) -> str | None:
        infos = self._zip.infolist()
        return infos[0].filename if infos else None

    def files(self) -> list[str]:
        return sorted(self._names)

    def infos(self) -> list[zipfile.ZipInfo]:
        return list(self._names.values())


def open_source(path: str | os.PathLike) -> Source:
    p = str(path)
    if os.path.isdir(p):
        return DirSource(p)
    if p.lower().endswith(".usdz") and os.path.isfile(p):
        return UsdzSource(p)
    if os.path.basename(p) == MANIFEST_NAME and os.path.isfile(p):
        return DirSource(os.path.dirname(p) or ".")
    raise FileNotFoundError(p)
