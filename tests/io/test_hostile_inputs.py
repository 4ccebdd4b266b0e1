"""Hostile input, second round: every bad value of a sequence folder or a config is refused where it
is read, by name (file, key or line) and with the range expected; no numpy reprs in the messages."""

from __future__ import annotations

import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from fusion.core.config import load_config, read_yaml_mapping
from fusion.core.errors import ConfigError, InputError
from fusion.io.csvtable import read_csv
from fusion.io.sequence import load_sequence, parse_sequence_yaml, read_frames_csv, read_gps_csv

PINHOLE = textwrap.dedent("""\
    format: skyfix-sequence/1
    name: hostile
    camera:
      width: 64
      height: 48
      fx: 50.0
      fy: 50.0
      cx: 32.0
      cy: 24.0
      distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
      height_m: 1.65
      pitch_deg: 5.0
      roll_deg: 0.0
    gps:
      lever_arm_m: [0.0, 0.0, 0.0]
    """)
LIDAR = "lidar:\n  format: kitti-bin\n  T_body_from_lidar: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]\n"


def _yaml(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "sequence.yaml"
    p.write_text(text)
    return p


def _refusal(fn, *args) -> str:  # noqa: ANN001
    """The one-line message of the InputError ``fn(*args)`` raises."""
    with pytest.raises(InputError) as ei:
        fn(*args)
    msg = str(ei.value)
    assert "\n" not in msg and "np.float64" not in msg and "np.int64" not in msg, msg
    return msg


def test_the_pinhole_fixture_is_valid(tmp_path: Path) -> None:
    meta = parse_sequence_yaml(_yaml(tmp_path, PINHOLE + LIDAR))
    assert meta.camera.intrinsics.fx == 50.0 and meta.lidar is not None


@pytest.mark.parametrize("old,new,key,expected", [
    # focal lengths: positive and at most 100 image widths
    ("fx: 50.0", "fx: 0", "camera.fx", "(0, 6400]"),
    ("fx: 50.0", "fx: -50.0", "camera.fx", "(0, 6400]"),
    ("fy: 50.0", "fy: 1.0e+6", "camera.fy", "(0, 6400]"),
    ("fx: 50.0", "fx: .nan", "camera.fx", "expected a finite number, got .nan"),
    ("fx: 50.0", "fx: .inf", "camera.fx", "expected a finite number, got .inf"),
    ("fx: 50.0", "fx: true", "camera.fx", "expected a number, got true"),
    ("fx: 50.0", "fx: '50'", "camera.fx", "expected a number, got '50'"),
    # the principal point inside the image
    ("cx: 32.0", "cx: -3.0", "camera.cx", "[0, 64]"),
    ("cy: 24.0", "cy: 480.0", "camera.cy", "[0, 48]"),
    # image size: positive integers, not booleans or floats
    ("width: 64", "width: 0", "camera.width", "(0, 100000]"),
    ("height: 48", "height: -48", "camera.height", "(0, 100000]"),
    ("width: 64", "width: 64.5", "camera.width", "expected an integer, got 64.5"),
    ("width: 64", "width: true", "camera.width", "expected an integer, got true"),
    # the mount
    ("height_m: 1.65", "height_m: 0.1", "camera.height_m", "[0.2, 5]"),
    ("height_m: 1.65", "height_m: 16.5", "camera.height_m", "[0.2, 5]"),
    ("height_m: 1.65", "height_m: true", "camera.height_m", "expected a number, got true"),
    ("height_m: 1.65", "height_m: -.inf", "camera.height_m", "expected a finite number, got -.inf"),
    ("pitch_deg: 5.0", "pitch_deg: 120.0", "camera.pitch_deg", "[-90, 90]"),
    ("pitch_deg: 5.0", "pitch_deg: false", "camera.pitch_deg", "expected a number, got false"),
    ("roll_deg: 0.0", "roll_deg: 90.0", "camera.roll_deg", "[-45, 45]"),
    ("distortion: [0.0, 0.0, 0.0, 0.0, 0.0]", "distortion: [0.0, .nan, 0.0, 0.0, 0.0]", "camera.distortion.1",
     "expected a finite number, got .nan"),
    ("distortion: [0.0, 0.0, 0.0, 0.0, 0.0]", "distortion: [true, 0.0, 0.0, 0.0]", "camera.distortion.0",
     "expected a number, got true"),
    ("lever_arm_m: [0.0, 0.0, 0.0]", "lever_arm_m: [0.0, .inf, 0.0]", "gps.lever_arm_m.1",
     "expected a finite number"),
    ("lever_arm_m: [0.0, 0.0, 0.0]", "lever_arm_m: [150.0, 0.0, 0.0]", "gps.lever_arm_m", "+-20"),
    ("name: hostile", "name: 12", "name", "expected a text string, got 12"),
])
def test_sequence_yaml_values_are_refused_by_key_and_range(tmp_path: Path, old: str, new: str, key: str,
                                                           expected: str) -> None:
    text = PINHOLE.replace(old, new)
    assert text != PINHOLE
    msg = _refusal(parse_sequence_yaml, _yaml(tmp_path, text))
    assert msg.startswith(str(tmp_path / "sequence.yaml")) and f"'{key}'" in msg and expected in msg, msg


@pytest.mark.parametrize("hfov,expected", [("0.0", "[0.5, 179]"), ("180", "[0.5, 179]"),
                                           ("true", "expected a number, got true")])
def test_hfov_range_and_type(tmp_path: Path, hfov: str, expected: str) -> None:
    text = textwrap.dedent(f"""\
        format: skyfix-sequence/1
        camera: {{width: 64, height: 48, hfov_deg: {hfov}, height_m: 1.6}}
        """)
    msg = _refusal(parse_sequence_yaml, _yaml(tmp_path, text))
    assert "'camera.hfov_deg'" in msg and expected in msg, msg


@pytest.mark.parametrize("matrix,expected", [
    ("[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, .nan]", "expected a finite number, got .nan"),
    ("[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1]", "last row 0 0 0 1"),
    ("[2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]", "a rotation"),
    ("[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]", "determinant +1"),
])
def test_lidar_transform_must_be_rigid(tmp_path: Path, matrix: str, expected: str) -> None:
    text = PINHOLE + f"lidar:\n  T_body_from_lidar: {matrix}\n"
    msg = _refusal(parse_sequence_yaml, _yaml(tmp_path, text))
    assert "lidar.T_body_from_lidar" in msg and expected in msg, msg


@pytest.mark.parametrize("text,key,line,first", [
    (PINHOLE + "name: again\n", "'name'", 16, 2),
    (PINHOLE.replace("  height_m: 1.65\n", "  height_m: 1.65\n  height_m: 16.5\n"), "'height_m'", 12, 11),
])
def test_duplicate_yaml_keys_are_refused(tmp_path: Path, text: str, key: str, line: int, first: int) -> None:
    msg = _refusal(parse_sequence_yaml, _yaml(tmp_path, text))
    assert f"sequence.yaml:{line}:" in msg and f"{key} is given twice (first on line {first})" in msg, msg


def test_duplicate_keys_in_a_config_file_are_refused(tmp_path: Path) -> None:
    cfg = tmp_path / "run.yaml"
    cfg.write_text("inherit: default\nipm:\n  gsd_m: 0.05\nmatcher:\n  name: orb\nipm:\n  gsd_m: 0.5\n")
    for fn in (read_yaml_mapping, load_config):
        with pytest.raises(ConfigError) as ei:
            fn(cfg)
        msg = str(ei.value)
        assert msg.startswith(f"{cfg}:6:") and "'ipm' is given twice (first on line 2)" in msg, msg
    # a YAML merge key may still be overridden: that is what it is for
    cfg.write_text("base: &b {gsd_m: 0.05}\nipm:\n  <<: *b\n  gsd_m: 0.1\n")
    assert read_yaml_mapping(cfg)["ipm"] == {"gsd_m": 0.1}


@pytest.mark.parametrize("text,line,fields", [
    ("frame,t,image\n0,1.0,images/a.png\n1,2.0\n", 3, "2 fields"),                    # a cell lost
    ("frame,t,image\n0,1.0,images/a.png\n1,2.0,images/b.png,x\n", 3, "4 fields"),    # a cell added
    ("frame,t\n# comment\n0,1.0\n\n1,2.0,3.0\n", 5, "3 fields"),                     # counted as file lines
])
def test_ragged_csv_rows_are_refused_with_the_line(tmp_path: Path, text: str, line: int, fields: str) -> None:
    p = tmp_path / "frames.csv"
    p.write_text(text)
    msg = _refusal(read_frames_csv, p)
    assert msg.startswith(f"{p}:{line}:") and fields in msg and "the header has" in msg, msg


@pytest.mark.parametrize("t0,unit", [(1717934686087851000.0, "nanoseconds"), (1717934686087851.0, "microseconds"),
                                     (1717934686087.0, "milliseconds")])
def test_times_in_finer_units_are_named(tmp_path: Path, t0: float, unit: str) -> None:
    p = tmp_path / "gps.csv"
    p.write_text(f"t,lat,lon\n{t0!r},48.15,11.45\n")
    msg = _refusal(read_gps_csv, p)
    assert f"{p}:2: 't': time {float(t0)!r} looks like {unit}; expected seconds" == msg


def test_time_errors_print_plain_numbers(tmp_path: Path) -> None:
    p = tmp_path / "frames.csv"
    p.write_text("frame,t\n0,1717934687.5\n1,1717934686.087851\n")
    msg = _refusal(read_frames_csv, p)
    assert "time 1717934686.087851 is out of order (previous row has 1717934687.5)" in msg, msg
    g = tmp_path / "gps.csv"
    g.write_text("t,lat,lon,sigma_h\n1.0,91.5,11.45,1\n")
    assert "91.5 is not a WGS84 latitude" in _refusal(read_gps_csv, g)
    g.write_text("t,lat,lon,sigma_h\n1.0,48.1,11.45,-0.5\n")
    assert "got -0.5" in _refusal(read_gps_csv, g)


def _seq_with_images(root: Path) -> Path:
    root.mkdir()
    (root / "sequence.yaml").write_text(PINHOLE)
    (root / "frames.csv").write_text("frame,t,image,lidar\n0,1.0,images/a.png,lidar/a.bin\n"
                                     "1,2.0,images/b.png,lidar/b.bin\n")
    (root / "gps.csv").write_text("t,lat,lon\n1.0,48.15,11.45\n2.0,48.15,11.45\n")
    (root / "images").mkdir()
    cv2.imwrite(str(root / "images" / "a.png"), np.zeros((48, 64, 3), np.uint8))
    (root / "images" / "b.png").mkdir()  # a folder where the image should be
    (root / "lidar").mkdir()
    (root / "lidar" / "a.bin").write_bytes(b"\0" * 32)
    (root / "lidar" / "b.bin").mkdir()
    return root


def test_an_image_or_scan_path_that_is_a_folder_is_refused_naming_it(tmp_path: Path) -> None:
    from fusion.frames import read_frame

    seq = load_sequence(_seq_with_images(tmp_path / "s"))
    assert seq.read_image(0).shape == (48, 64, 3) and seq.read_lidar(0) is not None
    msg = _refusal(seq.read_image, 1)
    assert msg == f"{seq.root / 'images' / 'b.png'}: image of frame 1 is a folder; expected a file"
    assert "b.bin: LiDAR scan is a folder" in _refusal(seq.read_lidar, 1)
    img, scan, status = read_frame(seq, 1)  # in a run: a status for that frame, not a crash
    assert img is None and scan is None and status == "bad-image"


def test_a_csv_or_yaml_path_that_is_a_folder_is_refused_naming_it(tmp_path: Path) -> None:
    (tmp_path / "frames.csv").mkdir()
    assert _refusal(read_csv, tmp_path / "frames.csv") == f"{tmp_path / 'frames.csv'}: is a folder; expected a CSV file"
    (tmp_path / "sequence.yaml").mkdir()
    msg = _refusal(parse_sequence_yaml, tmp_path / "sequence.yaml")
    assert msg.startswith(f"{tmp_path / 'sequence.yaml'}: cannot read (Is a directory)"), msg


def test_a_demo_sequence_from_before_the_marker_is_adopted_but_not_a_users_folder(tmp_path: Path) -> None:
    """`skyfix demo` replaces its own sequence; one an older skyfix wrote has no marker. It is adopted only
    when it holds nothing but what the simulator writes; one extra file of the user's and it is not."""
    from fusion.io.outdir import MARKER, adopt_simulated
    from fusion.sim import simulate

    seq = tmp_path / "sequence"
    simulate(seq, "demo", 1, n_frames=3, width=64, height=48)
    (seq / MARKER).unlink()  # as an older skyfix left it
    (seq / "mine.txt").write_text("the user's")
    assert not adopt_simulated(seq) and not (seq / MARKER).exists()
    (seq / "mine.txt").unlink()
    assert adopt_simulated(seq) and (seq / MARKER).is_file()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "sequence.yaml").write_text("format: skyfix-sequence/1\nname: my-drive\n")
    assert not adopt_simulated(tmp_path / "other")


