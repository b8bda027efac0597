"""The report of an import from a text file: what was read, what was assumed, every line
that was not imported as it stood, with its line number and the reason. Control points and
known distances both report this way."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Severity = Literal["error", "warning", "note"]


@dataclass(frozen=True)
class ImportIssue:
    """One line that was not imported as it stood.

    ``severity``: "error" — the line was not imported; "warning" — imported, but check it;
    "note" — a line that holds no control point (e.g. a GSI measurement block) was skipped.
    """

    line: int
    reason: str
    text: str = ""
    severity: Severity = "error"

    def __str__(self) -> str:
        where = f"line {self.line}" if self.line else "file"
        return f"{where}: {self.reason}"


@dataclass(frozen=True, eq=False)
class ImportReport:
    """What an import did: the layout used, what was assumed, and every problem line."""

    source: str
    format: str
    lines: int
    imported: int
    issues: tuple[ImportIssue, ...] = ()
    delimiter: str | None = None
    decimal: str | None = None
    order: str | None = None
    unit: str | None = None
    assumed: tuple[str, ...] = ()
    header_lines: int = 0
    comment_lines: int = 0
    blank_lines: int = 0

    @property
    def errors(self) -> tuple[ImportIssue, ...]:
        return tuple(i for i in self.issues if i.severity == "error")

    @property
    def warnings(self) -> tuple[ImportIssue, ...]:
        return tuple(i for i in self.issues if i.severity == "warning")

    @property
    def clean(self) -> bool:
        return not self.errors and not self.warnings

    def summary(self) -> str:
        parts = [
            f"{self.imported} point(s) imported from {self.source or 'the text'} ({self.format})"
        ]
        if self.errors:
            parts.append(f"{len(self.errors)} line(s) not imported")
        if self.warnings:
            parts.append(f"{len(self.warnings)} warning(s)")
        if self.assumed:
            parts.append("; ".join(self.assumed))
        return ", ".join(parts) + "."
