"""Writes that fail say so and leave nothing that looks valid (issue 11 §3), and every bad CLI
invocation is one clear line naming the argument, never a traceback (§4).

The full disk is real: a 1 MiB tmpfs mounted by the test (root only; skipped otherwise), filled
to the last page. The kills are real SIGKILLs of a ``relight pack`` subprocess, at hooks inside the
write and at delays after its temporary file appeared.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

import relight
from relight.cli import main
from relight.files import PARTIAL_PREFIX, OutputError, atomic_output, sweep_stale, write_bytes
from relight.synthetic import make_room

#: Free space left on the filled tmpfs: none. tmpfs allocates whole 4 KiB pages, and the smallest
#: output below (the PNG of the 12x16 room, ~600 bytes) fits in one, so any free page would let it
#: through; creating the (empty) temporary folders needs no page, so every writer gets to write.
_LEFT_BYTES = 0


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    d = make_room(width=12, height=16, ss_geometry=1, ss_uv=2, samples=16, page_size=4, rect_light=True)
    return relight.write_bundle(tmp_path_factory.mktemp("writes") / "room", d)


def _mount(path: Path, options: str) -> None:
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")


def _umount(path: Path) -> None:
    subprocess.run(["umount", str(path)], check=True)


@pytest.fixture
def small_fs(tmp_path: Path):
    """A real 1 MiB file system (tmpfs), empty."""
    d = tmp_path / "small"
    _mount(d, "size=1m")
    yield d
    _umount(d)


def _fill(fs: Path, leave: int = _LEFT_BYTES) -> None:
    st = os.statvfs(fs)
    free = st.f_bavail * st.f_frsize
    with open(fs / "fill", "ab") as f:
        f.write(b"\0" * max(0, free - leave))


def _listing(d: Path) -> set[str]:
    return set(os.listdir(d))


@pytest.fixture
def read_only(tmp_path: Path):
    """A folder in which nothing can be created: a read-only tmpfs as root, mode 0555 otherwise."""
    d = tmp_path / "ro"
    if os.geteuid() == 0:
        _mount(d, "ro,size=64k")
        yield d
        _umount(d)
    else:
        d.mkdir()
        d.chmod(0o555)
        yield d
        d.chmod(0o755)


# ------------------------------------------------------------------------------------------------
# a full disk


def test_pack_onto_a_full_disk_fails_and_keeps_the_good_file(room: Path, small_fs: Path, capsys) -> None:
    good = small_fs / "room.usdz"
    assert main(["pack", str(room), "-o", str(good)]) == 0
    before = good.read_bytes()
    _fill(small_fs)
    assert main(["pack", str(room), "-o", str(good)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "-o" in err[0] and "disk is full" in err[0], err
    assert good.read_bytes() == before  # never replaced by a bad one
    assert _listing(small_fs) == {"room.usdz", "fill"}  # no temporary file left
    new = small_fs / "new.usdz"
    with pytest.raises(OutputError):
        relight.pack(room, new)
    assert not new.exists() and _listing(small_fs) == {"room.usdz", "fill"}


@pytest.mark.parametrize("name", ["x.png", "x.exr"])
def test_render_onto_a_full_disk_fails_with_one_line_and_no_file(room: Path, small_fs: Path, name: str) -> None:
    _fill(small_fs)
    r = subprocess.run([sys.executable, "-m", "relight.cli", "render", str(room), "-o", str(small_fs / name)],
                       capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1, r.stderr
    assert len(lines) == 1 and "Traceback" not in r.stderr and f"-o {small_fs / name}" in lines[0], r.stderr
    assert _listing(small_fs) == {"fill"}


def test_every_writer_of_the_sdk_fails_cleanly_on_a_full_disk(room: Path, small_fs: Path) -> None:
    from relight.exrio import write_exr
    from relight.imageio import write_png

    _fill(small_fs)
    rng = np.random.default_rng(0)
    noise8 = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    writers = {
        "png": lambda: write_png(small_fs / "a.png", noise8),
        "exr": lambda: write_exr(small_fs / "a.exr", {"Y": rng.random((64, 64), dtype=np.float32)}),
        "bytes": lambda: write_bytes(small_fs / "a.bin", os.urandom(3 * 4096)),
        "bundle": lambda: relight.write_bundle(small_fs / "bundle", make_room(width=12, height=16, ss_geometry=1,
                                                                                ss_uv=2, samples=16, page_size=4)),
    }
    for name, write in writers.items():
        with pytest.raises(OutputError) as e:
            write()
        assert "disk is full" in str(e.value), (name, str(e.value))
        assert _listing(small_fs) == {"fill"}, name


def test_a_bundle_replaced_on_a_full_disk_stays_the_old_one(small_fs: Path) -> None:
    data = make_room(width=12, height=16, ss_geometry=1, ss_uv=2, samples=16, page_size=4)
    b = relight.write_bundle(small_fs / "b", data)
    files = {p.relative_to(b): p.read_bytes() for p in b.rglob("*") if p.is_file()}
    _fill(small_fs)
    with pytest.raises(OutputError):
        relight.write_bundle(b, data, overwrite=True)
    assert {p.relative_to(b): p.read_bytes() for p in b.rglob("*") if p.is_file()} == files
    assert _listing(small_fs) == {"b", "fill"}
    assert relight.validate(b).ok


def test_write_bundle_replaces_an_existing_bundle_whole(tmp_path: Path) -> None:
    one = make_room(width=12, height=16, ss_geometry=1, ss_uv=2, samples=16, page_size=4)
    two = make_room(width=8, height=8, ss_geometry=1, ss_uv=2, samples=4, page_size=4)
    b = relight.write_bundle(tmp_path / "b", one)
    (b / "stray.txt").write_text("from the old bundle")
    relight.write_bundle(b, two, overwrite=True)
    assert not (b / "stray.txt").exists() and relight.open_bundle(b).manifest.width == 8
    assert _listing(tmp_path) == {"b"}


# ------------------------------------------------------------------------------------------------
# kills: a real SIGKILL at hooks inside the write, and at delays after the write began

_DRIVER = r"""
import os, signal, sys
import relight.files as fl
import relight.package as pk