# ---------------------------------------------------------------------------------------------
# found by the fuzz harness (tests/fuzz/test_fuzz_inputs.py): each was an internal error or a message
# that did not name the file
# ---------------------------------------------------------------------------------------------
def test_csv_line_ends_and_oversized_fields(tmp_path: Path) -> None:
    """Old-Mac CR line ends are line ends (csv raised 'new-line character seen in unquoted field'); a
    field over the csv module's 128 KiB limit is refused with its line (it was a csv.Error)."""
    p = tmp_path / "frames.csv"
    p.write_bytes(b"frame,t\r0,1.0\r1,2.0\r")
    assert list(read_frames_csv(p).t) == [1.0, 2.0]
    p.write_bytes(b"\xef\xbb\xbfframe,t\r\n0,1.0\r\n1,2.0\r\n")  # BOM and CRLF
    assert list(read_frames_csv(p).frame) == [0, 1]
    p.write_text("frame,t\n0,1.0\n1," + "7" * 200_000 + "\n")
    assert _refusal(read_frames_csv, p).startswith(f"{p}:3: not valid CSV (field larger than field limit")


def test_yaml_errors_are_one_line(tmp_path: Path) -> None:
    """PyYAML's message for a control character spans two lines ('in "<unicode string>", position 9');
    the refusal is one line, in sequence.yaml and in a config file alike."""
    msg = _refusal(parse_sequence_yaml, _yaml(tmp_path, "format: \x08\n"))
    assert msg.startswith(f"{tmp_path / 'sequence.yaml'}: not valid YAML (unacceptable character #x0008"), msg
    cfg = tmp_path / "run.yaml"
    cfg.write_text("ipm:\n  gsd_m: \x08\n")
    with pytest.raises(ConfigError) as ei:
        read_yaml_mapping(cfg)
    assert str(ei.value).startswith(f"{cfg}: not valid YAML (unacceptable character") and "\n" not in str(ei.value)


