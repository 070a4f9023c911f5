"""Choosing and starting the Mitsuba 3 variant the converters run on.

Mitsuba's LLVM variants JIT-compile through a shared libLLVM found via ``DRJIT_LIBLLVM_PATH``. On
Debian the default LLVM 15 crashes Dr.Jit 1.5, while LLVM 19 (apt ``libllvm19``) works, so the path
of LLVM 19 is set before Mitsuba is imported unless the user already set one. Where no LLVM works,
the scalar variant is used with a warning: it renders correctly but one ray at a time.

``RELIGHT_MITSUBA_VARIANT`` forces a variant (e.g. ``cuda_ad_rgb`` on a machine with a GPU).
Only RGB variants are supported: the bundle's colors are linear RGB.
"""

from __future__ import annotations

import os
import warnings
from types import ModuleType

__all__ = ["mitsuba", "is_jit", "LLVM_LIBRARY", "PREFERRED_VARIANTS"]

#: libLLVM that Dr.Jit 1.5 works with on Debian (apt package libllvm19).
LLVM_LIBRARY = "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"
#: Tried in this order when RELIGHT_MITSUBA_VARIANT is unset.
PREFERRED_VARIANTS = ("llvm_ad_rgb", "scalar_rgb")

_started: ModuleType | None = None


def mitsuba() -> ModuleType:
    """Import Mitsuba, select the variant once per process, register the ``relight`` BSDF; return ``mi``.

    Raises ValueError when Mitsuba is not installed or the requested variant is unusable.
    """
    global _started
    if _started is not None:
        return _started
    if "DRJIT_LIBLLVM_PATH" not in os.environ and os.path.exists(LLVM_LIBRARY):
        os.environ["DRJIT_LIBLLVM_PATH"] = LLVM_LIBRARY
    try:
        import mitsuba as mi
    except ImportError as e:  # pragma: no cover - depends on the installation
        raise ValueError("Mitsuba 3 is not installed: pip install 'relight[tools]'") from e
    forced = os.environ.get("RELIGHT_MITSUBA_VARIANT")
    if mi.variant() is not None and not forced:
        chosen = mi.variant()
    elif forced:
        if not forced.endswith("_rgb"):
            raise ValueError(f"RELIGHT_MITSUBA_VARIANT={forced!r}: only RGB variants (…_rgb) are supported")
        try:
            mi.set_variant(forced)
        except Exception as e:
            raise ValueError(f"RELIGHT_MITSUBA_VARIANT={forced!r} cannot be used: {e}") from e
        chosen = forced
    else:
        chosen = None
        errors = []
        for v in PREFERRED_VARIANTS:
            try:
                mi.set_variant(v)
                if v.startswith("llvm"):
                    import drjit as dr

                    dr.eval(dr.llvm.Float(1.0) + 1.0)  # fails here when libLLVM is missing
                chosen = v
                break
            except Exception as e:  # noqa: BLE001 - any failure means "try the next variant"
                errors.append(f"{v}: {e}")
        if chosen is None:
            raise ValueError("no usable Mitsuba variant: " + "; ".join(errors))
        if chosen == "scalar_rgb":
            warnings.warn(
                "Mitsuba's LLVM variant is unavailable (install libllvm19 and set DRJIT_LIBLLVM_PATH="
                f"{LLVM_LIBRARY}); falling back to scalar_rgb, which is correct but much slower. "
                + "; ".join(errors),
                RuntimeWarning,
                stacklevel=2,
            )
    from . import bsdf

    bsdf.register(mi)
    _started = mi
    return mi


def is_jit() -> bool:
    """Whether the active variant is vectorised (LLVM or CUDA) rather than scalar."""
    mi = mitsuba()
    return not mi.variant().startswith("scalar")
