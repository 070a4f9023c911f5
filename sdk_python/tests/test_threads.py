"""Thread counts of the CPU renderers (relight.threads; issue 11 §6): the choice, its application
inside a render (torch, onnxruntime), the environment variable and ``--threads`` with their errors,
passive waiting, and a smoke run of ``relight bench-contention`` (structure only, no times)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import relight
from relight import threads as th
from relight.cli import main
from relight.render import Renderer
from relight.render import renderer as renderer_mod
from relight.synthetic import make_room

BAD_COUNTS = ["0", "-1", "abc", "1.5", "", " ", str(th.MAX_THREADS + 1), "2x"]


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    d = make_room(width=12, height=16, ss_geometry=1, ss_uv=2, samples=16, page_size=4)
    return relight.write_bundle(tmp_path_factory.mktemp("threads") / "room", d)


@pytest.fixture(autouse=True)
def _no_env(monkeypatch) -> None:
    monkeypatch.delenv(th.THREADS_ENV, raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)


# ------------------------------------------------------------------------------------ the choice
def test_parse_accepts_whole_numbers_in_range() -> None:
    assert th.parse_threads(1) == 1
    assert th.parse_threads(" 3 ") == 3
    assert th.parse_threads(str(th.MAX_THREADS)) == th.MAX_THREADS


@pytest.mark.parametrize("bad", BAD_COUNTS + [0, -2, True, 2.0, None])
def test_parse_refuses_bad_counts_naming_the_source(bad) -> None:
    with pytest.raises(ValueError, match=r"^SOURCE=.*whole number of threads from 1 to 1024"):
        th.parse_threads(bad, "SOURCE")


def test_default_is_the_usable_cores_less_the_reserve_capped(monkeypatch) -> None:
    n = th.default_threads()
    assert 1 <= n <= th.MAX_DEFAULT_THREADS
    assert n <= len(os.sched_getaffinity(0))
    monkeypatch.setattr(th, "_physical_cores", lambda cpus: 64)
    monkeypatch.setattr(th, "_cgroup_quota", lambda: None)
    assert th.usable_cpus() == 64 and th.default_threads() == th.MAX_DEFAULT_THREADS
    monkeypatch.setattr(th, "_cgroup_quota", lambda: 3)  # a container granted 3 CPUs
    assert th.usable_cpus() == 3 and th.default_threads() == 3 - th.RESERVED_CORES
    monkeypatch.setattr(th, "_cgroup_quota", lambda: 1)  # never below one thread
    assert th.default_threads() == 1


def test_explicit_beats_env_beats_default(monkeypatch) -> None:
    assert th.choose_threads() == th.default_threads()
    monkeypatch.setenv(th.THREADS_ENV, "3")
    assert th.choose_threads() == 3
    assert th.choose_threads(5) == 5
    monkeypatch.setenv(th.THREADS_ENV, "")  # empty = unset
    assert th.choose_threads() == th.default_threads()


def test_omp_num_threads_is_honoured_after_relights_variable(monkeypatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "3,1")  # OpenMP: one count per nesting level; the first applies
    assert th.choose_threads() == 3
    monkeypatch.setenv(th.THREADS_ENV, "2")
    assert th.choose_threads() == 2
    monkeypatch.delenv(th.THREADS_ENV)
    monkeypatch.setenv("OMP_NUM_THREADS", "junk")  # not relight's variable: ignored, not refused
    assert th.choose_threads() == th.default_threads()


@pytest.mark.parametrize("bad", [b for b in BAD_COUNTS if b.strip()])
def test_a_bad_env_value_is_refused_by_name(monkeypatch, bad) -> None:
    monkeypatch.setenv(th.THREADS_ENV, bad)
    with pytest.raises(ValueError, match=rf"^{th.THREADS_ENV}="):
        th.choose_threads()


# ------------------------------------------------------------------------------ torch renderer
def _threads_seen_in_render(r: Renderer, monkeypatch) -> list[int]:
    seen: list[int] = []
    orig = renderer_mod.Renderer._direct

    def spy(self, *a, **k):
        seen.append(torch.get_num_threads())
        return orig(self, *a, **k)

    monkeypatch.setattr(renderer_mod.Renderer, "_direct", spy)
    r.render(mode="delta")
    return seen


def test_the_renderer_applies_its_count_and_restores_the_callers(room: Path, monkeypatch) -> None:
    before = torch.get_num_threads()
    want = 3 if before != 3 else 2
    r = Renderer(room, threads=want)
    assert r.threads == want
    seen = _threads_seen_in_render(r, monkeypatch)
    assert seen and set(seen) == {want}
    assert r.stats.threads == want
    assert torch.get_num_threads() == before


def test_the_renderer_reads_the_env_variable(room: Path, monkeypatch) -> None:
    monkeypatch.setenv(th.THREADS_ENV, "1")
    r = Renderer(room)
    assert r.threads == 1
    assert set(_threads_seen_in_render(r, monkeypatch)) == {1}


@pytest.mark.parametrize("bad", [0, -1, "many", True])
def test_the_renderer_refuses_a_bad_count(room: Path, bad) -> None:
    with pytest.raises(ValueError, match=r"^threads="):
        Renderer(room, threads=bad)


# -------------------------------------------------------------------------------- onnxruntime
def test_onnx_session_options_carry_the_count_and_no_spinning(room: Path, monkeypatch) -> None:
    pytest.importorskip("onnxruntime", reason="onnxruntime is not installed (pip install 'relight[onnx]')")
    from relight.onnx.runtime import OnnxRenderer

    ro = OnnxRenderer(room, threads=1)
    so = ro.session.get_session_options()
    assert ro.threads == 1 and so.intra_op_num_threads == 1 and so.inter_op_num_threads == 1
    assert so.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert so.get_session_config_entry("session.inter_op.allow_spinning") == "0"
    monkeypatch.setenv(th.THREADS_ENV, "2")
    ro2 = OnnxRenderer(room, spinning=True)
    so2 = ro2.session.get_session_options()
    assert so2.intra_op_num_threads == 2
    assert so2.get_session_config_entry("session.intra_op.allow_spinning") == "1"
    with pytest.raises(ValueError, match=r"^threads="):
        OnnxRenderer(room, threads=0)


def test_onnx_default_reserves_no_core(room: Path, monkeypatch) -> None:
    pytest.importorskip("onnxruntime", reason="onnxruntime is not installed (pip install 'relight[onnx]')")
    from relight.onnx.runtime import session_options

    for var in (th.THREADS_ENV, "OMP_NUM_THREADS"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(th, "_physical_cores", lambda cpus: 4)
    monkeypatch.setattr(th, "_cgroup_quota", lambda: None)
    assert th.choose_threads() == 4 - th.RESERVED_CORES
    assert session_options().intra_op_num_threads == 4 - th.ONNX_RESERVED_CORES


# ------------------------------------------------------------------------------------------ CLI
@pytest.mark.parametrize("backend", ["torch", "onnx"])
def test_render_threads_flag(room: Path, tmp_path: Path, capsys, backend: str) -> None:
    if backend == "onnx":
        pytest.importorskip("onnxruntime", reason="onnxruntime is not installed (pip install 'relight[onnx]')")
    out = tmp_path / "a.exr"
    assert main(["render", str(room), "--backend", backend, "--threads", "1", "-o", str(out)]) == 0
    assert out.exists()
    assert ", 1 threads)" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["0", "-3", "abc", "1.5", "99999"])
def test_render_refuses_a_bad_threads_flag(room: Path, tmp_path: Path, capsys, bad: str) -> None:
    out = tmp_path / "a.exr"
    with pytest.raises(SystemExit) as e:
        main(["render", str(room), f"--threads={bad}", "-o", str(out)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "argument --threads: --threads=" in err and "whole number of threads from 1 to 1024" in err
    assert "Traceback" not in err and not out.exists()


def test_render_refuses_a_bad_env_value_in_one_line(room: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setenv(th.THREADS_ENV, "lots")
    out = tmp_path / "a.exr"
    assert main(["render", str(room), "-o", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and th.THREADS_ENV + "='lots'" in err[0]
    assert not out.exists()


# ------------------------------------------------------------------------------ passive waiting
def _policy_in_child(code: str, **env: str) -> str:
    e = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    e.update(env)
    out = subprocess.run([sys.executable, "-c", code + "; import os; print(os.environ.get('OMP_WAIT_POLICY'))"],
                         env=e, capture_output=True, text=True, timeout=120, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_relight_render_asks_for_passive_waiting_unless_told_otherwise() -> None:
    assert _policy_in_child("import relight.render") == "PASSIVE"
    assert _policy_in_child("import relight.render", OMP_WAIT_POLICY="active") == "active"  # the user's choice wins
    assert _policy_in_child("import torch, relight.render") == "None"  # too late: GNU OpenMP already read it


# -------------------------------------------------------------------------------- the benchmark
def test_contention_bench_smoke(tmp_path: Path) -> None:
    from relight.render.contention import run_contention

    d = make_room(width=8, height=8, samples=8, page_size=4)
    bundle = relight.write_bundle(tmp_path / "b", d)
    res = run_contention(bundle, tmp_path / "out", configs=("1",), load_procs=1, repeats=1,
                         timeout=120.0, progress=False)
    for f in ("contention.json", "contention.txt", "contention.png"):
        assert (tmp_path / "out" / f).stat().st_size > 0
    data = json.loads((tmp_path / "out" / "contention.json").read_text())
    assert data["mode"] == "delta" and data["load"] == "busy" and data["load_procs"] == 1
    assert [(m["config"], m["load"]) for m in data["measurements"]] == [("1", None), ("1", "busy")]
    for m in data["measurements"]:
        assert m["error"] is None and len(m["seconds"]) == 1 and m["wait_policy"] == "passive"
    (row,) = data["summary"]
    assert row["config"] == "1" and row["threads"] == 1 and row["wait_policy"] == "passive"
    assert row["ratio"] == pytest.approx(row["loaded_s"] / row["idle_s"])
    assert row["ratio_to_best_idle"] == pytest.approx(row["ratio"])  # the only configuration is the best
    assert "loaded/idle" in (tmp_path / "out" / "contention.txt").read_text()
    assert res["summary"] == data["summary"]


def test_contention_bench_refuses_bad_arguments(capsys) -> None:
    for argv in (["--configs", "stock,0"], ["--configs", ","], ["--repeats", "0"], ["--timeout", "-1"]):
        with pytest.raises(SystemExit) as e:
            main(["bench-contention", *argv])
        assert e.value.code == 2
    assert "Traceback" not in capsys.readouterr().err