def test_a_config_file_that_is_not_utf8_is_refused_naming_it(tmp_path: Path) -> None:
    cfg = tmp_path / "run.yaml"
    cfg.write_bytes(b"ipm:\n  gsd_m: 0.1 # \xff\n")  # was a UnicodeDecodeError: an internal error
    with pytest.raises(ConfigError, match=r"run\.yaml: cannot read \(not UTF-8 text, byte 20\)"):
        load_config(cfg)
    cfg.write_bytes(b"\xef\xbb\xbfipm:\n  gsd_m: 0.1\n")  # a BOM is fine
    assert load_config(cfg).ipm.gsd_m == 0.1


def _png_json_seq(root: Path, aerial_json: bytes) -> Path:
    root.mkdir()
    (root / "sequence.yaml").write_text(PINHOLE)
    (root / "frames.csv").write_text("frame,t\n0,1700000000.0\n")
    (root / "gps.csv").write_text("t,lat,lon\n1700000000.0,48.15,11.45\n")
    cv2.imwrite(str(root / "aerial.png"), np.zeros((20, 30, 3), np.uint8))
    (root / "aerial.json").write_bytes(aerial_json)
    return root


@pytest.mark.parametrize("data,expected", [
    (b'\xff\xfe{"crs": "EPSG:32632"}', "aerial.json: not UTF-8 text (byte 0)"),  # was UnicodeDecodeError
    (b'{"crs": "EPSG:32632", "transform": [682000, 0.05, 0, 5336000, 0, -0.05], "crs": "EPSG:4326"}',
     "aerial.json: 'crs': is given twice; expected each key once"),  # the last one won, silently
    (b'{"crs": "EPSG:32632", "transform": [1' + b"0" * 400 + b', 0.05, 0, 5336000, 0, -0.05]}',
     "aerial.json: 'transform': expected 6 finite numbers"),  # was OverflowError (int too large for float)
    (b'{"crs": "EPSG:32632", "transform": [682000, 1e999, 0, 5336000, 0, -0.05]}',
     "aerial.json: 'transform': expected 6 finite numbers"),
])
def test_aerial_json_encoding_duplicates_and_huge_numbers(tmp_path: Path, data: bytes, expected: str) -> None:
    seq = load_sequence(_png_json_seq(tmp_path / "s", data))
    msg = _refusal(seq.read_aerial)
    assert msg.startswith(str(seq.root / "aerial.json")) and expected in msg, msg


