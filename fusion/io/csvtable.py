"""CSV read by column name, with errors that name the file, the line and the column."""

from __future__ import annotations

import csv
import io
import math
import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from fusion.core.errors import InputError


class CsvTable:
    """A CSV file's header and rows (strings). Line numbers are 1-based file lines (header = 1)."""

    def __init__(self, path: Path, header: list[str], rows: list[list[str]], lines: list[int]) -> None:
        self.path = path
        self.header = header
        self.rows = rows
        self.lines = lines
        self.index = {name: i for i, name in enumerate(header)}

    def __len__(self) -> int:
        return len(self.rows)

    def has(self, name: str) -> bool:
        return name in self.index

    def require(self, *names: str) -> None:
        missing = [n for n in names if n not in self.index]
        if missing:
            raise InputError(self.path, f"missing column(s) {', '.join(repr(m) for m in missing)}; "
                             f"the header has {', '.join(self.header) or 'nothing'}", line=1)

    def strings(self, name: str, default: str | None = None) -> list[str]:
        if name not in self.index:
            if default is None:
                self.require(name)
            return [default or "" for _ in self.rows]
        i = self.index[name]
        return [r[i].strip() if i < len(r) else "" for r in self.rows]

    def floats(self, name: str, *, optional_empty: bool = False, allow_nonfinite: bool = False) -> np.ndarray:
        """Column as float64. Empty cells are NaN only where ``optional_empty``; NaN/inf text is an
        error unless ``allow_nonfinite``."""
        self.require(name)
        i = self.index[name]
        out = np.empty(len(self.rows), dtype=np.float64)
        for k, (r, line) in enumerate(zip(self.rows, self.lines, strict=True)):
            s = r[i].strip() if i < len(r) else ""
            if s == "":
                if optional_empty:
                    out[k] = math.nan
                    continue
                raise InputError(self.path, "empty value, expected a number", line=line, field=name)
            try:
                v = float(s)
            except ValueError:
                raise InputError(self.path, f"expected a number, got {s!r}", line=line, field=name) from None
            if not math.isfinite(v) and not allow_nonfinite:
                raise InputError(self.path, f"expected a finite number, got {s!r}", line=line, field=name)
            out[k] = v
        return out

    def ints(self, name: str) -> np.ndarray:
        self.require(name)
        i = self.index[name]
        out = np.empty(len(self.rows), dtype=np.int64)
        for k, (r, line) in enumerate(zip(self.rows, self.lines, strict=True)):
            s = r[i].strip() if i < len(r) else ""
            try:
                v = int(s)
            except ValueError:
                try:
                    f = float(s)
                except ValueError:
                    f = math.nan
                if not (math.isfinite(f) and f == int(f)):
                    raise InputError(self.path, f"expected an integer, got {s!r}", line=line, field=name) from None
                v = int(f)
            if not -(2**62) <= v <= 2**62:
                raise InputError(self.path, f"integer {s!r} is out of range", line=line, field=name)
            out[k] = v
        return out


def read_csv(path: Path, *, required: Sequence[str] = (), allow_empty: bool = False) -> CsvTable:
    """Read a header + rows CSV. Blank lines and lines starting with '#' are skipped."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    if path.is_dir():
        raise InputError(path, "is a folder; expected a CSV file")
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise InputError(path, f"cannot read ({e.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputError(path, f"not UTF-8 text (byte {e.start})") from None
    header: list[str] | None = None
    rows: list[list[str]] = []
    lines: list[int] = []
    # universal newlines: old Mac (CR) line ends are line ends too, not a stray byte inside a field
    reader = csv.reader(io.StringIO(text, newline=None))
    while True:
        try:
            row = next(reader)
        except StopIteration:
            break
        except csv.Error as e:  # an unterminated quote, a field over the csv module's 128 KiB limit
            raise InputError(path, f"not valid CSV ({e})", line=reader.line_num) from None
        line = reader.line_num
        if not row or all(c.strip() == "" for c in row) or row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [c.strip() for c in row]
            if len(set(header)) != len(header):
                dup = sorted({h for h in header if header.count(h) > 1})
                raise InputError(path, f"duplicate column(s) {', '.join(dup)} in the header", line=line)
            continue
        if len(row) != len(header):  # a cell lost or added shifts every column after it: refuse, never guess
            raise InputError(path, f"{len(row)} fields in this row, the header has {len(header)} "
                             f"({', '.join(header)}); expected one value per column (empty ones too)", line=line)
        rows.append(row)
        lines.append(line)
    if header is None:
        raise InputError(path, "empty file, expected a header row")
    table = CsvTable(path, header, rows, lines)
    table.require(*required)
    if not rows and not allow_empty:
        raise InputError(path, "no data rows after the header")
    return table


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    atomic_write_bytes(path, text.encode("utf-8"))


def current_umask() -> int:
    """The process's umask, without changing it where the OS says it (Linux /proc); else read by
    setting and restoring it."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (a temporary file in the same folder, then a
    rename). The file gets mode ``0o666 & ~umask``, as ``open()`` would give a new file (mkstemp's
    temporary is 0600, which would hide the outputs from the user's group)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o666 & ~current_umask())
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError) and e.filename is None:  # a failed write (disk full) names no file itself
            e.filename = str(path)
        raise


def format_csv(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """CSV text; floats written with repr precision (round-trip exact)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([_cell(v) for v in r])
    return buf.getvalue()


def _cell(v: object) -> str:
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return "" if math.isnan(f) else repr(f)
    if isinstance(v, (np.integer,)):
        return str(int(v))
    return str(v)


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[object]]) -> None:
    atomic_write_text(path, format_csv(header, rows))
