"""``relight bench-estimators`` (relight_tools.estimator_bench): a tiny sweep of the real harness.

No timing is asserted (the benchmark is run by hand); what is checked: the Pareto fronts are the
non-dominated points by their definition, the equal-error times are the fastest points that reach
the error, the visibility figures are the bundle's, the outputs have their structure, and a second
run takes the references and bakes from the cache and measures the same errors.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from relight import open_bundle
from relight.visibility import dense_visibility
from relight_tools.accuracy import Setting
from relight_tools.estimator_bench import (ESTIMATORS, EstimatorPlan, Variant, pareto_front, pareto_front_reference,
                                           penumbra_mask, run_estimator_bench, time_at_error, visible_fraction)

SCENE = "bathroom-small-tiny"
GRID = {e: [(False, (1, 0)), (True, (1, 0))] for e in ESTIMATORS}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _plan() -> EstimatorPlan:
    return EstimatorPlan("test", SCENE, ("base",), [Setting(1, 1, "8"), Setting(1, 2, "16")], GRID,
                         (1, 1), [4, 40], [0], [Variant("analytic", True), Variant("mc", False)], {"base": 64},
                         repeats=1, max_timed_s=1.0, threads=("1", "default"))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench_estimators")
    cache = root / "cache"
    first = run_estimator_bench(_plan(), root / "a", cache, compile=False, progress=False)
    second = run_estimator_bench(_plan(), root / "b", cache, compile=False, progress=False)
    return root, first, second


def test_pareto_front_is_the_definition():
    rng = np.random.default_rng(5)
    for _ in range(300):
        n = int(rng.integers(0, 14))
        t = rng.integers(0, 6, n).astype(float).tolist()  # few values: many ties in time and error
        e = rng.integers(0, 6, n).astype(float).tolist()
        if n and rng.random() < 0.3:
            e[int(rng.integers(0, n))] = math.nan
        assert pareto_front(t, e) == pareto_front_reference(t, e)
        f = pareto_front(t, e)
        for target in set(x for x in e if math.isfinite(x)):
            j = time_at_error(t, e, target)
            assert j in f and e[j] <= target
            assert all(not (e[i] <= target and t[i] < t[j]) for i in range(n) if math.isfinite(e[i]))
        assert time_at_error(t, e, -1.0) is None


def test_visible_fraction_is_the_dense_visibility(runs):
    root, res, _ = runs
    path = next(p for p in (root / "cache" / "bakes").iterdir() if "_u1_40_" in p.name) / "bundle"
    b = open_bundle(path)
    man = b.manifest
    W, H = man.resolution
    s = man.ss_geometry
    frac = visible_fraction(b)
    for li, light in enumerate(man.lights):
        dense = dense_visibility(b.visibility(li), light.num_samples, (H * s, W * s), man.page_size)
        np.testing.assert_array_equal(frac[li], dense.mean(axis=-1))
    part = (frac > 0) & (frac < 1)
    assert part.any() and (frac == 1).any() and (frac == 0).any()
    np.testing.assert_array_equal(penumbra_mask(b), part.any(axis=0).reshape(H, s, W, s).any(axis=(1, 3)))


def test_outputs_and_structure(runs):
    root, res, _ = runs
    out = root / "a"
    doc = json.loads((out / "estimators.json").read_text())
    for name in ["estimators_bathroom-small-tiny.png", "estimators_samples_bathroom-small-tiny.png"] + doc["pictures"]:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, name
    assert doc["pictures"] == ["estimators_bathroom-small-tiny_base.png"]
    assert (out / "estimators.csv").read_text().count("\n") == 1 + len(doc["points"])
    assert "mc front" in (out / "estimators.txt").read_text()
    assert doc["dynamo_fallbacks"] == [] and doc["recompile_limit"] >= 8
    env = doc["environment"]
    assert len(env["load_avg_start"]) == 3 and len(env["load_avg_end"]) == 3 and isinstance(env["nice"], int)
    # "1" and "default" resolve to counts; one timing per distinct count
    assert set(doc["threads"]) == {"1", "default"} and doc["threads"]["1"] == 1
    counts = set(doc["threads"].values())
    pts = doc["points"]
    assert {p["threads"] for p in pts} == counts
    mc_full = [p for p in pts if p["estimator"] == "mc" and not p["prefilter"] and p["shading_rate"] == p["s"]]
    assert len(mc_full) == 2 * len(counts)  # the 1.0 estimator on both bakes, every thread count
    for p in pts:
        assert p["median_ms"] > 0 and len(p["times_ms"]) == len(p["cpu_ms"]) >= 1
        assert 0 < p["mean_flip"] < 1 and math.isfinite(p["psnr_db"]) and p["pairs"] > 0
        assert p["s"] % p["shading_rate"] == 0
    offered = set(doc["renderer_options"])
    if "estimator" in offered:
        assert any(p["estimator"] == "analytic" for p in pts)
    else:  # a checkout without the analytic estimator: its variants are listed, not failed
        assert any("analytic" in u["variant"] and "estimator" in u["reason"] for u in doc["unsupported"])
    # errors do not depend on the thread count
    by = {}
    for p in pts:
        by.setdefault((p["setting"], p["variant"], p["look"]), set()).add((p["psnr_db"], p["mean_flip"]))
    assert all(len(v) == 1 for v in by.values())


def test_fronts_are_pareto_fronts_of_the_measured_points(runs):
    _, res, _ = runs
    pts = res["points"]
    assert res["fronts"]
    for f in res["fronts"]:
        idx = [i for i, p in enumerate(pts) if (p["look"], p["threads"], p["estimator"]) == (f["look"], f["threads"], f["estimator"])]
        sign = 1.0 if f["metric"] == "mean_flip" else -1.0
        t = [pts[i]["median_ms"] for i in idx]
        e = [sign * pts[i][f["metric"]] for i in idx]
        assert f["points"] == [idx[j] for j in pareto_front_reference(t, e)]
        # no measured point of that estimator beats a front point in both time and error
        for i in f["points"]:
            assert not any(t[j] < pts[i]["median_ms"] and e[j] < sign * pts[i][f["metric"]] for j in range(len(idx)))


def test_ratios_are_times_at_equal_error(runs):
    _, res, _ = runs
    pts = res["points"]
    if not any(p["estimator"] == "analytic" for p in pts):
        assert res["ratios"] == [] and res["ratios_cpu_1_thread"] == []
        return
    assert res["ratios"] and res["ratios_cpu_1_thread"]
    for r in res["ratios"] + res["ratios_cpu_1_thread"]:
        if r["metric"] == "preview":
            continue
        sign = 1.0 if r["metric"] == "mean_flip" else -1.0
        for lv in r["levels"]:
            for est in ESTIMATORS:
                cand = [p[r["time_key"]] for p in pts if (p["look"], p["threads"], p["estimator"]) == (r["look"], r["threads"], est)
                        and sign * p[r["metric"]] <= sign * lv["error"]]
                assert lv[f"{est}_ms"] == (min(cand) if cand else None)
            if lv["ratio"] is not None:
                assert lv["ratio"] == pytest.approx(lv["mc_ms"] / lv["analytic_ms"])


def test_samples_sweep_reports_the_bundles_visibility(runs):
    root, res, _ = runs
    sw = res["samples_sweep"]
    assert sw["ss"] == [1, 1] and {r["samples"] for r in sw["rows"]} == {4, 40}
    for b in res["bakes"]:
        path = next(p for p in (root / "cache" / "bakes").iterdir()
                    if p.name.startswith(f"{SCENE}_{Setting(*_parse(b['setting'])).key}_s{b['seed']}_")) / "bundle"
        man = open_bundle(path).manifest
        words = [-(-l.num_samples // 32) for l in man.lights]
        pool = sum(man.mixed_pages.get(l.index, 0) * man.page_size ** 2 * 4 * w for l, w in zip(man.lights, words))
        assert b["visibility"]["pool"] == pool
        px, py = man.pages
        assert b["visibility"]["loaded"] == pool + px * py * 8 * len(man.lights)
        assert b["visibility"]["file"] > 0
    assert res["penumbra_pixels"] > 0
    for r in sw["rows"]:
        assert r["penumbra_flip"] is not None and r["pairs"] > 0
    (needed,) = sw["needed"]
    assert needed["mc_variant"] == "mc k=1"
    assert [row["mc_samples"] for row in needed["equal_penumbra_error"]] == [4, 40]
    for v, x in needed["plateau"].items():
        mean = needed["mean"][v]
        assert x["most_samples"] == 40 and x["at_most_samples"] == mean["40"]["penumbra_flip"]
        assert x["penumbra_flip"] <= (1 + needed["plateau_margin"]) * x["at_most_samples"]
        assert all(m["penumbra_flip"] > (1 + needed["plateau_margin"]) * x["at_most_samples"]
                   for n, m in mean.items() if int(n) < x["samples"])


def _parse(label: str) -> tuple[int, int, str]:
    ss, n = label.split(" SS, ")
    g, u = ss.split("/")
    return int(g.split("x")[0]), int(u.split("x")[0]), n


def test_second_run_uses_the_cache_and_measures_the_same(runs):
    _, first, second = runs
    assert not any(r["cached"] for r in first["reference"].values())
    assert all(r["cached"] for r in second["reference"].values())
    assert all(b["cached"] for b in second["bakes"]) and not any(b["cached"] for b in first["bakes"])
    key = lambda p: (p["setting"], p["variant"], p["look"], p["threads"])  # noqa: E731
    a = {key(p): (p["psnr_db"], p["mean_flip"]) for p in first["points"]}
    b = {key(p): (p["psnr_db"], p["mean_flip"]) for p in second["points"]}
    assert a == b


def test_cli_refuses_unknown_looks_and_thread_counts(tmp_path, capsys):
    from relight.cli import main

    assert main(["bench-estimators", "--plan", "quick", "--looks", "marble", "-q", "-o", str(tmp_path)]) == 1
    assert "unknown look 'marble'" in capsys.readouterr().err
    assert main(["bench-estimators", "--plan", "quick", "--threads", "1,lots", "-q", "-o", str(tmp_path)]) == 1
    assert "--threads='lots' is not a whole number" in capsys.readouterr().err
