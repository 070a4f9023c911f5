"""``pack(dir, out.usdz)``: the same bundle as one USDZ file (stored, 64-byte aligned members)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from pxr import Sdf

from .errors import RelightError
from .format import MANIFEST_NAME
from .validate import validate

__all__ = ["pack"]


def pack(bundle_dir: str | os.PathLike, out: str | os.PathLike, check: bool = True) -> Path:
    """Package a bundle directory as .usdz with usd-core's zip writer (which stores members
    uncompressed and 64-byte aligned). The manifest goes first, as USDZ requires. With ``check``,
    a bundle with validation errors is refused (RelightError with the first error)."""
    src = Path(bundle_dir)
    if check:
        rep = validate(src)
        if rep.errors:
            raise RelightError.from_finding(rep.errors[0])
    files = sorted(p.relative_to(src).as_posix() for p in src.rglob("*") if p.is_file())
    if MANIFEST_NAME not in files:
        raise RelightError("RB-PKG-001", None, detail=f"no {MANIFEST_NAME} in {src}")
    files.remove(MANIFEST_NAME)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".usdz", dir=out.parent)
    os.close(fd)
    try:
        w = Sdf.ZipFileWriter.CreateNew(tmp)
        for rel in [MANIFEST_NAME] + files:
            w.AddFile(str(src / rel), rel)
        w.Save()
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return out
