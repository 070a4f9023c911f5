"""Shared fixtures of the converter tests: one bake per tiny demo scene, made once per session."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from relight_tools.bake import BakeOptions, BakeResult, bake  # noqa: E402
from relight_tools.scenes import SCENES  # noqa: E402
from scene_util import TINY_SCENES  # noqa: E402


@pytest.fixture(scope="session")
def tiny_bakes(tmp_path_factory) -> dict[str, BakeResult]:
    """Each tiny scene baked with the CLI defaults (2x2 geometry, 4x4 UV, 64 samples per light,
    32-subsample pages, 256-spp beauty)."""
    out = {}
    root = tmp_path_factory.mktemp("bakes")
    for name in TINY_SCENES:
        sc = SCENES[name]
        out[name] = bake(sc.xml, list(sc.surfaces), root / name, BakeOptions(progress=False))
    return out
