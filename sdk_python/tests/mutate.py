"""Small, explicit ways to break a bundle on disk, one defect at a time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from relight.exrio import parse_header, read_channels, write_exr


def edit_text(bundle: Path, old: str, new: str, rel: str = "bundle.usda", count: int = 1) -> None:
    p = bundle / rel
    s = p.read_text()
    if old not in s:
        raise ValueError(f"{old!r} not found in {rel}")
    p.write_text(s.replace(old, new, count))


def read_exr(bundle: Path, rel: str) -> dict[str, np.ndarray]:
    data = (bundle / rel).read_bytes()
    return read_channels(data, parse_header(data))


def edit_exr(bundle: Path, rel: str, fn) -> None:
    """fn(channels dict) mutates or returns a new dict; the file is rewritten."""
    ch = read_exr(bundle, rel)
    out = fn(ch)
    write_exr(bundle / rel, out if out is not None else ch)
