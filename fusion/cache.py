"""The front end's resume cache: one JSON line per finished step, appended and flushed.

A run interrupted half way (SIGINT, a crash) keeps every line it finished; a re-run with the same
sequence and the same front-end configuration reads them back and starts where it stopped. A torn
last line is ignored. The key covers the sequence's frames.csv and the config sections that shape
the front end's results, so a changed setting never reuses stale results.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from fusion.core.config import Config

FRONTEND_SECTIONS = ("calibration", "ipm", "aerial", "matcher", "registration", "odometry", "gps", "backend")


def cache_key(seq_root: Path, cfg: Config, mode: str) -> str:
    h = hashlib.sha256()
    h.update(mode.encode())
    for name in ("sequence.yaml", "frames.csv", "gps.csv"):
        p = seq_root / name
        if p.exists():
            h.update(p.read_bytes())
    dump = cfg.model_dump(mode="json")
    h.update(json.dumps({k: dump[k] for k in FRONTEND_SECTIONS}, sort_keys=True).encode())
    return h.hexdigest()[:16]


class StepCache:
    """``get(kind, frame)`` / ``put(kind, frame, value)`` for JSON-able values, persisted in ``path``."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.data: dict[tuple[str, int], Any] = {}
        self.hits = 0
        self._fh = None
        if path is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                    self.data[(rec["k"], int(rec["f"]))] = rec["v"]
                except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                    continue  # a torn line from an interrupted run
        self._fh = path.open("a")

    def get(self, kind: str, frame: int) -> Any:
        v = self.data.get((kind, int(frame)))
        if v is not None:
            self.hits += 1
        return v

    def put(self, kind: str, frame: int, value: Any) -> None:
        self.data[(kind, int(frame))] = value
        if self._fh is not None:
            self._fh.write(json.dumps({"k": kind, "f": int(frame), "v": value}) + "\n")
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __len__(self) -> int:
        return len(self.data)
