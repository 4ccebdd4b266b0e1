"""A simulated sequence written as a KITTI raw drive, so that ``skyfix import-kitti`` (fusion/io/kitti.py)
can be tested end to end on a drive whose truth is known.

The layout is that of the KITTI raw data (Geiger et al. 2013): ``<root>/<date>/`` holds the day's
``calib_cam_to_cam.txt``, ``calib_imu_to_velo.txt`` and ``calib_velo_to_cam.txt``, and
``<root>/<date>/<date>_drive_<NNNN>_sync/`` holds ``oxts/`` (``dataformat.txt``, ``timestamps.txt``,
``data/0000000000.txt``...), ``image_02/`` (``timestamps.txt``, ``data/*.png``) and, where the sequence has
scans, ``velodyne_points/``. What is written, so that the importer gives back the simulator's truth:

- camera 2 is the rectified camera (``R_rect_00`` = I, ``P_rect_02`` = K [I | 0]), the sequence's pinhole
  camera (a camera with distortion is refused: KITTI's images are rectified);
- the IMU sits ``camera.height_m - imu_height_m`` below the camera (no horizontal lever arm), axes those
  of the body; the camera's mount is the median of the truth's pitch and roll, and each OXTS record
  carries the rest of that frame's attitude as the vehicle's roll and pitch, its yaw the truth's;
- OXTS positions are the IMU's, under the truth's camera positions, one record per frame at its time;
- images are the sequence's frames re-encoded as PNG (the same pixels), scans copied unchanged.
"""

from __future__ import annotations

import datetime as _dt
import os
import shutil
from pathlib import Path

import cv2
import numpy as np

from fusion.core.camera import R_body_from_cam
from fusion.core.errors import InputError
from fusion.io.kitti import KITTI_IMU_HEIGHT_M, OXTS_FIELDS, rot_zyx
from fusion.io.sequence import Sequence, load_sequence
from fusion.sim.run import Truth, load_truth


def kitti_time(t_s: float) -> str:
    """float Unix seconds -> KITTI's 'YYYY-MM-DD HH:MM:SS.nnnnnnnnn' (UTC)."""
    sec = int(np.floor(t_s))
    ns = int(round((t_s - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    d = _dt.datetime.fromtimestamp(sec, tz=_dt.timezone.utc)
    return f"{d:%Y-%m-%d %H:%M:%S}.{ns:09d}"


def _numbers(a: np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(a))


def _vehicle_attitude(pitch: np.ndarray, roll: np.ndarray, R_bc_mount: np.ndarray) -> np.ndarray:
    """(N, 2) OXTS (pitch, roll): Ry(pitch) Rx(roll) @ the mount gives each frame's camera attitude."""
    out = np.empty((len(pitch), 2))
    for k, (p, r) in enumerate(zip(pitch, roll, strict=True)):
        R = R_body_from_cam(float(p), float(r)) @ R_bc_mount.T  # = Rz Ry Rx of the vehicle, yaw ~ 0
        out[k] = -np.arcsin(np.clip(R[2, 0], -1, 1)), np.arctan2(R[2, 1], R[2, 2])
    return out


def write_kitti_raw(seq_dir: str | Path, root: str | Path, *, drive: int = 1,
                    imu_height_m: float = KITTI_IMU_HEIGHT_M) -> Path:
    """Write the simulated sequence ``seq_dir`` (with its truth.csv) as a KITTI raw drive under ``root``
    and return the drive folder (``root/<date>/<date>_drive_<drive>_sync``)."""
    seq_dir = Path(seq_dir)
    seq = load_sequence(seq_dir)
    tr = load_truth(seq_dir)
    intr = seq.camera.intrinsics
    if any(abs(d) > 0 for d in intr.distortion):
        raise InputError(seq_dir / "sequence.yaml", "the camera has distortion; KITTI raw images are rectified",
                         field="camera.distortion")
    date = _dt.datetime.fromtimestamp(float(tr.t[0]), tz=_dt.timezone.utc).strftime("%Y_%m_%d")
    day = Path(root) / date
    final = day / f"{date}_drive_{drive:04d}_sync"
    if final.exists():
        raise InputError(final, "already exists; expected a new drive folder")
    p0, r0 = float(np.median(tr.pitch_rad)), float(np.median(tr.roll_rad))
    R_bc = R_body_from_cam(p0, r0)
    cam_in_imu = np.array([0.0, 0.0, seq.camera.height_m - imu_height_m])
    calib = _calibration(seq, R_bc, cam_in_imu)
    for name, text in calib.items():  # a day's calibration is shared by its drives: never changed
        if (day / name).exists() and (day / name).read_text() != text:
            raise InputError(day / name, "holds another calibration; expected this drive's (write it elsewhere)")
    d = day / f".{final.name}.partial"  # built whole, then renamed: an interrupted write leaves no drive
    shutil.rmtree(d, ignore_errors=True)
    try:
        for sub in ("oxts/data", "image_02/data"):
            (d / sub).mkdir(parents=True)
        _write_frames(seq, seq_dir, tr, d, R_bc, cam_in_imu)
        for name, text in calib.items():
            tmp = day / f".{name}.partial"
            tmp.write_text(text)
            os.replace(tmp, day / name)
        os.rename(d, final)
    except BaseException:
        shutil.rmtree(d, ignore_errors=True)
        raise
    return final


def _calibration(seq: Sequence, R_bc: np.ndarray, cam_in_imu: np.ndarray) -> dict[str, str]:
    """The day's three calibration files: camera 2 = rectified camera 0, the IMU ``cam_in_imu`` below the
    camera with the body's axes, the velodyne where the sequence says (else at the IMU)."""
    intr = seq.camera.intrinsics
    K = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1.0]])
    T_cam_imu = np.eye(4)
    T_cam_imu[:3, :3], T_cam_imu[:3, 3] = R_bc.T, -R_bc.T @ cam_in_imu
    T_body_lidar = seq.meta.lidar.T_body_from_lidar if seq.meta.lidar is not None else np.eye(4)
    T_imu_velo = np.eye(4)
    T_imu_velo[:3, 3] = cam_in_imu
    T_imu_velo = T_imu_velo @ T_body_lidar  # body origin = the camera centre
    T_velo_imu = np.linalg.inv(T_imu_velo)
    T_cam_velo = T_cam_imu @ T_imu_velo
    size = np.array([intr.width, intr.height], float)
    P = np.concatenate([K, np.zeros((3, 1))], axis=1)
    cc = ["calib_time: 01-Jan-2000 00:00:00", "corner_dist: 9.950000e-02"]
    for cam in ("00", "02"):
        cc += [f"S_{cam}: {_numbers(size)}", f"K_{cam}: {_numbers(K)}", f"D_{cam}: {_numbers(np.zeros(5))}",
               f"R_{cam}: {_numbers(np.eye(3))}", f"T_{cam}: {_numbers(np.zeros(3))}",
               f"S_rect_{cam}: {_numbers(size)}", f"R_rect_{cam}: {_numbers(np.eye(3))}",
               f"P_rect_{cam}: {_numbers(P)}"]
    return {"calib_cam_to_cam.txt": "\n".join(cc) + "\n",
            "calib_imu_to_velo.txt": f"calib_time: 01-Jan-2000 00:00:00\nR: {_numbers(T_velo_imu[:3, :3])}\n"
                                     f"T: {_numbers(T_velo_imu[:3, 3])}\n",
            "calib_velo_to_cam.txt": f"calib_time: 01-Jan-2000 00:00:00\nR: {_numbers(T_cam_velo[:3, :3])}\n"
                                     f"T: {_numbers(T_cam_velo[:3, 3])}\n"
                                     "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n"}


