"""Errors that skyfix reports to a user as one line (the CLI prints ``str(err)`` and exits 1)."""

from __future__ import annotations

from pathlib import Path


class SkyfixError(Exception):
    """A known failure that the CLI reports as one line, without a traceback."""


class InputError(SkyfixError):
    """Bad input: names the file, the line or field, and what was expected.

    ``InputError(path, "expected a float, got 'abc'", line=12, field="t")`` renders as
    ``frames.csv:12: column 't': expected a float, got 'abc'``.
    """

    def __init__(self, path: str | Path | None, message: str, *, line: int | None = None,
                 field: str | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.line = line
        self.field = field
        self.message = message
        where = "" if self.path is None else str(self.path)
        if line is not None:
            where += f":{line}"
        parts = [p for p in (where, f"'{field}'" if field else "") if p]
        prefix = ": ".join(parts)
        super().__init__(f"{prefix}: {message}" if prefix else message)


class ConfigError(SkyfixError):
    """A configuration that does not validate: names the key and what was expected."""
