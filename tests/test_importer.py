"""The importer: a generated video + GPX/NMEA + orthophoto -> a sequence folder load_sequence accepts."""

from __future__ import annotations

import calendar
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from fusion.core.errors import InputError
from fusion.core.geodesy import WorkingFrame
from fusion.core.raster import Orthophoto, RasterGeoref
from fusion.importer import import_video
from fusion.io.aerial import write_orthophoto
from fusion.io.sequence import load_sequence

FPS = 10.0
N_FRAMES = 30
W, H = 64, 48
T0 = calendar.timegm((2024, 5, 1, 10, 0, 0))
LAT = np.array([48.1500, 48.1501, 48.1502, 48.1503])
LON = np.array([11.4500, 11.4502, 11.4504, 11.4506])


def _video(path: Path) -> Path:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (W, H))
    assert w.isOpened(), "MJPG/AVI writer unavailable"
    for i in range(N_FRAMES):
        w.write(np.full((H, W, 3), 8 * i, np.uint8))  # the frame index, readable from the grey level
    w.release()
    return path


def _gpx(path: Path) -> Path:
    pts = "".join(f'<trkpt lat="{a}" lon="{b}"><ele>500</ele><time>2024-05-01T10:00:0{k}Z</time>'
                  f"<hdop>1.0</hdop></trkpt>\n" for k, (a, b) in enumerate(zip(LAT, LON, strict=True)))
    path.write_text('<?xml version="1.0"?>\n<gpx version="1.1" xmlns="http://www.topografix.com/GPX/1/1">'
                    f"<trk><trkseg>\n{pts}</trkseg></trk></gpx>\n")
    return path


def _aerial(path: Path) -> Path:
    wf = WorkingFrame.utm_for(float(LON[0]), float(LAT[0]))
    x, y = wf.to_xy(LON, LAT)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (200, 200, 3), dtype=np.uint8)
    geo = RasterGeoref.north_up(float(x.min()) - 40, float(y.max()) + 40, 0.5, 200, 200, wf.name)
    write_orthophoto(path, Orthophoto(img, geo, np.ones((200, 200), bool), "gen"))
    return path


@pytest.fixture()
def inputs(tmp_path: Path) -> tuple[Path, Path, Path]:
    return _video(tmp_path / "ride.avi"), _gpx(tmp_path / "ride.gpx"), _aerial(tmp_path / "ortho.png")


CAM = {"hfov_deg": 90.0, "height_m": 1.4, "pitch_deg": 5.0}


def test_import_round_trips_through_load_sequence(tmp_path: Path, inputs: tuple[Path, Path, Path]) -> None:
    video, gpx, aerial = inputs
    out = import_video(video, gpx, aerial, tmp_path / "seq", rate_hz=2.0, camera=CAM)
    seq = load_sequence(out)
    assert list(seq.frames.frame) == [0, 5, 10, 15, 20, 25]
    assert np.allclose(seq.frames.t, T0 + seq.frames.frame / FPS, atol=1e-6, rtol=0)
    # the image written for frame i is video frame i (grey level 8 i, through MJPG and JPEG)
    for k, i in enumerate(seq.frames.frame):
        img = seq.read_image(k)
        assert img.shape == (H, W, 3) and abs(float(img.mean()) - 8 * i) < 3.0
    # the GPS track on the same clock, in the working CRS
    assert np.allclose(seq.gps.t, T0 + np.arange(4)) and np.array_equal(seq.gps.lat_deg, LAT)
    x, y = seq.working.to_xy(LON, LAT)
    assert np.max(np.hypot(seq.gps.x - x, seq.gps.y - y)) < 1e-6
    assert seq.gps.sigma_h_m is not None and np.all(seq.gps.sigma_h_m > 0)
    intr = seq.camera.intrinsics
    assert (intr.width, intr.height) == (W, H) and abs(intr.fx - (W / 2) / np.tan(np.deg2rad(45))) < 1e-9
    assert seq.camera.height_m == 1.4 and seq.camera.pitch_deg == 5.0
    ortho = seq.read_aerial()
    assert ortho.image.shape == (200, 200, 3)
    summary = json.loads((out / "import.json").read_text())
    assert summary["frames_written"] == 6 and summary["fps"] == FPS


def test_offset_shifts_frames_and_drops_those_past_the_track(tmp_path: Path, inputs: tuple[Path, Path, Path]) -> None:
    video, gpx, aerial = inputs
    out = import_video(video, gpx, aerial, tmp_path / "seq", rate_hz=2.0, camera=CAM, time_offset_s=1.2)
    seq = load_sequence(out)
    # t = T0 + 1.2 + i / 10 must stay within the track's [T0, T0 + 3]
    assert list(seq.frames.frame) == [0, 5, 10, 15]
    assert np.allclose(seq.frames.t, T0 + 1.2 + seq.frames.frame / FPS, atol=1e-6, rtol=0)
    assert json.loads((out / "import.json").read_text())["frames_outside_track"] == 2


