"""``skyfix fuse`` writes the run outputs ``skyfix smooth`` writes: with ``--reference``, metrics.json with
the ATE of the trajectory it wrote, report.md and the plots; and the notes it prints are in both files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fusion.cli import main
from fusion.core.geodesy import WorkingFrame
from fusion.core.types import OdometryDelta
from fusion.io.csvtable import read_csv, write_csv
from fusion.io.run import FrameStatus, write_fixes_csv, write_odometry_csv

CRS = "EPSG:32632"
N = 30


def _inputs(root: Path) -> dict[str, Path]:
    """frames.csv (2 Hz), gps.csv (1 Hz, 2.5 m noise), odometry.csv (exact motion), fixes.csv (no fix:
    every frame's prior off the orthophoto) and reference.csv (lat/lon of the truth at frame times)."""
    root.mkdir(parents=True)
    wf = WorkingFrame(CRS)
    rng = np.random.default_rng(7)
    t = 1.7e9 + np.arange(N) * 0.5
    x = 690000.0 + 2.0 * np.arange(N)
    y = 5335000.0 + 4.0 * np.sin(np.arange(N) / 6.0)
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    write_csv(root / "frames.csv", ["frame", "t"], [[k, t[k]] for k in range(N)])
    tg = t[::2] + 0.1
    gx = np.interp(tg, t, x) + rng.normal(0, 2.5, len(tg))
    gy = np.interp(tg, t, y) + rng.normal(0, 2.5, len(tg))
    glon, glat = wf.to_lonlat(gx, gy)
    write_csv(root / "gps.csv", ["t", "lat", "lon", "sigma_h"], [[tg[k], glat[k], glon[k], 2.5] for k in range(len(tg))])
    deltas = []
    for k in range(N - 1):
        c, s = math.cos(yaw[k]), math.sin(yaw[k])
        dxw, dyw = x[k + 1] - x[k], y[k + 1] - y[k]
        deltas.append(OdometryDelta(k, k + 1, c * dxw + s * dyw, -s * dxw + c * dyw, yaw[k + 1] - yaw[k],
                                    np.diag([0.05**2, 0.05**2, 0.01**2]), "external"))
    write_odometry_csv(root / "odometry.csv", deltas)
    write_fixes_csv(root / "fixes.csv", [FrameStatus(k, float(t[k]), "no-aerial") for k in range(N)])
    lon, lat = wf.to_lonlat(x, y)
    write_csv(root / "reference.csv", ["t", "lat", "lon"], [[t[k], lat[k], lon[k]] for k in range(N)])
    return {"frames": root / "frames.csv", "gps": root / "gps.csv", "odometry": root / "odometry.csv",
            "fixes": root / "fixes.csv", "reference": root / "reference.csv"}


def _fuse(files: dict[str, Path], out: Path, *extra: str) -> int:
    args = ["fuse", "--frames", str(files["frames"]), "--gps", str(files["gps"]), "--odometry", str(files["odometry"]),
            "--fixes", str(files["fixes"]), "--crs", CRS, "--out", str(out), *extra]
    return main(args)


def _printed_notes(text: str) -> list[str]:
    return [ln.split("note: ", 1)[1] for ln in text.splitlines() if ln.strip().startswith("note: ")]


def test_fuse_with_a_reference_writes_the_ate_of_its_trajectory(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    files = _inputs(tmp_path / "seq")
    out = tmp_path / "run"
    assert _fuse(files, out, "--reference", str(files["reference"])) == 0
    printed = capsys.readouterr().out
    # the ATE (alignment none) is the RMS xy distance of trajectory.csv to the reference at the frames
    traj, ref = read_csv(out / "trajectory.csv"), read_csv(files["reference"])
    rx, ry = WorkingFrame(CRS).to_xy(ref.floats("lon"), ref.floats("lat"))
    assert np.array_equal(traj.floats("t"), ref.floats("t"))
    err = np.hypot(traj.floats("x") - rx, traj.floats("y") - ry)
    js = json.loads((out / "metrics.json").read_text())
    ate = js["evaluation"]["ate"]["rmse"]
    assert ate["unit"] == "m" and abs(ate["value"] - float(np.sqrt(np.mean(err**2)))) < 1e-9
    assert js["evaluation"]["n_poses"] == N and js["headline"]["ate_rmse"] == ate
    assert ate["value"] < js["sequences"][0]["errors"]["gps"]["rmse"]["value"]  # odometry helped
    assert "ate_rmse" in printed
    md = (out / "report.md").read_text()
    assert "## Trajectory error (ATE / RPE)" in md and "integrity" in js
    for name in ("trajectories.png", "errors.png", "sigma_fused_offline.png", "trajectory.tum", "trajectory.geojson"):
        assert (out / name).stat().st_size > 0, name
    # what the run printed as notes (here: every frame's prior off the orthophoto) is in both files
    notes = _printed_notes(printed)
    assert notes and any("outside the orthophoto" in n for n in notes)
    for n in notes:
        assert n in js["notes"] and f"- {n}" in md


def test_fuse_without_a_reference_writes_the_integrity_report_with_its_notes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = _inputs(tmp_path / "seq")
    out = tmp_path / "run"
    assert _fuse(files, out) == 0
    notes = _printed_notes(capsys.readouterr().out)
    js = json.loads((out / "metrics.json").read_text())
    assert "evaluation" not in js and "integrity" in js and js["notes"] == notes and notes
    md = (out / "report.md").read_text()
    assert all(f"- {n}" in md for n in notes)


def test_fuse_refuses_a_reference_without_times_or_on_another_clock(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    files = _inputs(tmp_path / "seq")
    kitti = tmp_path / "poses.txt"
    kitti.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 3)
    assert _fuse(files, tmp_path / "run", "--reference", str(kitti)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "poses.txt" in err[0] and "no time stamps" in err[0]
    late = tmp_path / "late.csv"
    write_csv(late, ["t", "easting", "northing"], [[5.0, 690000.0, 5335000.0], [6.0, 690001.0, 5335000.0]])
    assert _fuse(files, tmp_path / "run2", "--reference", str(late)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "late.csv" in err[0] and "do not overlap" in err[0]