def _write_frames(seq: Sequence, seq_dir: Path, tr: Truth, d: Path, R_bc: np.ndarray, cam_in_imu: np.ndarray
                  ) -> None:
    """OXTS (one record per frame, the IMU under the truth's camera, the attitude beyond the mount), the
    images as PNG and the scans into the drive folder ``d``."""
    att = _vehicle_attitude(tr.pitch_rad, tr.roll_rad, R_bc)
    lever = rot_zyx(tr.yaw, att[:, 0], att[:, 1]) @ cam_in_imu  # the importer's: IMU + R @ lever = camera
    lon, lat = seq.working.to_lonlat(tr.x - lever[:, 0], tr.y - lever[:, 1])
    ve, vn = np.gradient(tr.x, tr.t), np.gradient(tr.y, tr.t)
    (d / "oxts" / "dataformat.txt").write_text("".join(f"{name}: OXTS field {k + 1}\n"
                                                       for k, name in enumerate(OXTS_FIELDS)))
    stamps = "".join(kitti_time(float(t)) + "\n" for t in tr.t)
    for k in range(len(tr.t)):
        rec = np.zeros(len(OXTS_FIELDS))
        rec[:6] = lat[k], lon[k], 100.0, att[k, 1], att[k, 0], tr.yaw[k]
        rec[6:9] = vn[k], ve[k], np.hypot(ve[k], vn[k])
        rec[23:] = 0.02, 0.02, 4, 10, 5, 5, 6  # accuracies (m, m/s), navstat, satellites, modes
        (d / "oxts" / "data" / f"{k:010d}.txt").write_text(" ".join(repr(float(v)) for v in rec) + "\n")
    (d / "oxts" / "timestamps.txt").write_text(stamps)

    # --- images and scans, numbered by row
    (d / "image_02" / "timestamps.txt").write_text(stamps)
    for k in range(len(seq)):
        if not cv2.imwrite(str(d / "image_02" / "data" / f"{k:010d}.png"), seq.read_image(k)):
            raise InputError(d / "image_02" / "data", "could not write a PNG")
    if seq.meta.lidar is not None and seq.frames.lidar is not None:
        (d / "velodyne_points" / "data").mkdir(parents=True)
        (d / "velodyne_points" / "timestamps.txt").write_text(stamps)
        for k, rel in enumerate(seq.frames.lidar):
            if rel:
                shutil.copyfile(seq_dir / rel, d / "velodyne_points" / "data" / f"{k:010d}.bin")
