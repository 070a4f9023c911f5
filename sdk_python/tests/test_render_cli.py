"""``relight render``: outputs, tone mapping, and the conformance protocol (any rejection: exit
non-zero with a coded message, write nothing)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
import torch

import relight
from relight.cli import main
from relight.imageio import to_srgb8
from relight.render import Renderer
from relight.synthetic import make_room

from minimal import minimal_bundle_data


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    d = make_room(width=12, height=16, ss_geometry=1, ss_uv=2, samples=16, page_size=4, rect_light=True)
    return relight.write_bundle(tmp_path_factory.mktemp("cli") / "room", d)


def _read(path: Path) -> np.ndarray:
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    px = inp.read_image(0, 0, 0, inp.spec().nchannels, oiio.FLOAT if path.suffix == ".exr" else oiio.UINT8)
    inp.close()
    return np.asarray(px)


def test_exr_and_png_outputs(room: Path, tmp_path: Path, capsys) -> None:
    look = tmp_path / "look.json"
    look.write_text(json.dumps({"relightLook": "1.0", "surfaces": {"Floor": {"baseColor": [0.9, 0.2, 0.1]}}}))
    assert main(["render", str(room), "--look", str(look), "--mode", "delta", "-o", str(tmp_path / "a.exr")]) == 0
    expect = Renderer(room).render(str(look), "delta")
    np.testing.assert_array_equal(_read(tmp_path / "a.exr"), expect)
    assert main(["render", str(room), "-o", str(tmp_path / "b.png"), "--exposure", "1.5", "-q"]) == 0
    np.testing.assert_array_equal(_read(tmp_path / "b.png"), to_srgb8(Renderer(room).render(), 1.5))
    assert main(["render", str(room), "-o", str(tmp_path / "c.exr"), "--exposure", "-1", "-q"]) == 0
    np.testing.assert_allclose(_read(tmp_path / "c.exr"), Renderer(room).render() * 0.5, rtol=0, atol=0)
    assert "wrote" in capsys.readouterr().err


def _bad_cases(room: Path, tmp_path: Path) -> list[tuple[list[str], str]]:
    def look(doc: object, name: str) -> str:
        p = tmp_path / name
        p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
        return str(p)

    (tmp_path / "corrupt.png").write_bytes(b"\x89PNG\r\n\x1a\n this is not a PNG")
    (tmp_path / "plain").write_text("x")
    nobeauty = relight.write_bundle(tmp_path / "nobeauty", minimal_bundle_data(with_beauty=False))
    cases = [
        (["--look", look({"relightLook": "1.0", "surfaces": {"Ceiling": {}}}, "unknown.json")], "RB-LOOK-002"),
        (["--look", look({"relightLook": "1.0", "lights": {"Sun": {}}}, "sun.json")], "RB-LOOK-002"),
        (["--look", look({"relightLook": "1.0", "surfaces": {"Floor": {"normalMap": "nope.png"}}}, "missing.json")],
         "RB-LOOK-003"),
        (["--look", look({"relightLook": "1.0", "surfaces": {"Floor": {"normalMap": "corrupt.png"}}}, "corrupt.json")],
         "RB-LOOK-003"),
        (["--look", look({"relightLook": "1.0", "surfaces": {"Floor": {"normalMap": "plain"}}}, "kind.json")],
         "RB-LOOK-003"),
        (["--look", look("{not json", "broken.json")], "RB-LOOK-001"),
        (["--look", look({"relightLook": "1.0", "surfaces": {"Floor": {"shinyness": 3}}}, "typo.json")], "RB-LOOK-001"),
        (["--look", str(tmp_path / "absent.json")], "RB-LOOK-001"),
        (["--mode", "delta", "--bundle-override", str(nobeauty)], "composite:delta"),
        (["--output-override", str(tmp_path / "out.jpg")], "unsupported extension"),
        (["--bundle-override", str(tmp_path / "no_such_bundle")], "RB-PKG-001"),
    ]
    if not torch.cuda.is_available():
        cases.append((["--device", "cuda"], "torch.cuda.is_available() is False"))
    return cases


def test_rejections_exit_1_with_a_coded_message_and_write_nothing(room: Path, tmp_path: Path, capsys) -> None:
    for extra, expect in _bad_cases(room, tmp_path):
        bundle, out = str(room), tmp_path / "out.exr"
        if "--bundle-override" in extra:
            i = extra.index("--bundle-override")
            bundle = extra[i + 1]
            extra = extra[:i] + extra[i + 2:]
        if "--output-override" in extra:
            i = extra.index("--output-override")
            out = Path(extra[i + 1])
            extra = extra[:i] + extra[i + 2:]
        rc = main(["render", bundle, *extra, "-o", str(out)])
        err = capsys.readouterr().err
        assert rc == 1, (extra, err)
        assert expect in err, (extra, err)
        assert not out.exists(), extra
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")], "no temporary file left behind"


def test_existing_output_survives_a_rejected_render(room: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "keep.exr"
    out.write_bytes(b"previous")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"relightLook": "1.0", "surfaces": {"Nowhere": {}}}))
    assert main(["render", str(room), "--look", str(bad), "-o", str(out)]) == 1
    assert out.read_bytes() == b"previous"


def test_a_bundle_needing_an_unimplemented_feature_is_refused(room: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    """RB-FEA-002 via relight.require_features right after opening (every 1.0 feature is
    implemented, so the check is exercised by withdrawing one)."""
    import relight.render.renderer as rr

    monkeypatch.setattr(rr, "SUPPORTED_FEATURES", rr.SUPPORTED_FEATURES - {"gbuffer:splitSS"})
    assert main(["render", str(room), "-o", str(tmp_path / "x.exr")]) == 1
    err = capsys.readouterr().err
    assert "RB-FEA-002" in err and "gbuffer:splitSS" in err
    assert not (tmp_path / "x.exr").exists()


def test_the_installed_entry_point(room: Path, tmp_path: Path) -> None:
    """The conformance runner's protocol through a real process."""
    ok = subprocess.run([sys.executable, "-m", "relight.cli", "render", str(room), "--mode", "direct", "-o",
                         str(tmp_path / "o.exr"), "-q"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "o.exr").exists()
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"relightLook": "1.0", "surfaces": {"Ceiling": {}}}))
    no = subprocess.run([sys.executable, "-m", "relight.cli", "render", str(room), "--look", str(bad), "--mode",
                         "direct", "-o", str(tmp_path / "n.exr")], capture_output=True, text=True)
    assert no.returncode != 0 and not (tmp_path / "n.exr").exists()
    assert no.stderr.splitlines()[0].startswith("RB-LOOK-002: relight render: "), no.stderr  # the refusal line
