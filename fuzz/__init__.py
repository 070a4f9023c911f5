"""Coverage-guided fuzzing of every reader of the relight SDK (atheris + libFuzzer).

One harness per reader, each a module runnable on its own (``python -m fuzz.fuzz_look CORPUS...``
takes libFuzzer's flags) and all driven by :mod:`fuzz.run`:

| harness          | input                                   | reader under test                          |
|------------------|-----------------------------------------|--------------------------------------------|
| ``fuzz_manifest``| bundle.usda text (usd-core)             | validate, open_bundle, every part loader   |
| ``fuzz_exr``     | one EXR part (G-buffers, page table,    | exrio.parse_header / read_channels, then   |
|                  | pools, beauty) of a conformance bundle  | validate, open_bundle, every part loader   |
| ``fuzz_maps``    | a PNG or EXR normal / height map        | maps.load_normal_map / load_height_map     |
| ``fuzz_usdz``    | a whole .usdz package                   | validate, open_bundle, every part loader   |
| ``fuzz_look``    | a look JSON file                        | look.load_look against a bundle's manifest |

The contract (:func:`fuzz.common.Contract`): an input may only give a report, open fine, or raise
the SDK's error types. "The SDK's error types" are exactly:

- ``relight.errors.RelightError`` with a registered rule id, from every public entry point
  (``open_bundle`` and the Bundle's part loaders, ``load_look``); ``relight.validate`` raises
  nothing at all and returns a Report whose findings all have registered rule ids;
- ``relight.exrio.ExrFormatError`` from the EXR codec module (``parse_header``, ``read_channels``)
  and ``relight.maps.MapError`` from the map decoders, the two module-level errors the public
  entry points turn into coded findings.

Anything else (any other exception, a validator that raises, an unregistered code, a valid report
for a bundle that then fails to open, a non-finite or misshapen decoded map) is a finding, recorded
with its input. Hangs are caught by libFuzzer's per-input ``-timeout`` and memory blow-ups by its
``-rss_limit_mb``; :mod:`fuzz.run` records those artifacts too and restarts the harness.

Seed corpora are generated at run time from ``conformance/cases/bundles`` and
``conformance/cases/looks`` (see :mod:`fuzz.seeds`). The two text harnesses add structure-aware
mutations to libFuzzer's byte mutations: ``fuzz_manifest`` overwrites a number or a string / asset
path of the USDA with an edge value (:func:`fuzz.harness.token_mutation`), ``fuzz_look`` edits the
JSON tree (edge numbers and paths, deep nesting; :func:`fuzz.fuzz_look.structural_mutation`).
In 200 s runs on the SDK before the issue 11 fixes, byte mutation alone did not reach the
negative surface id or the deep / huge-number looks; with these mutators the manifest and look
harnesses found them within runs of 80 and 90 s.
"""
