"""Trajectory readers and writers: round trips, cross-checks with evo's readers, and errors that name
the file, the line and the field."""

from __future__ import annotations

import calendar
import json
from pathlib import Path

import numpy as np
import pytest

from fusion.core.errors import InputError
from fusion.core.geodesy import WorkingFrame
from fusion.io.geotrack import read_gpx_track, read_nmea_track
from fusion.io.poses import Trajectory, quat_from_rotmat, quat_from_yaw, rotmat_from_quat, yaw_from_quat
from fusion.io.trajectory import (
    detect_format,
    read_trajectory,
    write_geojson,
    write_gpx,
    write_kitti,
    write_skyfix_csv,
    write_tum,
)

CRS = "EPSG:32632"


def _traj(n: int = 20, seed: int = 1) -> Trajectory:
    rng = np.random.default_rng(seed)
    yaw = rng.uniform(-np.pi, np.pi, n)
    x = 690000 + np.cumsum(rng.uniform(0.5, 2, n))
    y = 5335000 + np.cumsum(rng.uniform(-1, 1, n))
    return Trajectory.from_xy_yaw(1.7e9 + np.arange(n) * 0.625, x, y, yaw, frame=np.arange(n) * 2 + 5,
                                  sigma_x=rng.uniform(0.1, 2, n), sigma_y=rng.uniform(0.1, 2, n), crs=CRS)


def test_planar_quaternion_convention() -> None:
    yaw = np.array([0.0, 0.5, np.pi / 2, -2.0, 3.0])
    q = quat_from_yaw(yaw)
    assert np.allclose(q[:, 0], np.cos(yaw / 2)) and np.allclose(q[:, 3], np.sin(yaw / 2))
    assert np.allclose(q[:, 1:3], 0)
    assert np.allclose(yaw_from_quat(q), yaw, atol=1e-12)
    R = rotmat_from_quat(q)
    # the body x axis points along yaw, CCW from east
    assert np.allclose(R[:, :2, 0], np.column_stack([np.cos(yaw), np.sin(yaw)]), atol=1e-12)
    q2 = quat_from_rotmat(R)
    assert np.allclose(np.abs(np.sum(q2 * q, axis=1)), 1.0, atol=1e-12)


def test_skyfix_csv_round_trip_exact(tmp_path: Path) -> None:
    tr = _traj()
    p = tmp_path / "trajectory.csv"
    write_skyfix_csv(p, tr)
    assert detect_format(p) == "skyfix"
    back = read_trajectory(p)
    assert np.array_equal(back.t, tr.t) and np.array_equal(back.frame, tr.frame)
    assert np.array_equal(back.xyz, tr.xyz) and np.array_equal(back.sigma_x, tr.sigma_x)
    assert np.allclose(back.yaw, tr.yaw, atol=1e-12)
    # the lat/lon columns are the same points in WGS84
    wf = WorkingFrame(CRS)
    assert "lat" not in back.extra and "lon" not in back.extra  # known columns, not extras
    import csv

    rows = list(csv.DictReader(p.open()))
    x, y = wf.to_xy(np.array([float(r["lon"]) for r in rows]), np.array([float(r["lat"]) for r in rows]))
    assert np.max(np.hypot(x - tr.xyz[:, 0], y - tr.xyz[:, 1])) < 1e-6


def test_tum_round_trip_and_evo_reads_it(tmp_path: Path) -> None:
    tr = _traj()
    p = tmp_path / "est.txt"
    write_tum(p, tr)
    assert detect_format(p) == "tum"
    back = read_trajectory(p)
    assert np.array_equal(back.t, tr.t) and np.array_equal(back.xyz, tr.xyz)
    assert np.allclose(back.quat_wxyz, tr.quat_wxyz, atol=1e-15)
    from evo.tools import file_interface

    ev = file_interface.read_tum_trajectory_file(str(p))
    assert np.array_equal(ev.timestamps, tr.t) and np.array_equal(ev.positions_xyz, tr.xyz)
    assert np.allclose(ev.orientations_quat_wxyz, tr.quat_wxyz, atol=1e-15)


def test_kitti_round_trip_by_index(tmp_path: Path) -> None:
    tr = _traj()
    p = tmp_path / "poses.txt"
    write_kitti(p, tr)
    assert detect_format(p) == "kitti"
    back = read_trajectory(p)
    assert back.t_is_index and np.array_equal(back.t, np.arange(len(tr)))
    assert np.array_equal(back.xyz, tr.xyz)
    assert np.allclose(back.yaw, tr.yaw, atol=1e-12)
    from evo.tools import file_interface

    ev = file_interface.read_kitti_poses_file(str(p))
    assert np.allclose(np.array(ev.poses_se3), back.poses_se3(), atol=1e-12)