def test_a_csv_with_a_column_twice_or_bytes_that_are_not_utf8_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "gps.csv"
    p.write_text("t,lat,lon,lat\n1.0,48.1,11.4,48.2\n")
    assert _refusal(read_gps_csv, p) == f"{p}:1: duplicate column(s) lat in the header"
    p.write_bytes(b"t,lat,lon\n1.0,48.1,11.4 \xe9\n")
    assert _refusal(read_gps_csv, p) == f"{p}: not UTF-8 text (byte 24)"


@pytest.mark.parametrize("row,field", [("1700000000.0,91.0,11.45", "lat"), ("1700000000.0,48.15,1.7e12", "lon")])
def test_reference_csv_lat_lon_out_of_range_is_refused_with_the_line(tmp_path: Path, row: str, field: str) -> None:
    """reference.csv's lat/lon went to pyproj unchecked: ProjError 'utm: Invalid latitude', exit 2."""
    from fusion.io.sequence import read_reference_csv

    p = tmp_path / "reference.csv"
    p.write_text(f"t,lat,lon\n{row}\n")
    msg = _refusal(read_reference_csv, p)
    assert msg.startswith(f"{p}:2: '{field}': ") and "is not a WGS84" in msg, msg


def test_a_pose_file_that_is_not_utf8_is_refused_naming_it(tmp_path: Path) -> None:
    """`skyfix fuse --odometry` with such a file was a UnicodeDecodeError (exit 2)."""
    from frontend.odometry.external import PoseFile

    p = tmp_path / "odometry.txt"
    p.write_bytes(b"\xff0 0 0 0 0 0 0 1\n")
    assert _refusal(PoseFile, p) == f"{p}: not UTF-8 text (byte 0)"


@pytest.mark.parametrize("row,field", [("0,1.0,ok,1e308,5336000.0,2.5,2.5", "x"),
                                       ("0,1.0,ok,682000.0,5336000.0,1e200,2.5", "sigma_x")])
def test_a_fix_far_beyond_any_working_crs_is_refused_with_the_line(tmp_path: Path, row: str, field: str) -> None:
    """x = 1e308 in fixes.csv reached GTSAM: 'Indeterminate linear system', an internal error of skyfix fuse."""
    from fusion.io.run import read_fixes_csv, read_odometry_csv

    p = tmp_path / "fixes.csv"
    p.write_text(f"frame,t,status,x,y,sigma_x,sigma_y\n{row}\n")
    assert _refusal(read_fixes_csv, p).startswith(f"{p}:2: '{field}': expected")
    o = tmp_path / "odometry.csv"
    o.write_text("frame_i,frame_j,dx,dy,dyaw,sigma_dx,sigma_dy,sigma_dyaw\n0,1,1e300,0,0,0.1,0.1,0.1\n")
    assert _refusal(read_odometry_csv, o).startswith(f"{o}:2: 'dx': expected at most")
