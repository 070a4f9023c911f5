"""Round trips, interoperability with plain pxr / OpenEXR / OpenImageIO, packaging, atomic writes,
versioning vectors, the registry <-> spec link and the CLI."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import OpenEXR
import OpenImageIO as oiio
import pytest
from pxr import Usd, UsdValidation
from pxr.UsdUtils.complianceChecker import ComplianceChecker

import relight
from relight.codes import RULES, render_rules_markdown
from relight.visibility import PageBuilder, build_light_visibility, dense_visibility, pack_bits, unpack_bits

from minimal import minimal_bundle_data
from mutate import edit_text

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def data():
    return minimal_bundle_data()


@pytest.fixture(scope="module")
def written(data, tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("rt") / "bundle"
    relight.write_bundle(p, data)
    return p


def _assert_same(b: relight.Bundle, d) -> None:
    m = b.manifest
    assert m.resolution == d.resolution and m.ss_geometry == d.ss_geometry and m.ss_uv == d.ss_uv
    assert m.page_size == d.page_size and m.precision == d.precision
    np.testing.assert_array_equal(m.camera.transform, d.camera.transform)
    for la, lb in zip(m.lights, d.lights):
        assert (la.name, la.shape, la.index, la.normalize) == (lb.name, lb.shape, lb.index, lb.normalize)
        np.testing.assert_array_equal(la.samples, lb.samples)
        np.testing.assert_array_equal(la.transform, lb.transform)
        assert np.float32(la.radius) == np.float32(lb.radius) and np.float32(la.intensity) == np.float32(lb.intensity)
    assert [(s.name, s.surface_id) for s in m.surfaces] == [(s.name, s.surface_id) for s in d.surfaces]
    g = b.geometry()
    np.testing.assert_array_equal(g.P, d.geometry.P.astype(np.float32))
    np.testing.assert_array_equal(g.N, d.geometry.N.astype(np.float16).astype(np.float32))
    np.testing.assert_array_equal(g.T, d.geometry.T.astype(np.float16).astype(np.float32))
    np.testing.assert_array_equal(g.surface_id, d.geometry.surface_id)
    u = b.uv()
    np.testing.assert_array_equal(u.uv, d.uv.uv)
    np.testing.assert_array_equal(u.surface_id, d.uv.surface_id)
    for l, v in zip(m.lights, d.visibility):
        got = b.visibility(l.index)
        np.testing.assert_array_equal(got.page_class, v.page_class)
        np.testing.assert_array_equal(got.page_index, v.page_index)
        np.testing.assert_array_equal(got.pool, v.pool)
    np.testing.assert_array_equal(b.beauty(), d.beauty)
    assert b.base_look == d.base_look


def test_round_trip_is_exact(written: Path, data) -> None:
    _assert_same(relight.open_bundle(written), data)


def test_usdz_round_trip_and_alignment(written: Path, data, tmp_path: Path) -> None:
    out = relight.pack(written, tmp_path / "b.usdz")
    with zipfile.ZipFile(out) as z, open(out, "rb") as f:
        infos = z.infolist()
        assert infos[0].filename == "bundle.usda"
        for info in infos:
            assert info.compress_type == zipfile.ZIP_STORED
            f.seek(info.header_offset + 26)
            n, e = np.frombuffer(f.read(4), "<u2")
            assert (info.header_offset + 30 + int(n) + int(e)) % 64 == 0
    assert relight.validate(out).findings == []
    _assert_same(relight.open_bundle(out), data)


@pytest.mark.parametrize("kind", ["dir", "usdz"])
def test_manifest_opens_with_plain_pxr_and_passes_usd_validation(written: Path, tmp_path: Path, kind: str) -> None:
    path = written / "bundle.usda" if kind == "dir" else relight.pack(written, tmp_path / "b.usdz")
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetPath() == "/Bundle"
    assert stage.GetPrimAtPath("/Bundle/Lights/Disc").GetTypeName() == "DiskLight"
    checker = ComplianceChecker(arkit=False)
    checker.CheckCompliance(str(path))
    assert checker.GetErrors() == [] and checker.GetFailedChecks() == [], (checker.GetErrors(), checker.GetFailedChecks())
    # The UsdValidation framework (ComplianceChecker's successor) runs the same rules again.
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    names = {v.GetMetadata().name for v in validators}
    assert "usdUtilsValidators:UsdzPackageValidator" in names and "usdUtilsValidators:MissingReferenceValidator" in names
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    assert [e.GetMessage() for e in errors] == []


def test_usd_validation_catches_a_bad_package(written: Path, tmp_path: Path) -> None:
    """The compliance check above is live: a package with a file type USDZ forbids fails it."""
    bad = tmp_path / "bad.usdz"
    with zipfile.ZipFile(bad, "w", zipfile.ZIP_STORED) as z:
        z.write(written / "bundle.usda", "bundle.usda")
        z.writestr("notes.json", "{}")
    checker = ComplianceChecker(arkit=False)
    checker.CheckCompliance(str(bad))
    assert checker.GetFailedChecks() or checker.GetErrors()
    stage = Usd.Stage.Open(str(bad))
    errors = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators()).Validate(stage)
    assert errors


def test_every_exr_opens_with_oiio_and_openexr(written: Path) -> None:
    exrs = sorted(written.rglob("*.exr"))
    assert len(exrs) == 5
    for p in exrs:
        inp = oiio.ImageInput.open(str(p))
        assert inp is not None, oiio.geterror()
        spec = inp.spec()
        px = inp.read_image()
        inp.close()
        assert px is not None and spec.width > 0
        f = OpenEXR.File(str(p), separate_channels=True)
        chans = f.channels()
        assert set(chans) == set(spec.channelnames)


def test_write_refuses_to_overwrite_and_replaces_atomically(written: Path, data, tmp_path: Path) -> None:
    dst = tmp_path / "b"
    relight.write_bundle(dst, data)
    with pytest.raises(FileExistsError):
        relight.write_bundle(dst, data)
    relight.write_bundle(dst, data, overwrite=True)
    assert relight.validate(dst).ok
    assert [p.name for p in tmp_path.iterdir()] == ["b"]


def test_failed_write_leaves_nothing(data, tmp_path: Path, monkeypatch) -> None:
    import relight.writer as w

    def boom(*a, **k):
        raise KeyboardInterrupt("killed while writing the manifest")

    monkeypatch.setattr(w, "write_manifest", boom)
    with pytest.raises(KeyboardInterrupt):
        relight.write_bundle(tmp_path / "b", data)
    assert list(tmp_path.iterdir()) == []


def test_killed_writer_never_leaves_a_valid_bundle(tmp_path: Path) -> None:
    """SIGKILL a writer process mid-write: the target either does not exist or is complete, and a
    leftover partial directory never validates."""
    script = (
        "import sys; sys.path.insert(0, %r)\n"
        "from minimal import minimal_bundle_data\nimport relight\n"
        "d = minimal_bundle_data(w=64, h=48, sg=4, su=4, samples=256, page=8)\n"
        "print('ready', flush=True)\nrelight.write_bundle(%r, d)\n"
    ) % (str(Path(__file__).parent), str(tmp_path / "b"))
    for delay in (0.05, 0.15, 0.3):
        shutil.rmtree(tmp_path, ignore_errors=True)
        tmp_path.mkdir()
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        target = tmp_path / "b"
        if target.exists():
            assert relight.validate(target).ok
        for leftover in tmp_path.glob(".b.partial-*"):
            assert not relight.validate(leftover).ok


# -- versioning vectors ---------------------------------------------------------------------


def test_newer_minor_is_read_and_unknown_fields_ignored(written: Path, tmp_path: Path, data) -> None:
    b = tmp_path / "b"
    shutil.copytree(written, b)
    edit_text(b, f'string specVersion = "{relight.SPEC_VERSION}"', 'string specVersion = "1.3.2"')
    edit_text(b, "int ssUV = 2", 'int ssUV = 2\n            dictionary sparkle = { int level = 3 }')
    bundle = relight.open_bundle(b)
    _assert_same(bundle, data)
    assert bundle.manifest.extra.keys() == {"sparkle"}
    rep = relight.validate(b)
    assert rep.ok and rep.codes() == {"RB-VER-003", "RB-VER-004"}


@pytest.mark.parametrize("version,code", [("2.0.0", "RB-VER-002"), ("0.9.0", "RB-VER-002"), ("1.0", "RB-VER-001")])
def test_other_majors_and_bad_versions_are_refused(written: Path, tmp_path: Path, version: str, code: str) -> None:
    b = tmp_path / "b"
    shutil.copytree(written, b)
    edit_text(b, f'string specVersion = "{relight.SPEC_VERSION}"', f'string specVersion = "{version}"')
    with pytest.raises(relight.RelightError) as e:
        relight.open_bundle(b)
    assert e.value.code == code


def test_runtime_feature_refusal(written: Path) -> None:
    man = relight.open_bundle(written).manifest
    relight.require_features(man, relight.FEATURES, "full")
    with pytest.raises(relight.RelightError) as e:
        relight.require_features(man, {"light:disk", "visibility:paged"}, "tiny-runtime")
    assert e.value.code == "RB-FEA-002" and "composite:delta" in str(e.value)


def test_memory_limit_refuses_before_allocating(written: Path, tmp_path: Path) -> None:
    b = tmp_path / "b"
    shutil.copytree(written, b)
    edit_text(b, "int2 resolution = (8, 6)", "int2 resolution = (100000, 100000)")
    tracemalloc.start()
    with pytest.raises(relight.RelightError) as e:
        relight.open_bundle(b)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert e.value.code == "RB-MEM-001"
    assert peak < 64 * 2**20  # the 100000^2 x 4^2 subsample buffers (~TBs) were never allocated
    with pytest.raises(relight.RelightError):
        relight.open_bundle(written, memory_limit=1000)


# -- the registry and the spec ----------------------------------------------------------------


def test_spec_rule_list_is_generated_from_the_registry() -> None:
    assert (ROOT / "spec" / "rules.md").read_text() == render_rules_markdown(), "run: python -m relight.codes > spec/rules.md"


def test_spec_cites_only_registered_rules_and_every_rule_is_cited() -> None:
    cited = set()
    for p in (ROOT / "spec").glob("*.md"):
        if p.name != "rules.md":
            cited |= set(re.findall(r"RB-[A-Z]+-\d{3}", p.read_text()))
    assert cited - set(RULES) == set(), f"spec cites unknown rule ids: {sorted(cited - set(RULES))}"
    assert set(RULES) - cited == set(), f"rules never cited in the spec prose: {sorted(set(RULES) - cited)}"


def test_packaged_look_schema_is_the_spec_schema() -> None:
    spec = json.loads((ROOT / "spec" / "look.schema.json").read_text())
    assert relight.look.look_schema() == spec


# -- bits -----------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 31, 32, 33, 64, 100, 1216])
def test_bit_packing_round_trip_and_layout(n: int) -> None:
    rng = np.random.default_rng(n)
    bits = rng.random((3, 5, n)) < 0.5
    words = pack_bits(bits)
    assert words.shape == (3, 5, (n + 31) // 32)
    np.testing.assert_array_equal(unpack_bits(words, n), bits)
    k = n - 1  # sample k -> word k // 32, bit k % 32
    one = np.zeros(n, bool)
    one[k] = True
    w = pack_bits(one)
    assert w[k // 32] == np.uint32(1 << (k % 32)) and w.sum() == w[k // 32]


def test_page_builder_matches_dense_and_classifies() -> None:
    rng = np.random.default_rng(1)
    hs, ws, n, p = 37, 45, 70, 8
    bits = np.ones((hs, ws, n), bool)
    bits[:, :10] = False
    bits[10:20, 20:30] = rng.random((10, 10, n)) < 0.5
    covered = np.ones((hs, ws), bool)
    covered[30:, :] = False
    vis = build_light_visibility(bits, covered, p)
    assert set(np.unique(vis.page_class).tolist()) == {0, 1, 2}
    dense = dense_visibility(vis, n, (hs, ws), p)
    np.testing.assert_array_equal(dense[covered], bits[covered])
    with pytest.raises(ValueError):
        PageBuilder(0, (1, 1), 4)


# -- CLI ------------------------------------------------------------------------------------


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "relight.cli", *args], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT / "sdk_python")})


def test_cli_validate_info_pack(written: Path, tmp_path: Path) -> None:
    r = _cli("validate", str(written))
    assert r.returncode == 0 and "valid (0 errors" in r.stdout
    r = _cli("validate", str(written), "--json")
    assert json.loads(r.stdout)["ok"] is True
    r = _cli("info", str(written))
    assert r.returncode == 0 and "8 x 6" in r.stdout and "Disc" in r.stdout and "stored" in r.stdout
    info = json.loads(_cli("info", str(written), "--json").stdout)
    assert info["visibility"]["stored_bytes"] < info["visibility"]["dense_bytes"]
    r = _cli("pack", str(written), "-o", str(tmp_path / "x.usdz"))
    assert r.returncode == 0 and (tmp_path / "x.usdz").exists()
    bad = tmp_path / "bad"
    shutil.copytree(written, bad)
    edit_text(bad, "float inputs:radius = 0.3", "float inputs:radius = 0")
    r = _cli("validate", str(bad))
    assert r.returncode == 1 and "RB-LIT-002" in r.stdout and "/Bundle/Lights/Disc" in r.stdout
    r = _cli("info", str(tmp_path / "nowhere"))
    assert r.returncode == 1 and "RB-PKG-001" in r.stderr


@pytest.mark.parametrize("doc", ["'[1]'", "'\"x\"'", """'{"relightLook": "1.0", "surfaces": [1]}'""", "'{not json'"])
def test_malformed_base_look_is_a_finding_not_a_crash(written: Path, tmp_path: Path, doc: str) -> None:
    b = tmp_path / "b"
    shutil.copytree(written, b)
    edit_text(b, """'{"relightLook": "1.0"}'""", doc)
    rep = relight.validate(b)
    assert not rep.ok and rep.codes() & {"RB-LOOK-001", "RB-PKG-005"}, rep.to_text()
    with pytest.raises(relight.RelightError):
        relight.open_bundle(b)


def test_reader_refuses_usdz_whose_first_member_is_not_the_manifest(written: Path, tmp_path: Path) -> None:
    z = tmp_path / "b.usdz"
    with zipfile.ZipFile(z, "w", zipfile.ZIP_STORED) as out:
        files = sorted(p.relative_to(written).as_posix() for p in written.rglob("*") if p.is_file())
        for rel in sorted(files, key=lambda r: r == "bundle.usda"):  # manifest last
            out.write(written / rel, rel)
    with pytest.raises(relight.RelightError) as e:
        relight.open_bundle(z)
    assert e.value.code == "RB-PKG-006"
    assert [f.code for f in relight.validate(z).findings].count("RB-PKG-006") >= 1