def test_euroc_ground_truth_matches_evo(tmp_path: Path) -> None:
    tr = _traj(6)
    t_ns = (np.round(tr.t * 1e3).astype(np.int64)) * 1_000_000 + 123
    lines = ["#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
             "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1]"]
    for k in range(len(tr)):
        q = tr.quat_wxyz[k]
        lines.append(",".join([str(t_ns[k]), *(repr(float(v)) for v in tr.xyz[k]), *(repr(float(v)) for v in q), "0", "0", "0"]))
    p = tmp_path / "data.csv"
    p.write_text("\n".join(lines) + "\n")
    assert detect_format(p) == "euroc"
    back = read_trajectory(p)
    from evo.tools import file_interface

    ev = file_interface.read_euroc_csv_trajectory(str(p))
    assert np.allclose(back.t, ev.timestamps, atol=1e-6, rtol=0)
    assert np.array_equal(back.xyz, ev.positions_xyz)
    assert np.allclose(back.quat_wxyz, ev.orientations_quat_wxyz, atol=1e-15)
    # nanoseconds kept to the float64 resolution of epoch seconds (~0.2 us)
    assert np.max(np.abs(back.t - t_ns / 1e9)) < 1e-6


def test_reference_csv_takes_the_sequence_crs(tmp_path: Path) -> None:
    (tmp_path / "sequence.yaml").write_text(
        "format: skyfix-sequence/1\ncrs: EPSG:32633\ncamera: {width: 64, height: 48, hfov_deg: 90, height_m: 1.5}\n")
    lat, lon = np.array([48.10, 48.1001, 48.1003]), np.array([11.50, 11.5002, 11.5004])
    (tmp_path / "reference.csv").write_text("t,lat,lon\n" + "".join(
        f"{i}.0,{float(a)!r},{float(b)!r}\n" for i, (a, b) in enumerate(zip(lat, lon, strict=True))))
    ref = read_trajectory(tmp_path / "reference.csv")
    assert ref.crs == "EPSG:32633"
    x, y = WorkingFrame("EPSG:32633").to_xy(lon, lat)
    assert np.array_equal(ref.xyz[:, 0], x) and np.array_equal(ref.xyz[:, 1], y)
    # an explicit crs wins
    assert read_trajectory(tmp_path / "reference.csv", crs=CRS).crs == CRS
    (tmp_path / "reference.csv").write_text("t,easting,northing\n0,1.5,2.5\n1,2.5,3.5\n")
    e = read_trajectory(tmp_path / "reference.csv")
    assert np.array_equal(e.xyz[:, :2], [[1.5, 2.5], [2.5, 3.5]])


def test_geojson_is_wgs84_and_round_trips(tmp_path: Path) -> None:
    tr = _traj()
    p = tmp_path / "trajectory.geojson"
    write_geojson(p, tr, name="run", properties={"status": np.array(["ok", "few-inliers"] * 10)})
    data = json.loads(p.read_text())
    line = data["features"][0]
    assert line["geometry"]["type"] == "LineString" and len(line["geometry"]["coordinates"]) == len(tr)
    lon0, lat0 = line["geometry"]["coordinates"][0]
    assert 11 < lon0 < 12 and 48 < lat0 < 49  # (lon, lat) order, RFC 7946
    assert data["features"][2]["properties"]["status"] == "few-inliers"
    back = read_trajectory(p, crs=CRS)
    assert np.max(np.abs(back.xyz - tr.xyz)) < 1e-6
    assert np.array_equal(back.t, tr.t) and np.array_equal(back.frame, tr.frame)


def test_gpx_writer_reader_round_trip(tmp_path: Path) -> None:
    tr = _traj()
    p = tmp_path / "track.gpx"
    write_gpx(p, tr, name="a <b> & c")
    assert detect_format(p) == "gpx"
    trk = read_gpx_track(p)
    assert np.max(np.abs(trk.t - tr.t)) <= 5e-4  # GPX times are written to the millisecond
    back = read_trajectory(p, crs=CRS)
    assert np.max(np.hypot(*(back.xy - tr.xy).T)) < 1e-6


