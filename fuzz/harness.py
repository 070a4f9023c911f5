"""What every harness shares: instrumentation, the contract, finding records, the atheris entry.

Import this module first in a harness: it instruments ``relight`` (and the pure-Python parsers it
leans on: ``zipfile`` for .usdz, ``jsonschema`` for looks) before anything imports them, so
libFuzzer's coverage counters see their branches. Native decoders (usd-core, OpenEXR, OIIO) are
not instrumented: they are exercised, and a crash, hang or blow-up in them is caught all the same,
but their branches do not guide the mutations.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import random
import re
import sys
import time
import traceback
from typing import Callable

import atheris

with atheris.instrument_imports(include=["relight", "zipfile", "jsonschema"]):
    import zipfile  # noqa: F401  (instrumented for the usdz harness)

    import numpy as np

    from relight import RULES, RelightError, Report, bundle_info, open_bundle, validate
    from relight.exrio import ExrFormatError
    from relight.look import load_look, resolve_look
    from relight.maps import MapError, load_height_map, load_normal_map

__all__ = [
    "MEMORY_LIMIT", "Violation", "Recorder", "exercise_bundle", "check_code", "main", "work_dir", "text_mutator",
    "ExrFormatError", "MapError", "atheris", "RelightError", "load_look", "load_normal_map", "load_height_map", "np",
]

#: The memory budget harnesses pass to validate / open_bundle. Every conformance bundle loads in
#: under 1 MiB, so 64 MiB lets a fuzzed manifest or header claim 64x more and still be loaded,
#: while keeping what the SDK may legitimately allocate far below libFuzzer's -rss_limit_mb
#: (fuzz.run: 2048 MB, over a ~200 MB interpreter with usd-core, OpenEXR and OIIO loaded).
MEMORY_LIMIT = 64 << 20


class Violation(Exception):
    """A contract break that is not an exception of the reader itself (e.g. an unregistered code)."""


def check_code(code: str, where: str) -> None:
    if code not in RULES:
        raise Violation(f"{where} produced the unregistered rule id {code!r}")


def check_report(rep: object) -> None:
    if not isinstance(rep, Report):
        raise Violation(f"validate() returned {type(rep).__name__}, not a Report")
    for f in rep.findings:
        check_code(f.code, "validate()")
        if not f.message:
            raise Violation(f"validate() gave finding {f.code} without a message")


def exercise_bundle(path: str) -> None:
    """Validate a bundle (must return a Report, never raise), then open it and load every part.
    Opening may raise RelightError; when validate() reported no error it must not."""
    rep = validate(path, memory_limit=MEMORY_LIMIT)
    check_report(rep)
    try:
        b = open_bundle(path, memory_limit=MEMORY_LIMIT)
        b.geometry(), b.uv(), b.beauty()
        for light in b.manifest.lights:
            b.visibility(light.index)
        bundle_info(b)
        if b.base_look is not None:
            resolve_look(b.base_look, b.manifest, None, "bundle.usda#baseLook")
    except RelightError as e:
        check_code(e.code, "open_bundle()")
        if rep.ok:
            raise Violation(f"validate() reported no error, but opening or loading raised {e.code}: {e}") from e


def work_dir() -> str:
    """The harness's scratch folder (fuzz.run passes one per harness and removes it afterwards)."""
    d = os.environ.get("RELIGHT_FUZZ_WORK") or os.path.join(os.getcwd(), "out", "fuzz", "work", str(os.getpid()))
    os.makedirs(d, exist_ok=True)
    return d


def _site(tb: traceback.StackSummary) -> str:
    """Where an exception came from: the innermost frame inside relight, else the innermost one."""
    for fr in reversed(tb):
        if f"{os.sep}relight{os.sep}" in fr.filename:
            return f"{fr.filename.split(os.sep + 'relight' + os.sep)[-1]}:{fr.lineno}"
    fr = tb[-1] if tb else None
    return f"{os.path.basename(fr.filename)}:{fr.lineno}" if fr else "?"


