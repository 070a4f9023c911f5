"""The torch renderer against Mitsuba ground truth on the baked demo scenes (issue 4, §2).

``relight bench-scenes`` (relight_tools.accuracy) bakes a demo scene, renders a Look with
relight.render.Renderer in ``direct`` mode and compares it with Mitsuba's direct-light path tracing of
the same scene and Look (the relight BSDF). The thresholds below are the measured figures of this
machine's run less a margin; each is checked to be resolvable (the reference's own noise is well
below it) and discriminating (a 3% error in the renderer's output fails it).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from relight import open_bundle
from relight.render import Renderer
from relight_tools.accuracy import Setting, interior_mask, masked_metrics, run_scene_bench
from relight_tools.compare import read_rgb_exr

SMALL = "bathroom-small-tiny"
BIG = "bathroom-big-tiny"
COARSE, MEDIUM, FINE = Setting(1, 1, "64"), Setting(2, 4, "64"), Setting(4, 8, "256")
BIG_SETTING = Setting(2, 4, "32,Window=256")
#: Reference spp: small scene 61 dB of own noise at 4096 (bench-scenes), 2048 here gives 58 dB,
#: 3 dB above FINE's error; the big scene's 7 emitters need more (47.6 dB at 16384 spp).
REF_SPP = {SMALL: 2048, BIG: 16384}

#: Lower bounds of PSNR (dB) on interior pixels, per (look, setting). Measured by this test on the
#: 2-core Xeon (its seeds are fixed, so the figures repeat): base 47.0 (MEDIUM) and 55.6 (FINE),
#: hexagon tiles 45.8 and 54.2; reference noise 58 dB. Bounds: measured - 2 dB, FINE - 3 dB (its
#: error is within 3 dB of the reference's noise). A 3% scale error alone gives ~34 dB.
PSNR_MIN = {("base", MEDIUM): 45.0, ("hexagon", MEDIUM): 43.8, ("base", FINE): 52.5, ("hexagon", FINE): 51.0}
#: Upper bound of mean HDR-FLIP on interior pixels at FINE: measured 0.0040 (base), 0.0042
#: (hexagon); bound 1.5x the larger.
FLIP_MAX_FINE = 0.0063
#: Big scene (window rect light at 256 samples + 6 discs at 32) at BIG_SETTING: measured 46.6 dB
#: (base) and 45.5 dB (hexagon) with 47.6 dB of reference noise at 16384 spp; bound: 45.5 - 2.
PSNR_MIN_BIG = 43.5
#: Supersampling must buy accuracy: each step COARSE -> MEDIUM -> FINE gains at least this much
#: (measured gains 8 to 17 dB; the tile normal maps alias at 1x1).
MIN_SS_GAIN_DB = 4.0
#: The check against a deliberately wrong image: the renderer's output scaled by this factor.
WRONG_SCALE = 1.03


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_scenes")
    res = run_scene_bench(out, [SMALL, BIG], {SMALL: [COARSE, MEDIUM, FINE], BIG: [BIG_SETTING]},
                          looks=("base", "hexagon"), ref_spp=REF_SPP, repeats=1, progress=False)
    return out, res


def _point(res: dict, scene: str, look: str, st: Setting) -> dict:
    return next(p for p in res["points"] if p["scene"] == scene and p["look"] == look and p["setting"] == st.label)


@pytest.mark.parametrize("look", ["base", "hexagon"])
def test_renderer_agrees_with_mitsuba(sweep, look, record_property):
    _, res = sweep
    for st in (MEDIUM, FINE):
        p = _point(res, SMALL, look, st)
        record_property(f"psnr_{st.key}", p["psnr_db"])
        print(f"\n{SMALL} {look} {st.label}: PSNR {p['psnr_db']:.2f} dB (corrected {p['psnr_corrected_db']:.2f}), "
              f"FLIP {p['mean_flip']:.4f}, reference noise {p['reference_noise_psnr_db']:.1f} dB")
        assert p["psnr_db"] >= PSNR_MIN[(look, st)]
        # resolvable: the reference's own noise is far below the bound
        assert p["reference_noise_psnr_db"] >= PSNR_MIN[(look, st)] + 3.0
    assert _point(res, SMALL, look, FINE)["mean_flip"] <= FLIP_MAX_FINE


def test_big_scene_with_window_and_discs_agrees(sweep):
    _, res = sweep
    for look in ("base", "hexagon"):
        p = _point(res, BIG, look, BIG_SETTING)
        print(f"\n{BIG} {look}: PSNR {p['psnr_db']:.2f} dB, FLIP {p['mean_flip']:.4f}, "
              f"reference noise {p['reference_noise_psnr_db']:.1f} dB, samples {p['samples']}")
        assert sorted(p["samples"]) == [32] * 6 + [256]
        assert p["psnr_db"] >= PSNR_MIN_BIG
        assert p["reference_noise_psnr_db"] >= PSNR_MIN_BIG + 3.0


@pytest.mark.parametrize("look", ["base", "hexagon"])
def test_error_falls_with_supersampling(sweep, look):
    _, res = sweep
    ps = [_point(res, SMALL, look, st) for st in (COARSE, MEDIUM, FINE)]
    gains = np.diff([p["psnr_db"] for p in ps])
    assert (gains >= MIN_SS_GAIN_DB).all(), gains
    flips = [p["mean_flip"] for p in ps]
    assert flips[0] > flips[1] > flips[2]
    assert ps[0]["median_ms"] < ps[2]["median_ms"] and ps[0]["pairs"] < ps[1]["pairs"] < ps[2]["pairs"]


def test_the_bound_detects_a_three_percent_error(sweep):
    """Re-measure FINE from the files bench-scenes left (bundle, reference EXR): the same figure,
    and a 3% brighter image fails the bound."""
    out, res = sweep
    work = out / "scenes_work" / SMALL
    ref = read_rgb_exr(work / "reference_base.exr").astype(np.float64)
    mask = np.logical_and.reduce([interior_mask(open_bundle(work / st.key)) for st in (COARSE, MEDIUM, FINE)])
    img = Renderer(work / FINE.key, "cpu").render(None, "direct")
    good, _ = masked_metrics(ref, img, mask)
    # the EXR stores the reference in float32: the figure agrees to well under 0.1 dB
    assert math.isclose(good["psnr_db"], _point(res, SMALL, "base", FINE)["psnr_db"], abs_tol=0.1)
    bad, _ = masked_metrics(ref, img * WRONG_SCALE, mask)
    assert bad["psnr_db"] < PSNR_MIN[("base", FINE)] - 10.0
    assert bad["mean_flip"] > good["mean_flip"]


def test_outputs_are_written(sweep):
    out, res = sweep
    doc = json.loads((out / "scenes.json").read_text())
    assert len(doc["points"]) == 2 * 3 + 2 * 1
    assert (out / "scenes.csv").read_text().count("\n") == 1 + len(doc["points"])
    for name in ["scenes.png"] + res["pictures"]:
        assert (out / name).stat().st_size > 10_000
    assert doc["reference"]["spp"] == REF_SPP


def test_masked_metrics_reject_an_empty_mask():
    a = np.ones((4, 4, 3))
    with pytest.raises(ValueError, match="no interior pixel"):
        masked_metrics(a, a, np.zeros((4, 4), bool))


def test_bench_report_includes_the_scenes(sweep):
    """`relight bench --scenes scenes.json` appends this table (relight.render.bench.scenes_report)."""
    from relight.render.bench import scenes_report

    out, res = sweep
    text = scenes_report(json.loads((out / "scenes.json").read_text()))
    for scene in (SMALL, BIG):
        assert scene in text
    p = _point(res, SMALL, "hexagon", FINE)
    row = next(l for l in text.splitlines() if l.startswith(FINE.label) and f"{p['psnr_db']:.2f}" in l)
    assert f"{p['mean_flip']:.4f}" in row


def test_bench_scenes_refuses_unknown_scenes_and_looks(tmp_path, capsys):
    from relight.cli import main

    assert main(["bench-scenes", "--scenes", "kitchen", "-o", str(tmp_path)]) == 1
    assert "unknown scene 'kitchen'" in capsys.readouterr().err
    assert main(["bench-scenes", "--quick", "--scenes", SMALL, "--looks", "marble", "-q", "-o", str(tmp_path)]) == 1
    assert "unknown look 'marble'" in capsys.readouterr().err