GPX = """<?xml version="1.0" encoding="UTF-8"?>
<gpx version="1.1" creator="x" xmlns="http://www.topografix.com/GPX/1/1">
 <trk><name>ride</name><trkseg>
  <trkpt lat="48.1500" lon="11.4500"><ele>520.5</ele><time>2024-05-01T10:00:00Z</time><hdop>1.2</hdop></trkpt>
  <trkpt lat="48.1501" lon="11.4502"><ele>520.7</ele><time>2024-05-01T10:00:01.500Z</time></trkpt>
  <trkpt lat="48.1502" lon="11.4504"><time>2024-05-01T12:00:03+02:00</time></trkpt>
 </trkseg></trk>
</gpx>
"""


def test_gpx_track_reader_fields(tmp_path: Path) -> None:
    p = tmp_path / "ride.gpx"
    p.write_text(GPX)
    trk = read_gpx_track(p)
    t0 = calendar.timegm((2024, 5, 1, 10, 0, 0))
    assert np.allclose(trk.t, [t0, t0 + 1.5, t0 + 3.0], atol=1e-6, rtol=0)
    assert np.array_equal(trk.lat_deg, [48.15, 48.1501, 48.1502])
    assert trk.alt_m is not None and trk.alt_m[0] == 520.5 and np.isnan(trk.alt_m[2])
    assert trk.sigma_h_m is not None and trk.sigma_h_m[0] > 0 and np.isnan(trk.sigma_h_m[1])


def test_gpx_errors_name_the_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.gpx"
    p.write_text(GPX.replace('lon="11.4502"', 'lon="east"'))
    with pytest.raises(InputError, match=r"bad\.gpx:5: 'lon'"):
        read_gpx_track(p)
    p.write_text(GPX.replace("<time>2024-05-01T10:00:01.500Z</time>", ""))
    with pytest.raises(InputError, match=r"bad\.gpx:5: 'time'.*no <time>"):
        read_gpx_track(p)
    p.write_text(GPX.replace("2024-05-01T10:00:01.500Z", "yesterday"))
    with pytest.raises(InputError, match=r"bad\.gpx:5: 'time'.*ISO 8601"):
        read_gpx_track(p)
    p.write_text(GPX.replace("</trkseg>", "</trk>"))
    with pytest.raises(InputError, match=r"bad\.gpx:\d+: not valid XML"):
        read_gpx_track(p)


# the classic NMEA examples (gpsinformation.org), checksums as published
GGA = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"
RMC = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A"


def test_nmea_gga_rmc_epoch(tmp_path: Path) -> None:
    p = tmp_path / "log.nmea"
    p.write_text("\n".join([GGA, RMC, "$GPGSV,2,1,08,01,40,083,46,02,17,308,41,12,07,344,39,14,22,228,45*75",
                            GGA.replace("*47", "*00")]) + "\n")
    assert detect_format(p) == "nmea"
    trk = read_nmea_track(p)
    assert len(trk) == 1
    assert trk.t[0] == calendar.timegm((1994, 3, 23, 12, 35, 19))
    assert abs(trk.lat_deg[0] - (48 + 7.038 / 60)) < 1e-12 and abs(trk.lon_deg[0] - (11 + 31.0 / 60)) < 1e-12
    assert trk.alt_m is not None and trk.alt_m[0] == 545.4
    assert trk.sigma_h_m is not None and trk.sigma_h_m[0] > 0  # from HDOP 0.9
    assert trk.skipped == 1 and "checksum" in trk.warnings[0]


def test_nmea_without_date_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "gga.nmea"
    p.write_text(GGA + "\n")
    with pytest.raises(InputError, match="RMC"):
        read_nmea_track(p)


def test_nmea_bad_field_names_line_and_field(tmp_path: Path) -> None:
    bad = "$GPRMC,123519,A,4807.038,Q,01131.000,E,022.4,084.4,230394,003.1,W"  # no checksum: accepted as is
    p = tmp_path / "bad.nmea"
    p.write_text(RMC + "\n" + bad + "\n")
    with pytest.raises(InputError, match=r"bad\.nmea:2: 'lat'.*hemisphere"):
        read_nmea_track(p)


