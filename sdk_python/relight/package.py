"""``pack(dir, out.usdz)``: the same bundle as one USDZ file (stored, 64-byte aligned members)."""

from __future__ import annotations

import errno
import os
import zipfile
from pathlib import Path

from pxr import Sdf

from .errors import RelightError
from .files import atomic_output
from .format import MANIFEST_NAME
from .validate import validate

__all__ = ["pack"]


def pack(bundle_dir: str | os.PathLike, out: str | os.PathLike, check: bool = True, arg: str | None = None) -> Path:
    """Package a bundle directory as .usdz with usd-core's zip writer (which stores members
    uncompressed and 64-byte aligned). The manifest goes first, as USDZ requires. With ``check``,
    a bundle with validation errors is refused (RelightError with the first error).

    The archive is written atomically (relight.files.atomic_output): it is read back and checked
    (members, sizes, CRCs) and synced before it replaces ``out``, so a failed write (a full disk)
    raises relight.files.OutputError (naming ``arg``, the CLI option) and never leaves or replaces
    a file; a killed pack leaves only a temporary folder that the next write removes."""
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
    members = [MANIFEST_NAME] + files
    with atomic_output(out, arg, verify=lambda p: _verify_usdz(p, src, members)) as tmp:
        try:
            w = Sdf.ZipFileWriter.CreateNew(str(tmp))
            for rel in members:
                w.AddFile(str(src / rel), rel)
            saved = w.Save()
        except RuntimeError as e:  # Tf.ErrorException: usd-core's errors, one per failed call
            lines = [t.strip() for t in str(e).splitlines() if t.strip()]
            raise OSError(errno.EIO, f"usd-core's zip writer failed ({lines[0] if lines else 'no message'})") from e
        if not saved:
            raise OSError(errno.EIO, "usd-core's zip writer reported a failure")
    return out


def _verify_usdz(path: Path, src: Path, members: list[str]) -> None:
    """Read the archive back: the members in order, each the size of its source and with an intact
    CRC. usd-core's zip writer reports success on a full disk and leaves a short file, so this
    check is what catches it. Raises OSError."""
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
            names = [i.filename for i in infos]
            if names != members:
                raise OSError(errno.EIO, f"the written archive holds {len(names)} of {len(members)} members")
            for i in infos:
                if i.file_size != (src / i.filename).stat().st_size:
                    raise OSError(errno.EIO, f"member {i.filename} has the wrong size in the written archive")
            bad = z.testzip()
            if bad is not None:
                raise OSError(errno.EIO, f"member {bad} is damaged in the written archive")
    except (zipfile.BadZipFile, EOFError) as e:
        raise OSError(errno.EIO, f"the written archive does not read back ({e})") from e
