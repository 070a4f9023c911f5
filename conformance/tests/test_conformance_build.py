"""`python -m relight_conformance.build` is deterministic: rebuilding from the recipes reproduces the
checked-in suite — expected images bit for bit, bundles and looks with identical content."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from relight.exrio import parse_header, read_channels

from relight_conformance import oracle
from relight_conformance.build import DEFAULT_CASES_DIR, build


def _exr(path: Path) -> dict[str, np.ndarray]:
    data = path.read_bytes()
    return read_channels(data, parse_header(data))


def _same_file(a: Path, b: Path) -> str | None:
    """None when equal in content; otherwise why not. EXR and PNG compare decoded pixels (their
    compressed bytes may legitimately differ between library versions)."""
    if a.suffix == ".exr":
        try:
            ca, cb = _exr(a), _exr(b)
        except ValueError:  # the deliberately truncated G-buffer: compare bytes
            return None if a.read_bytes() == b.read_bytes() else "bytes differ"
        if set(ca) != set(cb):
            return f"channels {sorted(ca)} != {sorted(cb)}"
        for k in ca:
            if ca[k].dtype != cb[k].dtype or not np.array_equal(ca[k], cb[k], equal_nan=ca[k].dtype.kind == "f"):
                return f"channel {k} differs"
        return None
    if a.suffix == ".png":
        try:
            pa, pb = oracle.read_png(a.read_bytes(), a.name), oracle.read_png(b.read_bytes(), b.name)
        except ValueError:  # the deliberately corrupt map: compare bytes
            return None if a.read_bytes() == b.read_bytes() else "bytes differ"
        return None if pa.dtype == pb.dtype and np.array_equal(pa, pb) else "pixels differ"
    return None if a.read_bytes() == b.read_bytes() else "bytes differ"


def test_rebuild_reproduces_the_checked_in_suite(tmp_path: Path) -> None:
    out = tmp_path / "cases"
    build(out, progress=False)
    mine = {p.relative_to(out) for p in out.rglob("*") if p.is_file()}
    theirs = {p.relative_to(DEFAULT_CASES_DIR) for p in DEFAULT_CASES_DIR.rglob("*") if p.is_file()}
    assert mine == theirs, (sorted(mine - theirs)[:10], sorted(theirs - mine)[:10])
    diffs = {str(rel): why for rel in sorted(mine) if (why := _same_file(out / rel, DEFAULT_CASES_DIR / rel))}
    assert diffs == {}
