"""Errors that skyfix reports to a user as one line (the CLI prints ``str(err)`` and exits 1)."""

from __future__ import annotations

import errno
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


# what to do about an OS error, by errno; the path comes from the error itself
_OS_HINTS = {
    errno.ENOENT: "no such file or folder; check the path",
    errno.EISDIR: "is a folder; expected a file",
    errno.ENOTDIR: "a part of this path is a file, not a folder; check the path",
    errno.EACCES: "permission denied; check its permissions or choose another path",
    errno.EPERM: "operation not permitted; choose another path",
    errno.EROFS: "read-only file system; choose a path on a writable disk",
    errno.ENOSPC: "no space left on the device; free some space or choose another disk (finished outputs are "
                  "intact)",
    errno.EDQUOT: "disk quota exceeded; free some space or choose another disk (finished outputs are intact)",
    errno.ENAMETOOLONG: "file name too long; choose a shorter path",
    errno.ELOOP: "too many levels of symbolic links; check the path",
    errno.EEXIST: "already exists; remove it or choose another path",
    errno.ENOTEMPTY: "folder not empty; remove it or choose another path",
    errno.EMFILE: "too many open files; raise the limit (ulimit -n) and run again",
    errno.EIO: "input/output error; check the disk",
}


def os_error_message(e: OSError) -> str | None:
    """One line for an OS error that names the path and what to do, or None for an OSError that no
    system call raised (no errno: a library's own failure, not the user's file system)."""
    if isinstance(e, BrokenPipeError) or e.errno == errno.EPIPE:
        return ("output closed early (broken pipe): the program reading skyfix's output stopped before the end; "
                "let it read everything, or write to a file")
    if e.errno is None:
        return None
    hint = _OS_HINTS.get(e.errno) or f"{e.strerror or 'error'} (errno {e.errno})"
    paths = [str(p) for p in (e.filename, e.filename2) if p is not None]
    return f"{' -> '.join(paths)}: {hint}" if paths else hint
