"""Fuzz the manifest reader: bundle.usda text through usd-core, the manifest parser, the validator
and every part loader (input: ``[bundle] + bundle.usda``, see fuzz.seeds). Half the mutations are token-aware
(fuzz.harness.text_mutator: a number or a string / asset path overwritten with an edge value)."""

from __future__ import annotations

from fuzz.harness import Recorder, exercise_bundle, main, text_mutator, work_dir
from fuzz.seeds import bundle_names, make_workspace

WORK = make_workspace(work_dir())
NAMES = bundle_names()
ORIGINAL = {n: (WORK / "bundles" / n / "bundle.usda").read_bytes() for n in NAMES}
REC = Recorder("manifest")


def _one(data: bytes) -> None:
    if not data:
        return
    name = NAMES[data[0] % len(NAMES)]
    path = WORK / "bundles" / name / "bundle.usda"
    path.write_bytes(data[1:])
    try:
        exercise_bundle(str(path.parent))
    finally:
        path.write_bytes(ORIGINAL[name])


def TestOneInput(data: bytes) -> None:  # noqa: N802 - libFuzzer's name
    REC.run(_one, data, ())


if __name__ == "__main__":
    main(TestOneInput, text_mutator)
