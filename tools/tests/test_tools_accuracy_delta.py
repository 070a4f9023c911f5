"""Delta mode against Mitsuba's full path tracing of changed Looks, without and with indirect
re-shading (issue 13 item 4; spec/indirect.md).

``relight bench-scenes`` (relight_tools.accuracy.run_delta_bench) bakes the small demo bathroom with a
path-traced beauty and the indirect terms (``relight bake --indirect``), renders each Look in delta mode
with the torch renderer, once as spec 1.0 (beauty + D(look) - D(base)) and once with Dind, and compares
both with Mitsuba's ``path`` integrator on the changed Look (relight BSDF, the scene's max_depth). The
bounds below are this machine's measured figures (seeds fixed: they repeat) with a margin; each is
checked to be resolvable (the figure's own noise, measured from the two reference halves, is far
smaller than the margin) and the bias measurement to be discriminating (a 3 % error moves it by 3 %).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from relight import open_bundle
from relight_tools.accuracy import DeltaSetting, delta_bias, interior_mask, run_delta_bench
from relight_tools.compare import read_rgb_exr
from relight_tools.indirect import DEFAULT_ORDER

SMALL = "bathroom-small-tiny"
#: 1x2 SS, 32 light samples (the direct part is not what is measured here: its error against Mitsuba is
#: test_tools_accuracy's), beauty 512 spp, the bake's default indirect order, 128 hemisphere paths per pixel.
SETTING = DeltaSetting(ss_geometry=1, ss_uv=2, samples="32", beauty_spp=512, indirect_order=DEFAULT_ORDER,
                       indirect_spp=128)
REF_SPP = 1024
LOOKS = ("base", "blue", "hexagon")

#: Measured on the 2-core Xeon with this file's settings (seeds fixed; indirect order 1 = 25 terms,
#: 92.6 B/pixel of indirect file against 37.3 B/pixel for the rest of the bundle). The bias's own
#: noise (one reference half against the other, reference_noise_bias) is checked below 0.5 point, so
#: the 3-point margins are resolved.
#: base look: delta is the beauty; its bias against the reference: measured -0.01 %. Bound 1 %: a
#: systematic difference between beauty and reference (a max_depth or BSDF mismatch) fails it.
BASE_BIAS_MAX = 0.01
#: blue walls, spec 1.0's delta (the indirect light keeps the grey walls' colour): measured +95.1 %
#: (walls +120 %). Lower bound, so that the model error is shown to be there: half of it.
PLAIN_BIAS_MIN = 0.45
#: blue walls with Dind (re-shading albedo a = rt + r Fbar, spec/indirect.md §4): measured +0.15 %
#: (walls +1.2 %; with the diffuse-only bracket rt it was +4.4 %, walls +6.5 %). Bound: measured + 3 points.
INDIRECT_BIAS_MAX = 0.032
#: ... and Dind removes most of the bias: |with| / |without| measured 0.0016; bound 0.10.
INDIRECT_BIAS_FRACTION = 0.10
#: Mean HDR-FLIP on the interior pixels, blue walls with Dind: measured 0.131 (without: 0.557; the
#: reference's own half-vs-half FLIP 0.032; this bake's 1x2 SS, 32 samples and 128 paths per pixel add
#: their own noise); bound measured x 1.3. Dind must also at least halve it.
INDIRECT_FLIP_MAX = 0.17
#: New tile relief (hexagon; its colour is a little lighter than the walls'): without Dind measured
#: -7.5 %, with Dind -2.4 % (FLIP 0.099 -> 0.039); Dind re-shades the colour change, what it cannot
#: model (the relief's effect on the incident indirect light) stays. Bounds: |bias| measured + 3 points.
HEXAGON_PLAIN_BIAS_MAX = 0.105
HEXAGON_INDIRECT_BIAS_MAX = 0.054
#: The check against a deliberately wrong image: the with-Dind image scaled by this factor.
WRONG_SCALE = 1.03


@pytest.fixture(scope="module")
def delta(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_delta")
    res = run_delta_bench(out, [SMALL], {SMALL: SETTING}, LOOKS, ref_spp=REF_SPP, progress=False)
    return out, res


def _point(res: dict, look: str, variant: str) -> dict:
    return next(p for p in res["points"] if p["look"] == look and p["variant"] == variant)


def _show(res: dict) -> None:
    for p in res["points"]:
        print(f"\n{p['look']:<8} {p['variant']:<15} bias {p['bias']:+.4f} (changed {p['bias_changed']:+.4f}) "
              f"FLIP {p['mean_flip']:.4f} PSNR {p['psnr_db']:.2f} ref FLIP {p['reference_noise_flip']:.4f} "
              f"ref bias {p['reference_noise_bias']:+.4f} "
              f"terms {p['indirect_terms']} {p['indirect_bytes_per_pixel']:.1f} B/px (rest {p['other_bytes_per_pixel']:.1f})")


def test_base_look_is_the_beauty_and_agrees_with_the_reference(delta):
    out, res = delta
    _show(res)
    work = out / "delta_work" / SMALL
    beauty = open_bundle(work / "bundle").beauty()
    for variant in ("delta", "delta+indirect"):
        np.testing.assert_array_equal(read_rgb_exr(work / f"{variant}_base.exr"), beauty)
        assert abs(_point(res, "base", variant)["bias"]) <= BASE_BIAS_MAX


def test_indirect_reshading_removes_most_of_the_colour_bias(delta):
    _, res = delta
    plain, ind = _point(res, "blue", "delta"), _point(res, "blue", "delta+indirect")
    assert plain["bias"] >= PLAIN_BIAS_MIN
    assert abs(ind["bias"]) <= INDIRECT_BIAS_MAX
    assert abs(ind["bias"]) <= INDIRECT_BIAS_FRACTION * abs(plain["bias"])
    assert ind["mean_flip"] <= INDIRECT_FLIP_MAX
    assert ind["mean_flip"] <= plain["mean_flip"] / 2
    assert ind["indirect_terms"] >= 5 and ind["indirect_bytes_per_pixel"] > 0


def test_new_tile_relief(delta):
    _, res = delta
    plain, ind = _point(res, "hexagon", "delta"), _point(res, "hexagon", "delta+indirect")
    assert abs(plain["bias"]) <= HEXAGON_PLAIN_BIAS_MAX and abs(ind["bias"]) <= HEXAGON_INDIRECT_BIAS_MAX
    assert abs(ind["bias"]) <= abs(plain["bias"])


def test_bias_noise_is_resolved_and_a_three_percent_error_shows(delta):
    """The bias of one reference half against the other bounds the measurement's own noise: far below
    the margins above. Re-measured from the files the bench left, the figure repeats, and the with-Dind
    image 3 % brighter moves the bias by 3 %."""
    out, res = delta
    work = out / "delta_work" / SMALL
    mask = interior_mask(open_bundle(work / "bundle"))
    ref = read_rgb_exr(work / "reference_full_blue.exr").astype(np.float64)
    img = read_rgb_exr(work / "delta+indirect_blue.exr").astype(np.float64)
    bias, _ = delta_bias(ref, img, mask)
    assert bias == pytest.approx(_point(res, "blue", "delta+indirect")["bias"], abs=1e-6)
    wrong, _ = delta_bias(ref, img * WRONG_SCALE, mask)
    assert wrong - bias == pytest.approx((1 + bias) * (WRONG_SCALE - 1), rel=1e-6)
    # one reference half against the other: noise only, far below the 3-point margins
    for p in res["points"]:
        assert abs(p["reference_noise_bias"]) < 0.005
        assert p["reference_noise_flip"] < INDIRECT_FLIP_MAX / 3


def test_outputs_are_written(delta):
    out, res = delta
    doc = json.loads((out / "delta.json").read_text())
    assert len(doc["points"]) == 2 * len(LOOKS)
    assert doc["reference"]["spp"] == REF_SPP
    for name in res["pictures"]:
        assert (out / name).stat().st_size > 10_000
    from relight.render.bench import delta_report

    text = delta_report(doc)
    p = _point(res, "blue", "delta+indirect")
    assert f"{p['bias']:+.1%}" in text and f"{p['mean_flip']:.3f}" in text


def test_delta_bias_definition():
    ref = np.ones((2, 2, 3))
    img = ref * np.array([1.1, 1.0, 0.9])
    mask = np.array([[True, False], [True, True]])
    b, rgb = delta_bias(ref, img, mask)
    assert b == pytest.approx(0.0) and rgb == pytest.approx([0.1, 0.0, -0.1])
    with pytest.raises(ValueError, match="no pixel"):
        delta_bias(ref, img, np.zeros((2, 2), bool))


def test_bench_scenes_refuses_bad_delta_arguments_before_any_work(tmp_path, capsys):
    from relight.cli import main

    assert main(["bench-scenes", "--delta-only", "--delta-looks", "marble", "-q", "-o", str(tmp_path)]) == 1
    assert "unknown delta look 'marble'" in capsys.readouterr().err
    assert main(["bench-scenes", "--no-delta", "--delta-only", "-o", str(tmp_path)]) == 1
    assert "exclude each other" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
