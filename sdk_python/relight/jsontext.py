"""The JSON text of a Look, read strictly (spec/look.md §1).

RFC 8259 leaves open what a parser does with duplicate member names, with numbers beyond its range
and with deep nesting; Python's ``json`` keeps the last duplicate, turns ``1e400`` into infinity,
an integer of 400 digits into an int no float can hold, accepts ``NaN``, and raises RecursionError
for a few thousand nested brackets. The spec settles each, and :func:`parse_look_text` does that:

- a member name repeated within one object: ``RB-LOOK-005``;
- nesting of arrays and objects deeper than MAX_LOOK_DEPTH, or text over MAX_LOOK_BYTES: ``RB-LOOK-005``;
- ``NaN``, ``Infinity``, ``-Infinity`` (not JSON) and a number literal whose value rounds beyond the
  finite float64 range (``1e400``, ``-1e999``, a 400-digit integer): ``RB-LOOK-001``.

:func:`document_problem` applies the depth and number rules to a document that did not come from
text (a look passed to the API as a dict).
"""

from __future__ import annotations

import json
import math
import sys

from .limits import MAX_LOOK_BYTES, MAX_LOOK_DEPTH

__all__ = ["LookTextError", "parse_look_text", "document_problem"]

#: float64 max has 309 digits before the decimal point; an integer literal with more overflows.
_MAX_INT_DIGITS = 309


class LookTextError(ValueError):
    """A look text this spec does not accept: ``code`` (RB-LOOK-001 or RB-LOOK-005), ``pointer``
    (JSON pointer of the offending value, "/" when unknown), ``detail``; ``syntax`` is True where
    the text is not JSON at all (a base look's is RB-PKG-005, look.md §8)."""

    def __init__(self, code: str, pointer: str, detail: str, syntax: bool = False) -> None:
        super().__init__(detail)
        self.code, self.pointer, self.detail, self.syntax = code, pointer, detail, syntax


class _Overflow:
    """A number literal outside the float64 range, kept until its pointer is known."""

    def __init__(self, literal: str) -> None:
        self.literal = literal if len(literal) <= 40 else literal[:20] + "..." + literal[-10:]


class _Constant:
    """A NaN / Infinity / -Infinity literal (not JSON), kept until its pointer is known."""

    def __init__(self, name: str) -> None:
        self.name = name


class _DupObject(dict):
    """An object in which a member name repeats (the first repeated name in ``dup``)."""

    dup: str = ""


def _pairs(pairs: list[tuple[str, object]]) -> dict:
    d: dict = {}
    dup = None
    for k, v in pairs:
        if k in d and dup is None:
            dup = k
        d[k] = v
    if dup is None:
        return d
    out = _DupObject(d)
    out.dup = dup
    return out


def _float(s: str) -> object:
    v = float(s)
    return v if math.isfinite(v) else _Overflow(s)


def _int(s: str) -> object:
    digits = len(s.lstrip("-"))
    if digits > _MAX_INT_DIGITS:
        return _Overflow(s)
    v = int(s)
    try:
        float(v)
    except OverflowError:
        return _Overflow(s)
    return v


def _constant(name: str) -> object:
    return _Constant(name)


def _escape(key: object) -> str:
    return str(key).replace("~", "~0").replace("/", "~1")


def document_problem(doc: object) -> LookTextError | None:
    """The first depth, duplicate-name or number problem of a parsed look document, or None.
    Iterative (no recursion), so any depth is safe to check."""
    stack = [(doc, "", 1)]
    while stack:
        v, ptr, depth = stack.pop()
        if isinstance(v, _Constant):
            return LookTextError("RB-LOOK-001", ptr or "/", f"{v.name} is not a JSON number (RFC 8259 has no NaN or Infinity)")
        if isinstance(v, _Overflow):
            return LookTextError("RB-LOOK-001", ptr or "/",
                                 f"the number {v.literal} is outside the finite float64 range")
        if isinstance(v, bool) or v is None or isinstance(v, str):
            continue
        if isinstance(v, float):
            if not math.isfinite(v):
                return LookTextError("RB-LOOK-001", ptr or "/", "NaN and Infinity are not JSON numbers")
            continue
        if isinstance(v, int):
            try:
                float(v)
            except OverflowError:
                return LookTextError("RB-LOOK-001", ptr or "/", "the number is outside the finite float64 range")
            continue
        if isinstance(v, (dict, list)):
            if depth > MAX_LOOK_DEPTH:
                return LookTextError("RB-LOOK-005", ptr or "/",
                                     f"arrays and objects nest more than {MAX_LOOK_DEPTH} deep")
            if isinstance(v, _DupObject):
                return LookTextError("RB-LOOK-005", f"{ptr}/{_escape(v.dup)}",
                                     f"member name {v.dup!r} appears more than once in one object")
            items = v.items() if isinstance(v, dict) else enumerate(v)
            stack.extend((c, f"{ptr}/{_escape(k)}", depth + 1) for k, c in reversed(list(items)))
    return None


def parse_look_text(text: str | bytes) -> object:
    """Parse a look's JSON text by the rules of look.md §1. Raises :class:`LookTextError` for
    the cases above and for text that is not JSON (RB-LOOK-001)."""
    size = len(text.encode("utf-8") if isinstance(text, str) else text)
    if size > MAX_LOOK_BYTES:
        raise LookTextError("RB-LOOK-005", "/", f"the text is {size} bytes, over the limit of {MAX_LOOK_BYTES}")
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as e:
            raise LookTextError("RB-LOOK-001", "/", f"not UTF-8: {e}", syntax=True) from None
    try:
        doc = json.loads(text, object_pairs_hook=_pairs, parse_float=_float, parse_int=_int,
                         parse_constant=_constant)
    except RecursionError:
        raise LookTextError("RB-LOOK-005", "/", f"arrays and objects nest more than {MAX_LOOK_DEPTH} deep "
                            f"(deeper than the parser's limit of ~{sys.getrecursionlimit()})") from None
    except LookTextError:
        raise
    except ValueError as e:
        raise LookTextError("RB-LOOK-001", "/", f"not JSON: {e}", syntax=True) from None
    bad = document_problem(doc)
    if bad is not None:
        raise bad
    return doc
