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