point = sys.argv[3]

def die(*a, **k):
    os.kill(os.getpid(), signal.SIGKILL)

if point == "mid-write":  # after the first member: usd-core's own zip temporary exists
    real = pk.Sdf

    class Writer:
        def __init__(self, w):
            self.w, self.n = w, 0
        def AddFile(self, *a):
            self.n += 1
            if self.n == 2:
                die()
            return self.w.AddFile(*a)
        def Save(self):
            return self.w.Save()

    class Zip:
        @staticmethod
        def CreateNew(p):
            return Writer(real.ZipFileWriter.CreateNew(p))

    class Sdf:
        ZipFileWriter = Zip

    pk.Sdf = Sdf
elif point == "before-sync":
    fl._fsync_tree = die
elif point == "before-rename":
    fl.os.replace = die
elif point == "after-rename":
    real_replace = os.replace
    def replace_then_die(a, b):
        real_replace(a, b)
        die()
    fl.os.replace = replace_then_die
pk.pack(sys.argv[1], sys.argv[2])
"""

_KILL_POINTS = ["mid-write", "before-sync", "before-rename", "after-rename"]


def _check_after_kill(room: Path, out: Path, before: bytes) -> None:
    """The destination is the old good file or a complete new one; then one more pack removes the
    killed pack's temporary folder and leaves exactly the destination."""
    now = out.read_bytes()
    if now != before:
        with zipfile.ZipFile(out) as z:
            assert z.testzip() is None
        assert relight.validate(out).ok
    relight.pack(room, out)
    assert _listing(out.parent) == {out.name}


@pytest.mark.parametrize("point", _KILL_POINTS)
def test_a_pack_killed_inside_the_write_leaves_nothing_that_lasts(room: Path, tmp_path: Path, point: str) -> None:
    out = tmp_path / "out" / "room.usdz"
    relight.pack(room, out)
    before = out.read_bytes()
    r = subprocess.run([sys.executable, "-c", _DRIVER, str(room), str(out), point], capture_output=True, text=True)
    assert r.returncode == -signal.SIGKILL, r.stderr
    left = _listing(out.parent) - {out.name}
    if point != "after-rename":
        assert len(left) == 1 and left.pop().startswith(PARTIAL_PREFIX)  # the killed pack's folder
    _check_after_kill(room, out, before)


def _writing(folder: Path) -> bool:
    """A pack's temporary folder in ``folder`` holds something: the archive is being written."""
    try:
        return any(e.name.startswith(PARTIAL_PREFIX) and any(os.scandir(e.path)) for e in os.scandir(folder))
    except OSError:  # the folder went away between the two scans
        return False


#: How long the test waits for a ``relight pack`` subprocess to start writing: it imports the CLI's
#: plugins (torch among them) and validates the bundle first, ~10 s on a busy 2-core machine.
_START_TIMEOUT_S = 120.0


