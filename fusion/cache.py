"""The front end's resume cache: one JSON line per finished step, appended and flushed.

A run interrupted half way (SIGINT, a crash, SIGKILL) keeps every line it finished; a re-run with
the same sequence and the same front-end configuration reads them back and computes only the steps
it lacks. A torn last line (a kill in the middle of a write) is cut off before anything is appended,
so it cannot swallow the next line. A step already in the file is never written again: the file
holds each key once. Each line records the step's compute time (``ms``), so that a resumed run can
say how much time the reuse saved. The key covers the sequence's frames.csv, gps.csv and
sequence.yaml, the config sections that shape the front end's results and the cache's format.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from fusion.core.config import Config

FRONTEND_SECTIONS = ("calibration", "ipm", "aerial", "matcher", "registration", "odometry", "gps", "backend")
#: bumped when a step's record changes shape (2: one ``mot`` record per pass-1 row, with the state
#: a resumed pass 1 restores, and ``ms``)
CACHE_FORMAT = 2


def cache_key(seq_root: Path, cfg: Config, mode: str) -> str:
    h = hashlib.sha256()
    h.update(f"{mode}/{CACHE_FORMAT}".encode())
    for name in ("sequence.yaml", "frames.csv", "gps.csv"):
        p = seq_root / name
        if p.exists():
            h.update(p.read_bytes())
    dump = cfg.model_dump(mode="json")
    h.update(json.dumps({k: dump[k] for k in FRONTEND_SECTIONS}, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _read_whole_lines(path: Path) -> str:
    """The file's text up to its last newline; a line cut short by a kill is truncated away, so
    that it is not glued to the next line appended."""
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end != len(data):
        with path.open("rb+") as f:
            f.truncate(end)
    return data[:end].decode("utf-8", errors="replace")


class StepCache:
    """``get(kind, frame)`` / ``put(kind, frame, value, ms)`` for JSON-able values, persisted in ``path``.

    ``reused``: the distinct steps a run took from the file (each counted once however often it is
    read); ``saved_ms``: their recorded compute time."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.data: dict[tuple[str, int], Any] = {}
        self.ms: dict[tuple[str, int], float] = {}
        self.reused: set[tuple[str, int]] = set()
        self._fh = None
        if path is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():
            for line in _read_whole_lines(path).splitlines():
                try:
                    rec = json.loads(line)
                    key = (str(rec["k"]), int(rec["f"]))
                except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                    continue  # a damaged line: that step is computed again
                self.data.setdefault(key, rec["v"])
                self.ms.setdefault(key, float(rec.get("ms", 0.0)))
        self._fh = path.open("a")

    def get(self, kind: str, frame: int) -> Any:
        """The cached value (None if absent); a hit counts as a reused step."""
        key = (kind, int(frame))
        v = self.data.get(key)
        if v is not None:
            self.reused.add(key)
        return v

    def put(self, kind: str, frame: int, value: Any, ms: float = 0.0) -> None:
        """Record a computed step; a key the file already holds is not written again."""
        key = (kind, int(frame))
        if key in self.data:
            return
        self.data[key] = value
        self.ms[key] = float(ms)
        if self._fh is not None:
            self._fh.write(json.dumps({"k": kind, "f": int(frame), "v": value, "ms": round(float(ms), 3)}) + "\n")
            self._fh.flush()

    @property
    def hits(self) -> int:
        return len(self.reused)

    @property
    def saved_s(self) -> float:
        return 1e-3 * sum(self.ms.get(k, 0.0) for k in self.reused)

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __len__(self) -> int:
        return len(self.data)
