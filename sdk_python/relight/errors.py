"""Errors are values with codes: a :class:`Finding` names a rule, a severity, a location and a message.

The reader raises :class:`RelightError` (one finding) when it cannot go on; the validator collects
findings into a :class:`Report` and never raises for a bad bundle.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

from .codes import RULES, Severity

__all__ = ["Location", "Finding", "Report", "RelightError", "InvalidRequest", "finding"]


@dataclass(frozen=True)
class Location:
    """Where a problem is: a file (bundle-relative), a part/channel in it, a USD prim path,
    a pixel or subsample (x, y), or a JSON pointer. Unused parts are None."""

    file: str | None = None
    part: str | None = None
    channel: str | None = None
    prim: str | None = None
    pixel: tuple[int, ...] | None = None
    pointer: str | None = None

    def __str__(self) -> str:
        bits = []
        if self.file:
            bits.append(self.file)
        if self.part:
            bits.append(f"part {self.part}")
        if self.channel:
            bits.append(f"channel {self.channel}")
        if self.prim:
            bits.append(f"prim {self.prim}")
        if self.pixel is not None:
            bits.append(f"at {tuple(self.pixel)}")
        if self.pointer is not None:
            bits.append(f"at {self.pointer or '/'}")
        return ", ".join(bits) if bits else "<bundle>"


@dataclass(frozen=True)
class Finding:
    code: str
    severity: Severity
    message: str
    location: Location = field(default_factory=Location)

    def __str__(self) -> str:
        return f"{self.severity.value.upper()} {self.code} [{self.location}]: {self.message}"

    def to_dict(self) -> dict:
        loc = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.location).items() if v is not None}
        return {"code": self.code, "severity": self.severity.value, "message": self.message, "location": loc}


def finding(code: str, location: Location | None = None, **fields: object) -> Finding:
    """Make a finding for a registered rule, filling its message template."""
    r = RULES[code]
    return Finding(code, r.severity, r.format(**fields), location or Location())


class RelightError(Exception):
    """The SDK's one error type for bad input. ``.finding`` holds the coded problem."""

    def __init__(self, code: str, location: Location | None = None, **fields: object) -> None:
        self.finding = finding(code, location, **fields)
        super().__init__(str(self.finding))

    @classmethod
    def from_finding(cls, f: Finding) -> "RelightError":
        err = cls.__new__(cls)
        err.finding = f
        Exception.__init__(err, str(f))
        return err

    @property
    def code(self) -> str:
        return self.finding.code

    def refusal_line(self, prog: str) -> str:
        """This error as a runtime's refusal line (conformance/README.md, the runtime protocol):
        ``RB-XXX-NNN: PROG: LOCATION: MESSAGE``, the rule id first. Print it as the first line of
        stderr and exit non-zero."""
        f = self.finding
        return f"{f.code}: {prog}: {f.location}: {f.message}"


class InvalidRequest(ValueError):
    """A render request that is not valid for the bundle (spec/analytic.md §1: a shading rate that
    does not divide S). Not a refused bundle (no rule id applies) and not an unsupported option:
    ``relight render`` reports it like a bad command-line argument (exit status 2). ``detail`` is
    the message without the argument's name."""

    def __init__(self, message: str, detail: str | None = None) -> None:
        super().__init__(message)
        self.detail = detail if detail is not None else message


@dataclass
class Report:
    """The validator's result: all findings, in the order found."""

    path: str
    findings: list[Finding] = field(default_factory=list)

    def add(self, code: str, location: Location | None = None, **fields: object) -> None:
        self.findings.append(finding(code, location, **fields))

    @property
    def errors(self) -> list[Finding]:
        return [f for f in self.findings if f.severity == Severity.ERROR]

    @property
    def warnings(self) -> list[Finding]:
        return [f for f in self.findings if f.severity == Severity.WARNING]

    @property
    def ok(self) -> bool:
        return not self.errors

    def codes(self) -> set[str]:
        return {f.code for f in self.findings}

    def to_json(self) -> str:
        return json.dumps(
            {
                "path": self.path,
                "ok": self.ok,
                "errors": len(self.errors),
                "warnings": len(self.warnings),
                "findings": [f.to_dict() for f in self.findings],
            },
            indent=2,
        )

    def to_text(self) -> str:
        lines = [str(f) for f in self.findings]
        verdict = "valid" if self.ok else "INVALID"
        lines.append(f"{self.path}: {verdict} ({len(self.errors)} errors, {len(self.warnings)} warnings)")
        return "\n".join(lines)
