"""Property tests on the loaders: whatever bytes a frames.csv or gps.csv holds, the loader either
returns what the file says or raises InputError naming the file; it never crashes otherwise."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fusion.core.errors import InputError
from fusion.io.run import read_fixes_csv, read_odometry_csv
from fusion.io.sequence import read_frames_csv, read_gps_csv

CELLS = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-10, 10**13).map(str),
                  st.text(alphabet="0123456789.-eE,nai x\"", max_size=8), st.just(""))


def _load(p: Path, header: list[str], rows: list[list[str]], reader):  # noqa: ANN001, ANN202
    """Write the CSV and read it back: the reader's result, or None when it refused with an
    InputError that names the file (any other exception fails the test)."""
    p.write_text("\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n")
    try:
        return reader(p)
    except InputError as e:
        assert str(p) in str(e)
        return None


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=st.lists(st.lists(CELLS, min_size=0, max_size=4), max_size=6),
       header=st.sampled_from([["frame", "t"], ["frame", "t", "image"], ["t", "frame"], ["frame"], ["x"]]))
def test_frames_csv_never_crashes(tmp_path: Path, rows: list[list[str]], header: list[str]) -> None:
    fr = _load(tmp_path / "frames.csv", header, rows, read_frames_csv)
    if fr is None:
        return
    assert np.all(np.diff(fr.t) > 0) and np.all(np.isfinite(fr.t)) and np.all(np.diff(fr.frame) > 0)
    assert len(fr.image) == len(fr)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=st.lists(st.lists(CELLS, min_size=0, max_size=4), max_size=6),
       header=st.sampled_from([["t", "lat", "lon"], ["t", "lat", "lon", "sigma_h"], ["lat", "lon", "t", "alt"]]))
def test_gps_csv_never_crashes(tmp_path: Path, rows: list[list[str]], header: list[str]) -> None:
    g = _load(tmp_path / "gps.csv", header, rows, read_gps_csv)
    if g is None:
        return
    assert np.all(np.abs(g.lat_deg) <= 90) and np.all(np.abs(g.lon_deg) <= 180) and np.all(np.diff(g.t) > 0)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=st.lists(st.lists(CELLS, min_size=0, max_size=9), max_size=4),
       which=st.sampled_from(["fixes", "odometry"]))
def test_run_files_never_crash(tmp_path: Path, rows: list[list[str]], which: str) -> None:
    if which == "fixes":
        header = ["frame", "t", "status", "x", "y", "sigma_x", "sigma_y"]
        rows = [r[:2] + ["ok"] + r[2:] for r in rows]
        reader = read_fixes_csv
    else:
        header = ["frame_i", "frame_j", "dx", "dy", "dyaw", "sigma_dx", "sigma_dy", "sigma_dyaw"]
        reader = read_odometry_csv
    _load(tmp_path / f"{which}.csv", header, rows, reader)