class Recorder:
    """Runs one input under the contract and records each break as a finding class.

    A class is (exception type, the relight line it came from); per class the smallest input is
    kept (``<class>/input.bin``, ``traceback.txt``), and every occurrence is a line of
    ``findings.jsonl``, so fuzzing goes on past known classes and the driver counts them."""

    def __init__(self, harness: str) -> None:
        self.harness = harness
        self.dir = os.environ.get("RELIGHT_FUZZ_FINDINGS") or os.path.join(os.getcwd(), "out", "fuzz", "findings")
        self.dir = os.path.join(self.dir, harness)
        os.makedirs(self.dir, exist_ok=True)
        self.smallest: dict[str, int] = {}

    def run(self, fn: Callable[[bytes], None], data: bytes, allowed: tuple[type[BaseException], ...]) -> None:
        try:
            fn(data)
        except KeyboardInterrupt:
            raise
        except allowed as e:
            if isinstance(e, RelightError):
                try:
                    check_code(e.code, type(e).__name__)
                except Violation as v:
                    self._record(v, data)
        except BaseException as e:  # anything else breaks the contract: record it, keep fuzzing
            self._record(e, data)

    def _record(self, e: BaseException, data: bytes) -> None:
        tb = traceback.extract_tb(e.__traceback__)
        site = _site(tb)
        kind = type(e).__name__
        key = hashlib.sha1(f"{kind}@{site}".encode()).hexdigest()[:12]
        d = os.path.join(self.dir, f"{kind}-{key}")
        os.makedirs(d, exist_ok=True)
        try:
            msg = str(e)[:300]
        except Exception:
            msg = "<unprintable>"
        with open(os.path.join(self.dir, "findings.jsonl"), "a") as f:
            f.write(json.dumps({"class": f"{kind}-{key}", "type": kind, "site": site, "message": msg,
                                "size": len(data), "time": time.time()}) + "\n")
        kept = os.path.join(d, "input.bin")
        if len(data) < self.smallest.get(key, os.path.getsize(kept) if os.path.exists(kept) else math.inf):
            self.smallest[key] = len(data)
            with open(kept, "wb") as f:
                f.write(data)
            with open(os.path.join(d, "traceback.txt"), "w") as f:
                f.write(f"harness {self.harness}: {kind} at {site}: {msg}\n\n")
                f.write("".join(traceback.format_exception(type(e), e, e.__traceback__)))


_NUMBER = re.compile(rb"(?<![A-Za-z_\d.])-?\d+(?:\.\d+)?(?:[eE][+-]?\d+)?")
_QUOTED = re.compile(rb'"[^"\n]*"|@[^@\n]*@')
#: Edge values the token mutator writes over a number: int32/uint32 bounds, float32/float64
#: overflow and underflow, signs, and exponents past what 2**exposure can hold.
EDGE_NUMBERS = (b"-1", b"0", b"-0", b"1e400", b"-1e400", b"3.5e38", b"-3.5e38", b"1e-45", b"2147483648",
                b"4294967296", b"-2147483649", b"200", b"1025", b"-1025", b"65536", b"99999999999999999999", b"nan",
                b"inf", b"1.7976931348623157e308")
#: ... and over a quoted string or an @asset path@: escapes, a NUL, empty, long, a device, a folder.
EDGE_STRINGS = (b'""', b'"x\x00y"', b"@../x.exr@", b"@/dev/zero@", b"@@", b"@gbuffer@", b'"' + b"x" * 300 + b'"',
                b"@a\x00b.exr@", b"@maps/../../x.png@", b'"1.0.0"', b'"2.0.0"', b'"1.99.0"')


def token_mutation(text: bytes, rng: random.Random) -> bytes | None:
    """Overwrite one number or one quoted string / asset path of a text format with an edge
    value (None when the text has neither). Byte mutations seldom make a minus sign, an exponent
    or a NUL inside an asset path land on a field that matters; this does so on every call."""
    lines: dict[int, list[tuple[int, int, tuple[bytes, ...]]]] = {}
    for pattern, edges in ((_NUMBER, EDGE_NUMBERS), (_QUOTED, EDGE_STRINGS)):
        for m in pattern.finditer(text):
            lines.setdefault(text.count(b"\n", 0, m.start()), []).append((m.start(), m.end(), edges))
    if not lines:
        return None
    # a line first, then a token on it: a 4096-sample array must not take every mutation
    a, b, edges = rng.choice(lines[rng.choice(list(lines))])
    return text[:a] + rng.choice(edges) + text[b:]


def text_mutator(data: bytes, max_size: int, seed: int) -> bytes:
    """For ``[selector] + text`` inputs: half token mutations, half libFuzzer's own."""
    rng = random.Random(seed)
    if len(data) > 1 and rng.random() < 0.5:
        out = token_mutation(data[1:], rng)
        if out is not None:
            return (data[:1] + out)[:max_size]
    return atheris.Mutate(data, max_size)


def main(test_one_input: Callable[[bytes], None], mutator: Callable[[bytes, int, int], bytes] | None = None) -> None:
    """Hand the harness to libFuzzer; sys.argv carries the corpus folders and libFuzzer's flags.
    ``mutator(data, max_size, seed)`` replaces libFuzzer's mutations (it may call
    ``atheris.Mutate`` for them)."""
    if mutator is None:
        atheris.Setup(sys.argv, test_one_input)
    else:
        atheris.Setup(sys.argv, test_one_input, custom_mutator=mutator)
    atheris.Fuzz()
