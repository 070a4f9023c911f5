"""``relight compare``: metrics against independent formulas, FLIP via flip_evaluator, heat map, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scene_util import run_cli

from relight.imageio import write_exr_rgb
from relight_tools.compare import REL_MSE_EPSILON, compare_images, read_rgb_exr


def _pair():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 2, size=(40, 60, 3)).astype(np.float32)
    b = (a + rng.normal(0, 0.05, size=a.shape)).astype(np.float32)
    return a, np.clip(b, 0, None)


def test_identical_images():
    a, _ = _pair()
    m, heat = compare_images(a, a)
    assert m["psnr"] == math.inf and m["rel_mse"] == 0 and m["max_abs"] == 0
    assert m["flip"] == 0.0 and heat.shape == (40, 60, 3)


def test_metrics_follow_their_definitions():
    a, b = _pair()
    m, _ = compare_images(a, b, with_flip=False)
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    mse = ((a64 - b64) ** 2).mean()
    assert m["psnr"] == pytest.approx(20 * math.log10(a64.max()) - 10 * math.log10(mse), rel=1e-12)
    assert m["rel_mse"] == pytest.approx((((a64 - b64) ** 2) / (a64**2 + REL_MSE_EPSILON)).mean(), rel=1e-12)


def test_flip_grows_with_the_error():
    a, b = _pair()
    c = np.clip(a + 4 * (b - a), 0, None)
    fb = compare_images(a, b)[0]["flip"]
    fc = compare_images(a, c)[0]["flip"]
    assert 0 < fb < fc <= 1


def test_size_mismatch_and_bad_files(tmp_path):
    a, _ = _pair()
    with pytest.raises(ValueError, match="differ in size"):
        compare_images(a, a[:10])
    with pytest.raises(ValueError, match="not found"):
        read_rgb_exr(tmp_path / "missing.exr")
    (tmp_path / "junk.exr").write_bytes(b"not an exr")
    with pytest.raises(ValueError, match="OpenEXR"):
        read_rgb_exr(tmp_path / "junk.exr")


def test_cli_json_and_heatmap(tmp_path, capsys):
    a, b = _pair()
    write_exr_rgb(tmp_path / "a.exr", a)
    write_exr_rgb(tmp_path / "b.exr", b)
    heat = tmp_path / "heat.png"
    assert run_cli(["compare", str(tmp_path / "a.exr"), str(tmp_path / "b.exr"), "--heatmap", str(heat), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"psnr", "rel_mse", "flip", "heatmap"}
    from PIL import Image

    assert Image.open(heat).size == (60, 40)
