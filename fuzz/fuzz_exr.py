"""Fuzz the EXR parts: G-buffers, page table, visibility pools and beauty of every conformance
bundle (input: ``[bundle, part] + EXR bytes``, see fuzz.seeds). The bytes go through the EXR codec
module directly (contract: ExrFormatError) and then, in place of that part, through the validator
and every part loader (contract: a Report; RelightError)."""

from __future__ import annotations

from fuzz.harness import MEMORY_LIMIT, ExrFormatError, Recorder, exercise_bundle, main, work_dir
from fuzz.seeds import bundle_names, exr_parts, make_workspace
from relight.exrio import parse_header, read_channels

WORK = make_workspace(work_dir())
NAMES = bundle_names()
PARTS = {n: exr_parts(WORK / "bundles" / n) for n in NAMES}
REC = Recorder("exr")


def _codec(data: bytes) -> None:
    hdr = parse_header(data)
    if hdr.nbytes() <= MEMORY_LIMIT:  # the reader's own order: refuse before allocating
        read_channels(data, hdr)


def _bundle(data: bytes) -> None:
    name = NAMES[data[0] % len(NAMES)]
    parts = PARTS[name]
    rel = parts[data[1] % len(parts)]
    path = WORK / "bundles" / name / rel
    original = path.read_bytes()
    path.write_bytes(data[2:])
    try:
        exercise_bundle(str(WORK / "bundles" / name))
    finally:
        path.write_bytes(original)


def TestOneInput(data: bytes) -> None:  # noqa: N802 - libFuzzer's name
    if len(data) < 2:
        return
    REC.run(_codec, data[2:], (ExrFormatError,))
    REC.run(_bundle, data, ())


if __name__ == "__main__":
    main(TestOneInput)
