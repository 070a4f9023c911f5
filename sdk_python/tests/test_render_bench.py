"""The compiled kernel and the benchmark harness (a smoke run: the benchmark itself asserts no
times; `relight bench` is run by hand, see relight/render/bench.py)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from relight.render import Renderer
from relight.render.bench import Plan, report, run_bench
from relight.synthetic import make_room

#: torch.compile fuses the kernel into one loop (FMA contraction, vectorised exp/log): measured
#: max relative difference to the eager kernel 3.1e-7 (24x32 room, 40 samples); 1e-5 is ~30x that
#: and still far below any shading difference.
COMPILED_REL = 1e-5


def test_compiled_kernel_matches_eager() -> None:
    d = make_room(width=24, height=32, ss_geometry=1, ss_uv=2, samples=40, page_size=4, rect_light=True)
    eager = Renderer(d, compile=False).render()
    r = Renderer(d, compile=True)
    comp = r.render()
    assert r.stats.compiled, "torch.compile must work on this platform (CPU inductor needs a C++ compiler)"
    np.testing.assert_allclose(comp, eager, rtol=COMPILED_REL, atol=1e-7)


def test_bench_smoke(tmp_path: Path) -> None:
    plan = Plan(name="test", device="cpu", compile=False, repeats=2, gt_samples=128, page_size=16,
                small_size=(16, 20), ss_levels=[1, 2], sample_counts=[16, 32], big_size=(24, 14), big_ss=2,
                big_cases=[("disc 16", 16, 0), ("all 16+32", 16, 32)],
                scaling=[("1x1 / 64 samples", 1, 64, [(12, 16), (24, 32), (48, 64)])], sharing=[(1, 2)])
    res = run_bench(plan, tmp_path, progress=False)
    for f in ("bench.json", "bench.csv", "bench.png"):
        assert (tmp_path / f).stat().st_size > 0
    data = json.loads((tmp_path / "bench.json").read_text())
    pts = data["points"]
    assert len(pts) == 3 + 4 + 2 + 2
    (sh,) = data["sharing"]
    assert (sh["ss_geometry"], sh["ss_uv"]) == (1, 2) and sh["speedup"] > 0
    shared = [p for p in pts if p["series"] == "sharing"]
    assert len(shared) == 2 and shared[0]["pairs"] == shared[1]["pairs"] > 0
    t51 = [p for p in pts if p["series"] == "table 5.1"]
    assert all(p["median_ms"] > 0 and p["psnr_db"] > 20 and p["full_ms_extrapolated"] >= p["median_ms"] for p in t51)
    assert all(10 < p["extra"]["psnr_db_vs_top_ss"] < 200 for p in t51)
    assert all(p["device_bytes"] > 0 and p["bundle_bytes"] > 0 and p["pairs"] > 0 for p in pts)
    fit = data["fits"]["1x1 / 64 samples"]
    assert len(fit["pixels"]) == 3 and fit["linear_b_ms_per_pixel"] > 0
    with open(tmp_path / "bench.csv") as f:
        assert len(list(csv.DictReader(f))) == len(pts)
    inp = oiio.ImageInput.open(str(tmp_path / "bench.png"))
    assert inp is not None and inp.spec().width > 100
    inp.close()
    text = report(res)
    assert "Table 5.1" in text and "Table 5.2" in text and "< 16.66" in text and "shared geometry work" in text
    inter = data["interactive"]
    assert inter["base colour change (no pair work)"]["recomputed"] == []
    assert inter["one-surface shininess change"]["recomputed"] == ["BackWall"]


def test_bench_refuses_a_bad_scenes_file(tmp_path: Path, capsys) -> None:
    from relight.cli import main

    bad = tmp_path / "scenes.json"
    bad.write_text('{"points": []}')
    assert main(["bench", "--quick", "--scenes", str(bad), "-o", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "not a result of relight bench-scenes" in err and str(bad) in err
    assert not (tmp_path / "out" / "bench.json").exists()
