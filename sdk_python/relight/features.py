"""Runtime-side feature negotiation (spec/bundle.md, features; rule RB-FEA-002)."""

from __future__ import annotations

from collections.abc import Iterable

from .errors import Location, RelightError
from .format import MANIFEST_NAME
from .model import Manifest

__all__ = ["require_features"]


def require_features(man: Manifest, supported: Iterable[str], runtime: str) -> None:
    """Raise RelightError RB-FEA-002 when the bundle declares a feature ``runtime`` lacks.

    Runtimes call this right after opening a bundle, before loading any part."""
    missing = sorted(set(man.features) - set(supported))
    if missing:
        raise RelightError("RB-FEA-002", Location(file=MANIFEST_NAME, pointer="/customLayerData/relight/features"),
                           runtime=runtime, found=missing)
