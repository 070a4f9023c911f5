"""relight_conformance: the conformance suite of the Relight Bundle format (conformance/README.md).

- :mod:`.oracle`: the float64 reference of spec/shading.md, one shading subsample at a time;
- :mod:`.oracle_runtime`: the oracle behind the runtime protocol (``python -m relight_conformance.oracle_runtime``);
- :mod:`.cases`, :mod:`.scenes`, :mod:`.textures`: the case recipes; :mod:`.build` writes ``conformance/cases``;
- :mod:`.metric`, :mod:`.runner`, :mod:`.report`: comparing a runtime's images and refusals with the cases;
- :mod:`.cli`: ``relight conformance run|list|build``.

The names below are imported on first use, so that ``python -m relight_conformance.<module>`` does
not import that module twice.
"""

from __future__ import annotations

import importlib

__all__ = ["DEFAULT_CASES_DIR", "build", "compare", "Comparison", "run_suite", "load_cases", "CaseResult",
           "SuiteResult"]

_WHERE = {"DEFAULT_CASES_DIR": "build", "build": "build", "compare": "metric", "Comparison": "metric",
          "run_suite": "runner", "load_cases": "runner", "CaseResult": "runner", "SuiteResult": "runner"}


def __getattr__(name: str) -> object:
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