@pytest.mark.parametrize("delay_s", [0.0, 0.002, 0.01, 0.05])
def test_a_pack_killed_while_writing_leaves_nothing_that_lasts(room: Path, tmp_path: Path, delay_s: float) -> None:
    """SIGKILL ``delay_s`` after the archive's temporary file appears (or at the end, if it finished)."""
    out = tmp_path / "out" / "room.usdz"
    relight.pack(room, out)
    before = out.read_bytes()
    p = subprocess.Popen([sys.executable, "-m", "relight.cli", "pack", str(room), "-o", str(out)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t_end = time.monotonic() + _START_TIMEOUT_S
    while p.poll() is None and not _writing(out.parent) and time.monotonic() < t_end:
        time.sleep(0.0005)
    time.sleep(delay_s)
    p.send_signal(signal.SIGKILL)
    p.wait()
    _check_after_kill(room, out, before)


def test_the_sweep_keeps_what_live_writers_and_other_programs_own(tmp_path: Path) -> None:
    (tmp_path / ".keep.partial").mkdir()
    (tmp_path / f"{PARTIAL_PREFIX}999999999.otherhost.abcd").mkdir()  # another host, recent: kept
    with atomic_output(tmp_path / "x.bin") as tmp:
        tmp.write_bytes(b"x")
        assert sweep_stale(tmp_path) == []  # our own temporary folder is alive
    assert _listing(tmp_path) == {".keep.partial", f"{PARTIAL_PREFIX}999999999.otherhost.abcd", "x.bin"}


# ------------------------------------------------------------------------------------------------
# bad CLI invocations: exit != 0, one line on stderr naming the argument, no traceback, no output


def _bad_invocations(room: Path, tmp: Path, ro: Path) -> list[tuple[str, list[str], str, Path | None]]:
    """(id, argv, the argument the message must name, the path that must not exist after)."""
    (tmp / "plain").write_text("a file")
    (tmp / "folder").mkdir(exist_ok=True)
    (tmp / "look_dir").mkdir(exist_ok=True)
    ok_png = str(tmp / "ok.png")
    cases = [
        ("render-read-only", ["render", str(room), "-o", str(ro / "x.png")], "-o", ro / "x.png"),
        ("pack-read-only", ["pack", str(room), "-o", str(ro / "x.usdz")], "-o", ro / "x.usdz"),
        ("render-proc", ["render", str(room), "-o", "/proc/relight-x.png"], "-o", Path("/proc/relight-x.png")),
        ("render-device-tpu", ["render", str(room), "--device", "tpu", "-o", ok_png], "--device", Path(ok_png)),
        ("render-device-empty", ["render", str(room), "--device=", "-o", ok_png], "--device", Path(ok_png)),
        ("render-look-dir", ["render", str(room), "--look", str(tmp / "look_dir"), "-o", ok_png], "--look",
         Path(ok_png)),
        ("render-exposure-huge", ["render", str(room), "--exposure", "1e6", "-o", ok_png], "--exposure",
         Path(ok_png)),
        ("pack-existing-folder", ["pack", str(room), "-o", str(tmp / "folder")], "-o", tmp / "folder" / "out.usdz"),
        ("pack-parent-is-file", ["pack", str(room), "-o", str(tmp / "plain" / "x.usdz")], "-o", None),
        ("render-parent-is-file", ["render", str(room), "-o", str(tmp / "plain" / "sub" / "x.png")], "-o", None),
    ]
    try:
        import onnx  # noqa: F401

        cases.append(("export-onnx-read-only", ["export-onnx", "-o", str(ro / "x.onnx")], "-o", ro / "x.onnx"))
        cases.append(("export-onnx-parent-is-file", ["export-onnx", "-o", str(tmp / "plain" / "x.onnx")], "-o",
                      None))
    except ImportError:
        pass
    try:
        import relight_tools.mapgen  # noqa: F401

        cases.append(("maps-read-only", ["maps", "-o", str(ro / "maps"), "--size", "16", "--kind", "tiles"], "-o",
                      ro / "maps"))
        cases.append(("maps-onto-a-file", ["maps", "-o", str(tmp / "plain"), "--size", "16"], "-o", None))
    except ImportError:
        pass
    return cases


_CASE_IDS = ["render-read-only", "pack-read-only", "render-proc", "render-device-tpu", "render-device-empty",
             "render-look-dir", "render-exposure-huge", "pack-existing-folder", "pack-parent-is-file",
             "render-parent-is-file", "export-onnx-read-only", "export-onnx-parent-is-file", "maps-read-only",
             "maps-onto-a-file"]


@pytest.mark.parametrize("case_id", _CASE_IDS)
def test_a_bad_invocation_is_one_clear_line(room: Path, tmp_path: Path, read_only: Path, case_id: str,
                                            capsys) -> None:
    cases = {c[0]: c[1:] for c in _bad_invocations(room, tmp_path, read_only)}
    if case_id not in cases:
        pytest.skip(f"{case_id}: the command's optional part is not installed")
    argv, arg, must_not_exist = cases[case_id]
    before_ro = _listing(read_only)
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's own errors
        rc = e.code
    err = capsys.readouterr().err
    lines = [t for t in err.splitlines() if t.strip()]
    assert rc not in (0, None), err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"{arg} " in lines[0] or f"argument {arg}" in lines[0], lines[0]
    assert lines[0].startswith(f"relight {argv[0]}: "), lines[0]
    if must_not_exist is not None:
        assert not must_not_exist.exists()
    assert _listing(read_only) == before_ro
    assert not any(n.startswith(PARTIAL_PREFIX) for n in _listing(tmp_path))


def test_the_renderer_api_refuses_a_bad_device_and_a_look_folder(room: Path, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from relight.render import Renderer

    for device in ("tpu", "", "cuda:x"):
        with pytest.raises(ValueError, match="is not supported; use 'cpu' or 'cuda'"):
            Renderer(room, device=device)
    with pytest.raises(relight.RelightError) as e:
        Renderer(room).render(str(tmp_path), "direct")
    assert e.value.code == "RB-LOOK-001"
