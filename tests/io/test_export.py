"""``skyfix export`` (fusion.export): a run's trajectory.csv written as GPX, KML, GeoJSON, TUM, KITTI and
CSV and read back: times to the millisecond, positions within a millimetre of the run's x/y."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from fusion.core.errors import InputError, SkyfixError
from fusion.core.geodesy import WorkingFrame
from fusion.core.types import Estimate
from fusion.export import export_run, parse_epoch
from fusion.io.csvtable import read_csv
from fusion.io.trajectory import (
    SKYFIX_COLUMNS,
    SKYFIX_COVARIANCE_COLUMNS,
    read_gpx_track,
    read_trajectory,
    write_run_trajectory,
)

CRS = "EPSG:32632"
KML = "{http://www.opengis.net/kml/2.2}"
GX = "{http://www.google.com/kml/ext/2.2}"


def _estimates(t0: float, n: int = 15, x0: float = 690000.0, y0: float = 5335000.0) -> list[Estimate]:
    """A curving drive with correlated covariances; times on a 1-ms grid (0.333 s apart)."""
    rng = np.random.default_rng(3)
    out = []
    for k in range(n):
        a = rng.normal(0, 0.3, (3, 3))
        cov = a @ a.T + np.diag([0.05, 0.08, 0.002])
        out.append(Estimate(2 * k + 1, t0 + k * 0.333, x0 + 1.7 * k + 0.01 * k * k, y0 + 3.0 * math.sin(k / 3),
                            0.4 * math.cos(k / 4), cov))
    return out


def _run(tmp_path: Path, t0: float = 1.7e9 + 0.125, crs: str = CRS, **kw: float) -> tuple[Path, list[Estimate]]:
    run = tmp_path / "run"
    ests = _estimates(t0, **kw)
    write_run_trajectory(run, ests, WorkingFrame(crs))
    return run, ests


def _xy(ests: list[Estimate]) -> np.ndarray:
    return np.array([[e.x, e.y] for e in ests])


def _ms(t: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t, dtype=np.float64) * 1000.0).astype(np.int64)


def _iso_s(text: str) -> float:
    return datetime.fromisoformat(text.strip().replace("Z", "+00:00")).timestamp()


def test_trajectory_csv_has_the_covariance_columns_after_the_old_ones(tmp_path: Path) -> None:
    run, ests = _run(tmp_path)
    table = read_csv(run / "trajectory.csv")
    assert tuple(table.header) == SKYFIX_COLUMNS + SKYFIX_COVARIANCE_COLUMNS
    assert np.array_equal(table.floats("cov_xy"), [e.cov[0, 1] for e in ests])
    assert np.array_equal(table.floats("sigma_yaw"), [math.sqrt(e.cov[2, 2]) for e in ests])
    assert np.array_equal(table.floats("sigma_x"), [math.sqrt(e.cov[0, 0]) for e in ests])
    # read by name, the new columns come back as extras
    tr = read_trajectory(run / "trajectory.csv")
    assert np.array_equal(tr.extra["cov_xy"], table.floats("cov_xy"))


def test_gpx_times_and_positions_round_trip(tmp_path: Path) -> None:
    run, ests = _run(tmp_path)
    out = export_run(run, "gpx", tmp_path / "out" / "track.gpx")
    track = read_gpx_track(out)
    t = np.array([e.t for e in ests])
    assert np.array_equal(_ms(track.t), _ms(t)) and np.max(np.abs(track.t - t)) < 1e-6
    x, y = WorkingFrame(CRS).to_xy(track.lon_deg, track.lat_deg)
    assert np.max(np.hypot(x - _xy(ests)[:, 0], y - _xy(ests)[:, 1])) < 1e-3


def _kml_track(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The gx:Track's <when> texts, its (N, 3) gx:coord and the LineString's (N, 3) coordinates."""
    root = ET.parse(path).getroot()
    assert root.tag == f"{KML}kml"
    tracks = root.findall(f".//{GX}Track")
    whens: list[str] = []
    coords = np.zeros((0, 3))
    if tracks:
        assert len(tracks) == 1
        whens = [w.text or "" for w in tracks[0].findall(f"{KML}when")]
        coords = np.array([[float(v) for v in (c.text or "").split()] for c in tracks[0].findall(f"{GX}coord")])
    line = root.find(f".//{KML}LineString/{KML}coordinates")
    assert line is not None and line.text
    ls = np.array([[float(v) for v in tok.split(",")] for tok in line.text.split()])
    return whens, coords, ls


def test_kml_track_times_and_positions_round_trip(tmp_path: Path) -> None:
    run, ests = _run(tmp_path)
    out = export_run(run, "kml", tmp_path / "track.kml")
    whens, coords, line = _kml_track(out)
    t = np.array([e.t for e in ests])
    assert len(whens) == len(coords) == len(line) == len(ests)
    back = np.array([_iso_s(w) for w in whens])
    assert np.array_equal(_ms(back), _ms(t)) and np.max(np.abs(back - t)) < 1e-6
    assert all(w.endswith("Z") for w in whens)
    wf = WorkingFrame(CRS)
    for lonlat in (coords, line):
        x, y = wf.to_xy(lonlat[:, 0], lonlat[:, 1])
        assert np.max(np.hypot(x - _xy(ests)[:, 0], y - _xy(ests)[:, 1])) < 1e-3