def test_start_time_and_nmea_track(tmp_path: Path, inputs: tuple[Path, Path, Path]) -> None:
    video, _, aerial = inputs
    # an NMEA log of the same day, 1 Hz, with RMC dates (checksums computed per NMEA 0183)
    lines = []
    for k, (a, b) in enumerate(zip(LAT, LON, strict=True)):
        lat = f"{int(a):02d}{(a - int(a)) * 60:07.4f}"
        lon = f"{int(b):03d}{(b - int(b)) * 60:07.4f}"
        for body in (f"GPRMC,10000{k}.00,A,{lat},N,{lon},E,0.0,0.0,010524,,,A",
                     f"GPGGA,10000{k}.00,{lat},N,{lon},E,1,08,1.2,500.0,M,47.0,M,,"):
            cs = 0
            for ch in body:
                cs ^= ord(ch)
            lines.append(f"${body}*{cs:02X}")
    nmea = tmp_path / "ride.nmea"
    nmea.write_text("\n".join(lines) + "\n")
    out = import_video(video, nmea, aerial, tmp_path / "seq", rate_hz=5.0, camera=CAM,
                       start_time="2024-05-01T10:00:01.5Z")
    seq = load_sequence(out)
    assert seq.frames.frame[0] == 0 and np.isclose(seq.frames.t[0], T0 + 1.5)
    assert np.all(seq.frames.t <= T0 + 3.0 + 1e-9) and list(seq.frames.frame) == [0, 2, 4, 6, 8, 10, 12, 14]
    assert np.allclose(seq.gps.lat_deg, LAT, atol=1e-6)


def test_bad_inputs_name_what_is_wrong(tmp_path: Path, inputs: tuple[Path, Path, Path]) -> None:
    video, gpx, aerial = inputs
    with pytest.raises(InputError, match="'camera.focal'"):
        import_video(video, gpx, aerial, tmp_path / "a", rate_hz=2, camera={**CAM, "focal": 3})
    with pytest.raises(InputError, match="'camera.width'.*64x48"):
        import_video(video, gpx, aerial, tmp_path / "a", rate_hz=2, camera={**CAM, "width": 1920})
    with pytest.raises(InputError, match="'camera.height_m'"):
        import_video(video, gpx, aerial, tmp_path / "a", rate_hz=2, camera={"hfov_deg": 90})
    with pytest.raises(InputError, match="'time'.*time span"):
        import_video(video, gpx, aerial, tmp_path / "a", rate_hz=2, camera=CAM, time_offset_s=3600)
    with pytest.raises(InputError, match="video not found"):
        import_video(tmp_path / "none.avi", gpx, aerial, tmp_path / "a", rate_hz=2, camera=CAM)
    with pytest.raises(InputError, match="'rate_hz'"):
        import_video(video, gpx, aerial, tmp_path / "a", rate_hz=0, camera=CAM)
    with pytest.raises(InputError, match=r"'camera.height_m': expected metres above the ground in \[0.2, 5\], got 19.0"):
        import_video(video, gpx, aerial, tmp_path / "a", rate_hz=2, camera={**CAM, "height_m": 19.0})
    with pytest.raises(InputError, match=r"'camera.cx': expected pixels inside the image .*\[0, 64\], got 640.0"):
        import_video(video, gpx, aerial, tmp_path / "a", rate_hz=2,
                     camera={"height_m": 1.5, "fx": 50.0, "fy": 50.0, "cx": 640.0, "cy": 24.0})
    assert not (tmp_path / "a").exists()  # nothing half-written
    assert not list(tmp_path.glob(".a.partial-*"))


def test_max_width_downscales_frames_and_intrinsics(tmp_path: Path, inputs: tuple[Path, Path, Path]) -> None:
    video, gpx, aerial = inputs
    out = import_video(video, gpx, aerial, tmp_path / "seq", rate_hz=1.0, camera=CAM, max_width=32)
    seq = load_sequence(out)
    intr = seq.camera.intrinsics
    assert (intr.width, intr.height) == (32, 24)
    # the same 90 deg field of view and the centre of the smaller image
    assert abs(intr.fx - 16.0) < 1e-12 and abs(intr.cx - 15.5) < 1e-12 and abs(intr.cy - 11.5) < 1e-12
    img = seq.read_image(1)
    assert img.shape == (24, 32, 3) and abs(float(img.mean()) - 8 * seq.frames.frame[1]) < 3.0
