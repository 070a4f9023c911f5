"""The renderer on CUDA against the float64 reference and against itself on CPU.

Skipped where ``torch.cuda.is_available()`` is False (CI and the 2-core development machine have no
GPU): these run only on a machine with an NVIDIA GPU, e.g. with
``python -m pytest -q sdk_python/tests/test_render_cuda.py`` inside a device session.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import relight
from relight.render import Renderer
from relight.render.reference import reference_render
from relight.synthetic import make_room

from test_render_reference import _compare, _look_all_features, _maps

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")

#: CUDA against CPU, both float32: different reduction orders and fused operations (the compiled
#: kernels contract multiply-adds) leave the sums within a few float32 ulps per pair summed; over
#: <= 64 samples per light that is < 1e-5 relative, and 1e-4 is the fast-vs-reference bound's half.
CUDA_VS_CPU_REL = 1e-4


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("cuda")
    _maps(base / "maps")
    d = make_room(width=24, height=32, ss_geometry=1, ss_uv=2, samples=24, page_size=2, rect_light=True)
    return relight.write_bundle(base / "room", d), base


@pytest.mark.parametrize("compile_,share", [(False, True), (False, False), (True, True), (True, False)])
def test_cuda_matches_reference_and_cpu(room, compile_: bool, share: bool) -> None:
    path, base = room
    look = _look_all_features(base)
    r = Renderer(path, device="cuda", compile=compile_, share_geometry=share)
    cpu = Renderer(path, device="cpu", compile=False, share_geometry=share)
    for lk in (None, look):
        img = r.render(lk)
        assert r.stats.peak_bytes is not None and r.stats.peak_bytes > 0
        _compare(img, reference_render(path, lk))
        c = cpu.render(lk)
        np.testing.assert_allclose(img, c, rtol=CUDA_VS_CPU_REL, atol=1e-7)


def test_cuda_delta_mode_returns_the_beauty(room) -> None:
    path, _ = room
    r = Renderer(path, device="cuda")
    img = r.render(None, "delta")
    beauty = r.bundle.beauty()
    assert np.abs(img - beauty).max() <= 1e-6 * max(1.0, float(np.abs(beauty).max()))


# ------------------------------------------------------------------- analytic estimator (spec/analytic.md)
#: The analytic estimator on CUDA against CPU: the polygon integrals sum edge terms that cancel
#: (sum ~ the light's angular size times the terms), and CUDA's atan2, rsqrt and fused
#: multiply-adds round differently from the CPU kernels, so a pixel's relative difference is the
#: float32 budget of test_render_analytic.F32_REL (1e-4); the absolute floor is 1e-6 of the
#: image's peak (near-horizon slivers: test_render_analytic.F32_ABS is 2e-6 of their scale).
ANALYTIC_CUDA_VS_CPU_REL = 1e-4
ANALYTIC_CUDA_VS_CPU_ABS = 1e-6


@pytest.mark.parametrize("compile_", [False, True])
@pytest.mark.parametrize("rate,prefilter", [(None, False), (1, True), (2, True)])
def test_cuda_analytic_matches_cpu(room, compile_: bool, rate, prefilter: bool) -> None:
    path, base = room
    look = _look_all_features(base)
    kw = dict(estimator="analytic", prefilter=prefilter, shading_rate=rate)
    r = Renderer(path, device="cuda", compile=compile_, **kw)
    cpu = Renderer(path, device="cpu", compile=False, **kw)
    for lk in (None, look):
        img = r.render(lk)
        assert r.stats.estimator == "analytic" and r.stats.analytic_rows > 0 and r.stats.ratio_rows > 0
        c = cpu.render(lk)
        tol = ANALYTIC_CUDA_VS_CPU_ABS * float(np.abs(c).max()) + ANALYTIC_CUDA_VS_CPU_REL * np.abs(c)
        assert (np.abs(img - c) <= tol).all(), float(np.abs(img - c).max())


def test_cuda_analytic_delta_mode_returns_the_beauty(room) -> None:
    path, _ = room
    r = Renderer(path, device="cuda", estimator="analytic", prefilter=True, shading_rate=1)
    img = r.render(None, "delta")
    np.testing.assert_array_equal(img, r.bundle.beauty())


def test_cuda_mc_with_cells_and_prefilter_matches_cpu(room) -> None:
    path, base = room
    look = _look_all_features(base)
    r = Renderer(path, device="cuda", prefilter=True, shading_rate=1)
    cpu = Renderer(path, device="cpu", prefilter=True, shading_rate=1)
    np.testing.assert_allclose(r.render(look), cpu.render(look), rtol=CUDA_VS_CPU_REL, atol=1e-7)