def test_a_relative_clock_gets_times_from_the_epoch_or_none(tmp_path: Path) -> None:
    run, ests = _run(tmp_path, t0=12.5)
    t = np.array([e.t for e in ests])
    epoch = parse_epoch("2024-06-26T16:00:00Z")
    assert epoch == 1719417600.0
    gpx = read_gpx_track(export_run(run, "gpx", tmp_path / "a.gpx", epoch_s=epoch))
    assert np.array_equal(_ms(gpx.t), _ms(t + epoch))
    whens, _, _ = _kml_track(export_run(run, "kml", tmp_path / "a.kml", epoch_s=epoch))
    assert np.array_equal(_ms([_iso_s(w) for w in whens]), _ms(t + epoch))
    # no epoch: a relative clock has no date, so no time stamps, the line only, and a note saying so
    notes: list[str] = []
    whens, coords, line = _kml_track(export_run(run, "kml", tmp_path / "b.kml", notes=notes))
    assert whens == [] and len(coords) == 0 and len(line) == len(ests)
    assert len(notes) == 1 and "--epoch" in notes[0]


@pytest.mark.parametrize("fmt", ["tum", "kitti", "geojson", "csv"])
def test_metric_and_geojson_exports_read_back_to_a_micrometre(tmp_path: Path, fmt: str) -> None:
    run, ests = _run(tmp_path)
    out = export_run(run, fmt, tmp_path / f"traj.{fmt}")
    back = read_trajectory(out, crs=CRS)
    assert len(back) == len(ests)
    assert np.max(np.hypot(*(back.xy - _xy(ests)).T)) < 1e-6
    yaw = np.array([e.yaw for e in ests])
    assert np.max(np.abs(back.yaw - yaw)) < 1e-9
    if fmt == "kitti":
        assert back.t_is_index
    else:
        assert np.array_equal(back.t, [e.t for e in ests])
    if fmt == "csv":
        assert np.array_equal(back.frame, [e.frame for e in ests])
        assert np.array_equal(back.extra["cov_xy"], [e.cov[0, 1] for e in ests])
        assert np.array_equal(back.extra["sigma_yaw"], [math.sqrt(e.cov[2, 2]) for e in ests])
    if fmt == "geojson":
        pts = [f["properties"] for f in json.loads(out.read_text())["features"] if f["geometry"]["type"] == "Point"]
        assert [p["cov_xy_m2"] for p in pts] == [e.cov[0, 1] for e in ests]


def test_the_working_crs_comes_from_the_run_and_must_match_lat_lon(tmp_path: Path) -> None:
    # UTM zone 33 for a drive in zone 32 (as sequence.yaml may say): trajectory.geojson names it
    z33 = "EPSG:32633"
    run, ests = _run(tmp_path, crs=z33, x0=240000.0, y0=5340000.0)
    back = read_trajectory(export_run(run, "geojson", tmp_path / "a.geojson"), crs=z33)
    assert np.max(np.hypot(*(back.xy - _xy(ests)).T)) < 1e-6
    # without the GeoJSON the UTM guess does not map lat/lon onto x/y: refused, --crs asked for
    (run / "trajectory.geojson").unlink()
    with pytest.raises(InputError, match=r"trajectory\.csv.*--crs"):
        export_run(run, "gpx", tmp_path / "b.gpx")
    track = read_gpx_track(export_run(run, "gpx", tmp_path / "b.gpx", crs=z33))
    x, y = WorkingFrame(z33).to_xy(track.lon_deg, track.lat_deg)
    assert np.max(np.hypot(x - _xy(ests)[:, 0], y - _xy(ests)[:, 1])) < 1e-3
    with pytest.raises(InputError, match=r"EPSG:32632.*apart"):
        export_run(run, "gpx", tmp_path / "c.gpx", crs=CRS)


def test_errors_name_the_file_and_what_was_expected(tmp_path: Path) -> None:
    run, _ = _run(tmp_path)
    with pytest.raises(SkyfixError, match=r"unknown export format 'shp'; expected one of gpx, kml"):
        export_run(run, "shp", tmp_path / "x.shp")
    with pytest.raises(SkyfixError, match=r"x\.dat.*give --format"):
        export_run(run, None, tmp_path / "x.dat")
    assert export_run(run, None, tmp_path / "x.kml").read_text().startswith("<?xml")  # format from the suffix
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match=r"empty/trajectory\.csv: file not found; expected the run's trajectory"):
        export_run(empty, "gpx", tmp_path / "y.gpx")
    with pytest.raises(InputError, match=r"nope: not a folder"):
        export_run(tmp_path / "nope", "gpx", tmp_path / "y.gpx")
    with pytest.raises(InputError, match=r"'epoch'.*ISO 8601"):
        parse_epoch("yesterday")
    assert not (tmp_path / "y.gpx").exists()
