"""A minimal bundle with composite:indirect, and one defect per RB-IND rule (for
test_validator_rules.py's one-case-per-rule table and test_indirect_format.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from minimal import minimal_bundle_data
from mutate import edit_exr, edit_text
from relight.format import INDIRECT_FILE
from relight.model import IndirectIrradiance
from relight.writer import write_bundle

#: The minimal bundle's surfaces are 1 (Left) and 2 (Right); order 1 over both.
TERMS = [{}, {1: 1}, {2: 1}]
TERMS_LINE = """string indirectTerms = '[{}, {"1": 1}, {"2": 1}]'"""


def indirect_of(data, storage: str = "half", seed: int = 0) -> IndirectIrradiance:
    """Random E in [0.1, 3), 0 exactly where a surface covers no geometry subsample of the pixel."""
    w, h = data.resolution
    s = data.ss_geometry
    ids = data.geometry.surface_id.reshape(h, s, w, s)
    rng = np.random.default_rng(seed)
    E = {}
    for srf in data.surfaces:
        covers = (ids == srf.surface_id).any(axis=(1, 3))
        e = rng.uniform(0.1, 3.0, (len(TERMS), h, w, 3)).astype(np.float32)
        E[srf.surface_id] = np.where(covers[None, :, :, None], e, 0.0).astype(np.float32)
    return IndirectIrradiance([dict(t) for t in TERMS], E, storage)


def write_indirect_bundle(path: Path, storage: str = "half") -> Path:
    data = minimal_bundle_data()
    data.indirect = indirect_of(data, storage)
    return write_bundle(path, data)


def _poke(name: str, y: int, x: int, value: float):
    def f(ch):
        a = ch[name].copy()
        a[y, x] = value
        ch[name] = a
    return f


def rule_cases() -> dict[str, Callable[[Path], Path]]:
    """code -> fn(a scratch bundle path) -> the broken bundle (written beside it)."""

    def fresh(b: Path) -> Path:
        return write_indirect_bundle(b.parent / "indirect")

    def ind001(b: Path) -> Path:
        p = fresh(b)
        edit_text(p, '"composite:delta", ', "")
        return p

    def ind002(b: Path) -> Path:
        p = fresh(b)
        edit_text(p, TERMS_LINE, """string indirectTerms = '[{}, {"9": 1}]'""")
        return p

    def ind003(b: Path) -> Path:
        p = fresh(b)
        edit_exr(p, INDIRECT_FILE, lambda ch: {k: np.ascontiguousarray(v[:-1]) for k, v in ch.items()})
        return p

    def ind004(b: Path) -> Path:
        p = fresh(b)
        edit_exr(p, INDIRECT_FILE, lambda ch: {k: v for k, v in ch.items() if k != "E.2.1.G"})
        return p

    def ind005(b: Path) -> Path:
        p = fresh(b)
        edit_exr(p, INDIRECT_FILE, _poke("E.1.2.G", 3, 1, -0.5))
        return p

    def ind006(b: Path) -> Path:
        p = fresh(b)
        edit_exr(p, INDIRECT_FILE, _poke("E.2.0.R", 0, 7, 1.0))  # pixel (7, 0): the uncovered corner
        return p

    return {"RB-IND-001": ind001, "RB-IND-002": ind002, "RB-IND-003": ind003, "RB-IND-004": ind004,
            "RB-IND-005": ind005, "RB-IND-006": ind006}
