"""Fuzz the look reader: a look JSON file resolved against a conformance bundle's manifest
(input: ``[bundle] + look JSON``, see fuzz.seeds), then the maps it binds read and decoded the
way the renderers do (look.read_map_file, maps.load_normal_map / load_height_map).

Contract: load_look gives a ResolvedLook whose numbers are all finite, or raises RelightError;
reading a bound map raises only RelightError, decoding it only MapError. The file sits in the
copied looks folder, so its relative map paths resolve as in the conformance suite."""

from __future__ import annotations

import json
import math
import random

from fuzz.harness import (
    MEMORY_LIMIT, MapError, Recorder, RelightError, Violation, atheris, load_height_map, load_look, load_normal_map,
    main, work_dir,
)
from fuzz.seeds import bundle_names, make_workspace
from relight import open_bundle
from relight.errors import Location
from relight.look import read_map_file
from relight.manifest import parse_manifest

WORK = make_workspace(work_dir())
NAMES = bundle_names()


def _open(name: str):
    try:
        return open_bundle(WORK / "bundles" / name, memory_limit=MEMORY_LIMIT)
    except RelightError:  # the negative cases: their manifest still resolves looks
        return None


BUNDLES = [_open(n) for n in NAMES]
MANIFESTS = [b.manifest if b is not None else parse_manifest(str(WORK / "bundles" / n / "bundle.usda"))[0]
             for b, n in zip(BUNDLES, NAMES)]
PATH = WORK / "looks" / "fuzzed.json"
REC = Recorder("look")


def _numbers(rl) -> list[tuple[str, float]]:
    out = []
    for name, sl in rl.surfaces.items():
        m = sl.material
        for field, vals in (("baseColor", m.base_color), ("reflectivity", (m.reflectivity,)), ("r0", (m.r0,)),
                            ("shininess", (m.shininess,)), ("heightScale", (sl.height_scale,)),
                            ("uvTransform.scale", sl.uv_scale), ("uvTransform.rotationDeg", (sl.uv_rotation_deg,)),
                            ("uvTransform.offset", sl.uv_offset)):
            out += [(f"surfaces/{name}/{field}", v) for v in vals]
    for name, ll in rl.lights.items():
        out += [(f"lights/{name}/colorMultiplier", v) for v in ll.color_multiplier]
        out.append((f"lights/{name}/intensityMultiplier", ll.intensity_multiplier))
    return out


def _finite_float(v: int | float) -> bool:
    try:
        return math.isfinite(float(v))
    except OverflowError:  # an integer beyond float64
        return False


def _one(data: bytes) -> None:
    i = data[0] % len(NAMES)
    if MANIFESTS[i] is None:  # a bundle whose manifest is refused (neg-version-too-new): use the next one
        i = next(k for k, m in enumerate(MANIFESTS) if m is not None)
    man, bundle = MANIFESTS[i], BUNDLES[i]
    PATH.write_bytes(data[1:])
    try:
        rl = load_look(PATH, man)
    except RelightError:
        return
    for where, v in _numbers(rl):
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and _finite_float(v)):
            raise Violation(f"load_look accepted a look whose {where} resolves to {str(v)[:40]}")
    for name, sl in rl.surfaces.items():
        path = sl.normal_map or sl.height_map
        if path is None or (sl.in_bundle and bundle is None):
            continue
        try:
            blob = read_map_file(bundle, path, sl.in_bundle, Location(file=path, pointer=f"/surfaces/{name}"))
        except RelightError:
            continue
        try:
            if sl.normal_map:
                load_normal_map(blob, path)
            else:
                load_height_map(blob, path, sl.height_scale)
        except MapError:
            continue


#: Replacement values for the structural mutator: number edges (an integer too big for a float,
#: float32/float64 overflow, signs, zero) and path edges (devices, NUL, escapes, empty, a folder).
_NUMBERS = (10**400, -(10**400), 1e308, -1e308, 3.5e38, 1e-320, -0.0, 0, -1, 2**63, 2**32 + 1, 360.0 * 2**60)
_STRINGS = ("/dev/zero", "a\u0000b.png", "../../x.png", "", "maps", "maps/bumps8.png", "maps/height.exr",
            "maps/corrupt.png", "/proc/self/status", "x" * 300, "1.0", "\ud800")
#: Nesting depths the mutator wraps a value in: below, at and far past Python's recursion limit.
_DEPTHS = (2, 50, 900, 1100, 3000)
_HOLE = "\u0001fuzz-hole\u0001"


def _nodes(doc, path=()):
    yield path, doc
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for k, v in items:
        yield from _nodes(v, path + (k,))


def _set(doc, path, value):
    if not path:
        return value
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return doc


def structural_mutation(text: bytes, rng: random.Random) -> bytes | None:
    """One JSON-aware change of a look (None when ``text`` is not JSON): a value replaced by an
    edge number or path, a member removed or added, or a value wrapped in deep nesting. Byte-level
    mutation rarely reaches these: a literal of 400 digits or 1000 nested brackets is many
    independent edits away from any seed."""
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):
        return None
    nodes = list(_nodes(doc))
    path, node = rng.choice(nodes)
    op = rng.randrange(5)
    if op == 0:
        doc = _set(doc, path, rng.choice(_NUMBERS))
    elif op == 1:
        doc = _set(doc, path, rng.choice(_STRINGS))
    elif op == 2 and isinstance(node, dict) and node:
        del node[rng.choice(list(node))]
    elif op == 3 and isinstance(node, dict):
        node[rng.choice(("surfaces", "lights", "uvTransform", "rotationDeg", "normalMap", "heightMap", "extra"))] = (
            rng.choice(_NUMBERS + _STRINGS + ({}, [], None)))
    else:
        depth = rng.choice(_DEPTHS)
        inner = json.dumps(node)
        opening, closing = ("[" * depth, "]" * depth) if rng.random() < 0.5 else ('{"a":' * depth, "}" * depth)
        doc = _set(doc, path, _HOLE)
        return json.dumps(doc).replace(json.dumps(_HOLE), opening + inner + closing, 1).encode()
    return json.dumps(doc).encode()


def mutate(data: bytes, max_size: int, seed: int) -> bytes:
    """Half of the mutations structural (keeping the selector byte), half libFuzzer's own."""
    rng = random.Random(seed)
    if len(data) > 1 and rng.random() < 0.5:
        out = structural_mutation(data[1:], rng)
        if out is not None:
            return (data[:1] + out)[:max_size]
    return atheris.Mutate(data, max_size)


def TestOneInput(data: bytes) -> None:  # noqa: N802 - libFuzzer's name
    if len(data) < 1:
        return
    REC.run(_one, data, ())


if __name__ == "__main__":
    main(TestOneInput, mutate)
