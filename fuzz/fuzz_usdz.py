"""Fuzz the package reader: a whole .usdz (zip container, member table, alignment, members) through
the validator and every part loader (input: the package bytes, see fuzz.seeds)."""

from __future__ import annotations

from fuzz.harness import Recorder, exercise_bundle, main, work_dir

PATH = f"{work_dir()}/bundle.usdz"
REC = Recorder("usdz")


def _one(data: bytes) -> None:
    with open(PATH, "wb") as f:
        f.write(data)
    exercise_bundle(PATH)


def TestOneInput(data: bytes) -> None:  # noqa: N802 - libFuzzer's name
    REC.run(_one, data, ())


if __name__ == "__main__":
    main(TestOneInput)
