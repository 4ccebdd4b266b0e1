"""atomic_write_*: the written file has the mode open() would give a new file (0o666 & ~umask), not
mkstemp's 0600, so that a run's outputs are readable by the user's group."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from fusion.io.csvtable import atomic_write_bytes, atomic_write_text, current_umask


@pytest.fixture
def umask() -> Iterator[None]:
    old = os.umask(0o022)
    os.umask(old)
    yield
    os.umask(old)


@pytest.mark.usefixtures("umask")
@pytest.mark.parametrize(("mask", "mode"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_honour_the_umask(tmp_path: Path, mask: int, mode: int) -> None:
    os.umask(mask)
    assert current_umask() == mask
    atomic_write_text(tmp_path / "a.csv", "t\n1\n")
    atomic_write_bytes(tmp_path / "b.png", b"\x89PNG")
    # overwriting goes through a new temporary file too: same mode
    atomic_write_text(tmp_path / "a.csv", "t\n2\n")
    for name in ("a.csv", "b.png"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == mode
    assert (tmp_path / "a.csv").read_text() == "t\n2\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.png"]  # no temporary left
