"""Variant selection: the scalar fallback warns, and bakes what the LLVM variant bakes."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from relight import open_bundle
from relight.visibility import dense_visibility
from relight_tools.bake import BakeOptions, bake
from relight_tools.scenes import SCENES

#: Both variants compute hit points in float32 with differently ordered arithmetic (scalar vs
#: vectorised Embree kernels): a few ulps of ~3 m.
VARIANT_POSITION_TOL = 1e-5
#: Bits that may flip between the variants: segments grazing an edge within those few ulps.
VARIANT_BIT_TOL = 2e-3

_BAKE = """
import sys
from relight_tools.bake import BakeOptions, bake
from relight_tools.scenes import SCENES
sc = SCENES["curved-tiny"]
bake(sc.xml, ["Floor", "BackWall"], sys.argv[1], BakeOptions(ss_geometry=1, ss_uv=1, samples={"*": 4},
     beauty_spp=0, progress=False))
"""


def _env(**kw):
    env = dict(os.environ)
    env.pop("RELIGHT_MITSUBA_VARIANT", None)
    env.update(kw)
    return env


def test_missing_llvm_falls_back_to_scalar_with_a_warning():
    code = "import warnings; warnings.simplefilter('always')\nfrom relight_tools.mitsuba_env import mitsuba\nprint(mitsuba().variant())"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env=_env(DRJIT_LIBLLVM_PATH="/nonexistent/libLLVM.so"))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("scalar_rgb")
    assert "falling back to scalar_rgb" in r.stderr


def test_scalar_variant_bakes_the_same_bundle(tmp_path):
    r = subprocess.run([sys.executable, "-c", _BAKE, str(tmp_path / "scalar")], capture_output=True, text=True,
                       timeout=600, env=_env(RELIGHT_MITSUBA_VARIANT="scalar_rgb"))
    assert r.returncode == 0, r.stderr
    sc = SCENES["curved-tiny"]
    jit = bake(sc.xml, ["Floor", "BackWall"], tmp_path / "jit", BakeOptions(ss_geometry=1, ss_uv=1, samples={"*": 4},
                                                                          beauty_spp=0, progress=False))
    a, b = open_bundle(tmp_path / "scalar"), open_bundle(jit.path)
    assert np.array_equal(a.geometry().surface_id, b.geometry().surface_id)
    assert np.abs(a.geometry().P - b.geometry().P).max() < VARIANT_POSITION_TOL
    shape = a.geometry().surface_id.shape
    m = a.manifest
    da = dense_visibility(a.visibility(0), 4, shape, m.page_size)
    db = dense_visibility(b.visibility(0), 4, shape, m.page_size)
    assert (da != db).mean() < VARIANT_BIT_TOL