@pytest.mark.parametrize("text,line,field", [
    ("# t x y z qx qy qz qw\n1 0 0 0 0 0 0 1\n2 0 zero 0 0 0 0 1\n", 3, "y"),
    ("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0.5 1\n", 2, "q"),
    ("1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", 2, "t"),
])
def test_tum_errors_name_line_and_field(tmp_path: Path, text: str, line: int, field: str) -> None:
    p = tmp_path / "e.tum"
    p.write_text(text)
    with pytest.raises(InputError, match=rf"e\.tum:{line}: '{field}'"):
        read_trajectory(p)


def test_kitti_non_rotation_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "poses.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(InputError, match=r"poses\.txt:2: 'R'.*orthonormal"):
        read_trajectory(p)


def test_unknown_file_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "x.csv"
    p.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="unknown CSV header"):
        read_trajectory(p)
    with pytest.raises(InputError, match="unknown trajectory format"):
        read_trajectory(p, fmt="bag")


def test_real_kiss_icp_kitti_poses_match_evo(shared_data: Path) -> None:
    """The KITTI pose file PyPI kiss-icp 1.3.0 wrote for five real Velodyne scans."""
    from evo.tools import file_interface

    p = shared_data / "kitti_velodyne_5frames" / "kiss_icp_1.3.0_reference_poses_kitti.txt"
    assert detect_format(p) == "kitti"
    tr = read_trajectory(p)
    ev = file_interface.read_kitti_poses_file(str(p))
    assert len(tr) == ev.num_poses == 5 and tr.t_is_index
    assert np.allclose(tr.poses_se3(), np.array(ev.poses_se3), atol=1e-9)
    # the source says: about 0.08 m per frame while turning about 0.4 deg per frame
    steps = np.linalg.norm(np.diff(tr.xyz, axis=0), axis=1)
    assert np.all(steps < 0.3)
    dyaw = np.degrees(np.abs(np.diff(np.unwrap(tr.yaw))))
    assert np.all(dyaw < 2.0)


def test_nmea_gn_talker_and_southern_western_hemispheres(tmp_path: Path) -> None:
    def sentence(body: str) -> str:
        cs = 0
        for ch in body:
            cs ^= ord(ch)
        return f"${body}*{cs:02X}"

    lines = [sentence("GNRMC,235959.50,A,3351.1234,S,15112.5000,W,0.0,0.0,311224,,,A"),
             sentence("GNGGA,235959.50,3351.1234,S,15112.5000,W,1,10,2.0,12.0,M,0.0,M,,"),
             sentence("GNGGA,000000.50,3351.1300,S,15112.5100,W,1,10,2.0,12.0,M,0.0,M,,")]  # past midnight
    p = tmp_path / "gn.nmea"
    p.write_text("\r\n".join(lines) + "\r\n")
    trk = read_nmea_track(p)
    assert len(trk) == 2
    assert abs(trk.lat_deg[0] + (33 + 51.1234 / 60)) < 1e-12 and abs(trk.lon_deg[0] + (151 + 12.5 / 60)) < 1e-12
    t0 = calendar.timegm((2024, 12, 31, 23, 59, 59)) + 0.5
    assert abs(trk.t[0] - t0) < 1e-6 and abs(trk.t[1] - (t0 + 1.0)) < 1e-6  # rolled over into 2025


def test_a_runs_fixes_csv_reads_as_the_ok_rows(tmp_path: Path) -> None:
    from fusion.core.types import AbsoluteFix
    from fusion.io.run import FrameStatus, write_fixes_csv

    rows = [FrameStatus(0, 10.0, "ok", AbsoluteFix(0, 10.0, 5.0, 6.0, np.diag([0.25, 0.16]))),
            FrameStatus(1, 10.5, "roll-gate"),
            FrameStatus(2, 11.0, "ok", AbsoluteFix(2, 11.0, 7.0, 8.0, np.eye(2)))]
    p = tmp_path / "fixes.csv"
    write_fixes_csv(p, rows)
    assert detect_format(p) == "skyfix"
    tr = read_trajectory(p)
    assert list(tr.frame) == [0, 2] and np.array_equal(tr.xy, [[5.0, 6.0], [7.0, 8.0]])
    assert np.allclose(tr.sigma_x, [0.5, 1.0]) and not tr.has_orientation


def test_geojson_properties_with_nan_stay_valid_json(tmp_path: Path) -> None:
    tr = _traj(3)
    p = tmp_path / "t.geojson"
    write_geojson(p, tr, properties={"score": np.array([0.5, np.nan, 1.0])})
    data = json.loads(p.read_text())
    assert [f["properties"]["score"] for f in data["features"][1:]] == [0.5, None, 1.0]
