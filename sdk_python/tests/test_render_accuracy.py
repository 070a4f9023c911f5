"""Accuracy of direct mode against a converged ground truth (the Monte Carlo error of N stored
light samples).

Ground truth: the same synthetic room built with relight.synthetic.make_room(samples=4096) and a
different seed; make_room's analytic ray caster computes exact visibility for those samples, and the
render is the converged estimator of the *same shading model*. (The Mitsuba path-traced ground truth
of `relight reference`, issue 3, will replace it when it lands; it adds model error on top.)

Thresholds are derived from measurements of this very setup (48x64 room, disc + window light, page
size 16) over sample seeds 0, 1, 2 at N = 16 / 64 / 256:
  PSNR dB  49.29 49.47 52.12 / 60.32 63.56 64.00 / 78.86 66.18 78.55
  rel MSE  2.1e-4 2.0e-4 1.1e-4 / 1.6e-5 7.8e-6 7.0e-6 / 2.3e-7 4.3e-6 2.5e-7
  HDR-FLIP .0197 .0173 .0157 / .0056 .0062 .0051 / .0015 .0037 .0017
Each bound is the worst of the three seeds with a factor 2 of MSE margin (3 dB; rel MSE x 2) and
FLIP x 1.5. Two 4096-sample ground truths with different seeds agree to 90.1 dB (rel MSE 1.7e-8,
FLIP 0.0006), far below every bound: the ground truth is converged for these tests. The test uses
seed 0.
"""

from __future__ import annotations

import numpy as np
import pytest

from relight.render import Renderer
from relight.render.benchscene import room_scene
from relight.render.metrics import mean_flip, psnr, rel_mse
from relight.synthetic import make_room
from relight.visibility import dense_visibility

W, H, PAGE = 48, 64, 16
GT_SAMPLES = 4096
#: N -> (min PSNR dB, max rel MSE, max mean HDR-FLIP); derivation in the module docstring.
BOUNDS = {16: (46.2, 4.2e-4, 0.030), 64: (57.3, 3.3e-5, 0.0093), 256: (63.1, 8.5e-6, 0.0056)}
#: The ground truth's own error must stay far below the bounds: two ground truths measured 90.1 dB
#: apart; 80 dB is 10 dB under that and 17 dB (50x in MSE) above the tightest bound (63.1 dB), so the
#: ground truth's own Monte Carlo error cannot decide a test.
GT_SELF_PSNR = 80.0


def _room(samples: int, seed: int) -> np.ndarray:
    return Renderer(make_room(width=W, height=H, samples=samples, seed=seed, rect_light=True, page_size=PAGE,
                              with_beauty=False)).render()


@pytest.fixture(scope="module")
def ground_truth() -> np.ndarray:
    return _room(GT_SAMPLES, seed=101)


def test_ground_truth_is_converged(ground_truth: np.ndarray) -> None:
    other = _room(GT_SAMPLES, seed=202)
    assert psnr(ground_truth, other) > GT_SELF_PSNR


@pytest.mark.parametrize("n", sorted(BOUNDS))
def test_error_against_converged_ground_truth(ground_truth: np.ndarray, n: int) -> None:
    img = _room(n, seed=0)
    p_min, mse_max, flip_max = BOUNDS[n]
    assert psnr(ground_truth, img) >= p_min
    assert rel_mse(ground_truth, img) <= mse_max
    f = mean_flip(ground_truth, img)
    if f is not None:  # flip_evaluator installed and working
        assert f <= flip_max


def test_error_decreases_with_samples(ground_truth: np.ndarray) -> None:
    errs = [rel_mse(ground_truth, _room(n, seed=0)) for n in (16, 64, 256)]
    assert errs[0] > errs[1] > errs[2]


@pytest.mark.parametrize("ss,n", [(1, 33), (2, 20)])
def test_bench_scene_visibility_is_make_rooms(ss: int, n: int) -> None:
    """The benchmark's torch shadow rays (relight.render.benchscene) reproduce make_room's bits."""
    ref = make_room(width=24, height=30, ss_geometry=ss, ss_uv=ss, samples=n, page_size=8, rect_light=True, seed=3,
                    with_beauty=False)
    got = room_scene(24, 30, ss, n, n, seed=3, page_size=8)
    shape = ref.geometry.surface_id.shape
    for la, lb, va, vb in zip(ref.lights, got.lights, ref.visibility, got.visibility):
        np.testing.assert_array_equal(la.samples, lb.samples)
        np.testing.assert_array_equal(va.page_class, vb.page_class)
        np.testing.assert_array_equal(dense_visibility(va, la.num_samples, shape, 8),
                                      dense_visibility(vb, lb.num_samples, shape, 8))
