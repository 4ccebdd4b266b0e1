"""KITTI raw drives -> skyfix sequence folders (v1, docs/sequence-format.md).

A drive folder (``2011_09_26_drive_0001_sync``) holds ``oxts/`` (``dataformat.txt``,
``timestamps.txt``, ``data/0000000000.txt``...: one GPS/IMU record of 30 numbers per frame),
``image_02/`` (``timestamps.txt``, ``data/*.png``: the left colour camera, rectified in *_sync
drives) and ``velodyne_points/`` (``timestamps*.txt``, ``data/*.bin``). The day's calibration
(``calib_cam_to_cam.txt``, ``calib_imu_to_velo.txt``, ``calib_velo_to_cam.txt``) sits beside the
drive or one or two folders above it.

What the sequence gets:

- **body frame**: origin at camera 2's optical centre, axes those of the OXTS/IMU (x forward, y
  left, z up; the IMU is mounted level, as the KITTI setup says). ``T_body_from_lidar`` =
  ``T_body_from_imu @ inv(T_velo_from_imu)``.
- **camera**: ``P_rect_02`` (fx, fy, cx, cy; no distortion: the images are rectified) and the size
  ``S_rect_02``, scaled per axis to the images' size where they were resized; the height above the
  ground = ``imu_height_m`` (0.93 m in the KITTI setup drawing, Geiger et al. 2013) + camera 2's
  height above the IMU from the calibration (about 1.65 m in all); ``pitch_deg``/``roll_deg`` of the
  mount from ``R_rect_00 @ R_cam0_from_velo @ R_velo_from_imu`` (the vehicle assumed level; per-frame
  values in truth.csv).
- **reference.csv**: the OXTS (RTK-grade) position of the camera centre (IMU position + the rotated
  lever arm, ``R = Rz(yaw) Ry(pitch) Rx(roll)`` as in the KITTI devkit), easting/northing in the UTM
  zone of the first record (the working ``crs``), at the OXTS times.
- **gps.csv**: a consumer-grade 1 Hz track made from the reference (:class:`GpsNoise`, seeded).
- **truth.csv** (an extra file, ignored by the loader; the simulator's layout): per frame
  ``frame,t,x,y,yaw,pitch_deg,roll_deg,height_m``, OXTS interpolated at the frame times.
- **frames.csv**, ``images/`` (PNG bytes copied unchanged), ``lidar/`` (``.bin`` copied) and the
  orthophoto given by the user (``aerial=``, copied: a GeoTIFF, or a PNG/JPEG with its JSON).

Times: KITTI writes ``YYYY-MM-DD HH:MM:SS.nnnnnnnnn`` (local time of the recording; taken here as
UTC, which only shifts the epoch: every file of a drive shares the clock). They are parsed exactly
(integer seconds + nanoseconds) into float64 Unix seconds.
"""

from __future__ import annotations

import datetime as _dt
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusion.core.camera import CameraMount, Intrinsics
from fusion.core.errors import InputError
from fusion.core.geodesy import WorkingFrame
from fusion.io.csvtable import write_csv
from fusion.io.outdir import check_output_folder
from fusion.io.sequence import (
    Frames,
    GpsTrack,
    LidarMeta,
    Reference,
    SequenceMeta,
    staged_folder,
    write_frames_csv,
    write_gps_csv,
    write_reference_csv,
    write_sequence_yaml,
)

#: the 30 OXTS values in file order (dataformat.txt; its third acceleration is misnamed "ay")
OXTS_FIELDS = ("lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu", "ax", "ay", "az", "af",
               "al", "au", "wx", "wy", "wz", "wf", "wl", "wu", "pos_accuracy", "vel_accuracy", "navstat",
               "numsats", "posmode", "velmode", "orimode")
CALIB_FILES = ("calib_cam_to_cam.txt", "calib_imu_to_velo.txt", "calib_velo_to_cam.txt")
#: the IMU's height above the road in the KITTI recording platform drawing (m)
KITTI_IMU_HEIGHT_M = 0.93


# ---------------------------------------------------------------------------------------------
# timestamps
# ---------------------------------------------------------------------------------------------
def parse_kitti_time(text: str, *, path: Path | None = None, line: int | None = None) -> float:
    """'YYYY-MM-DD HH:MM:SS.nnnnnnnnn' -> float64 seconds since 1970-01-01 (taken as UTC)."""
    s = text.strip()
    head, _, frac = s.partition(".")
    try:
        base = _dt.datetime.strptime(head, "%Y-%m-%d %H:%M:%S").replace(tzinfo=_dt.timezone.utc)
        if frac and not frac.isdigit():
            raise ValueError(frac)
    except ValueError:
        raise InputError(path, f"expected a time 'YYYY-MM-DD HH:MM:SS.nnnnnnnnn', got {s!r}", line=line) from None
    whole = int(base.timestamp())
    return float(whole) + (int(frac) / 10 ** len(frac) if frac else 0.0)


def read_timestamps(path: Path) -> np.ndarray:
    """A KITTI timestamps.txt -> (N,) float64 seconds; InputError naming the line."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "timestamps file not found")
    out = [parse_kitti_time(s, path=path, line=k) for k, s in enumerate(path.read_text().splitlines(), start=1)
           if s.strip()]
    return np.array(out, dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# calibration
# ---------------------------------------------------------------------------------------------
def read_calib_file(path: Path) -> dict[str, np.ndarray]:
    """``key: numbers`` lines -> {key: float64 array}; non-numeric values (calib_time) are skipped."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "calibration file not found")
    out: dict[str, np.ndarray] = {}
    for k, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, vals = line.partition(":")
        if not sep:
            raise InputError(path, f"expected 'key: values', got {line[:60]!r}", line=k)
        try:
            out[key.strip()] = np.array([float(v) for v in vals.split()], dtype=np.float64)
        except ValueError:
            continue
    return out


def _need(path: Path, d: dict[str, np.ndarray], key: str, n: int) -> np.ndarray:
    if key not in d:
        raise InputError(path, f"missing key; expected {n} numbers", field=key)
    if d[key].size != n:
        raise InputError(path, f"{d[key].size} numbers; expected {n}", field=key)
    return d[key]


def _rt(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R.reshape(3, 3)
    T[:3, 3] = t.ravel()
    return T


def find_calib_dir(drive: Path) -> Path:
    """The folder holding the three calib files: the drive, its parent or its grandparent."""
    for d in (drive, drive.parent, drive.parent.parent):
        if all((d / f).exists() for f in CALIB_FILES):
            return d
    raise InputError(drive, f"no {', '.join(CALIB_FILES)} beside the drive or up to two folders above it")


def mount_angles(R_body_from_cam: np.ndarray) -> tuple[float, float]:
    """(pitch_rad, roll_rad) of a camera rotation in skyfix's convention (fusion/core/camera.py):
    pitch from the optical axis' downward tilt, roll from the camera x axis' rise."""
    pitch = float(np.arcsin(np.clip(-R_body_from_cam[2, 2], -1, 1)))
    roll = float(np.arcsin(np.clip(R_body_from_cam[2, 0] / np.cos(pitch), -1, 1)))
    return pitch, roll


@dataclass(frozen=True)
class KittiCalib:
    """The calibration of a KITTI day, reduced to what a skyfix sequence needs (see the module).

    ``T_imu_from_cam``: rectified camera 2 in the IMU frame (4x4); ``T_velo_from_imu``;
    ``P_rect_02`` (3x4); ``size`` (width, height) of the rectified images."""

    P_rect_02: np.ndarray
    size: tuple[int, int]
    T_imu_from_cam: np.ndarray
    T_velo_from_imu: np.ndarray
    folder: Path

    @property
    def intrinsics(self) -> Intrinsics:
        P = self.P_rect_02
        return Intrinsics(self.size[0], self.size[1], float(P[0, 0]), float(P[1, 1]), float(P[0, 2]), float(P[1, 2]))

    @property
    def cam_in_imu_m(self) -> np.ndarray:
        """Camera 2's optical centre in the IMU frame (m)."""
        return self.T_imu_from_cam[:3, 3].copy()

    @property
    def T_body_from_imu(self) -> np.ndarray:
        return _rt(np.eye(3), -self.cam_in_imu_m)

    @property
    def T_body_from_velo(self) -> np.ndarray:
        return self.T_body_from_imu @ np.linalg.inv(self.T_velo_from_imu)

    @property
    def R_body_from_cam(self) -> np.ndarray:
        return self.T_imu_from_cam[:3, :3].copy()

    def camera_height_m(self, imu_height_m: float = KITTI_IMU_HEIGHT_M) -> float:
        return float(imu_height_m + self.cam_in_imu_m[2])


def read_calibration(drive_or_dir: str | Path) -> KittiCalib:
    """Read the three calibration files found for a drive (or in a folder)."""
    d = find_calib_dir(Path(drive_or_dir))
    p_cc, p_iv, p_vc = (d / f for f in CALIB_FILES)
    cc, iv, vc = read_calib_file(p_cc), read_calib_file(p_iv), read_calib_file(p_vc)
    P2 = _need(p_cc, cc, "P_rect_02", 12).reshape(3, 4)
    S2 = _need(p_cc, cc, "S_rect_02", 2)
    R_rect = _need(p_cc, cc, "R_rect_00", 9).reshape(3, 3)
    T_velo_imu = _rt(_need(p_iv, iv, "R", 9), _need(p_iv, iv, "T", 3))
    T_cam0_velo = _rt(_need(p_vc, vc, "R", 9), _need(p_vc, vc, "T", 3))
    K = P2[:, :3]
    T_cam2_rect0 = _rt(np.eye(3), np.linalg.solve(K, P2[:, 3]))  # P_rect_02 = K [I | t]
    T_cam2_imu = T_cam2_rect0 @ _rt(R_rect, np.zeros(3)) @ T_cam0_velo @ T_velo_imu
    return KittiCalib(P2, (int(round(S2[0])), int(round(S2[1]))), np.linalg.inv(T_cam2_imu), T_velo_imu, d)


# ---------------------------------------------------------------------------------------------
# OXTS
# ---------------------------------------------------------------------------------------------
@dataclass
class Oxts:
    """OXTS records: ``t`` (N,) s and each of OXTS_FIELDS as an (N,) array in ``values``
    (degrees for lat/lon, metres, radians: roll/pitch/yaw, yaw 0 = east, CCW)."""

    t: np.ndarray
    values: dict[str, np.ndarray] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.values[key]

    def __len__(self) -> int:
        return len(self.t)


def read_oxts(drive: str | Path) -> Oxts:
    """``drive/oxts``: timestamps.txt and data/*.txt (one record each, file k = timestamp line k)."""
    d = Path(drive) / "oxts"
    fmt = d / "dataformat.txt"
    if fmt.exists():
        n_fmt = sum(1 for s in fmt.read_text().splitlines() if ":" in s)
        if n_fmt != len(OXTS_FIELDS):
            raise InputError(fmt, f"{n_fmt} fields; the KITTI OXTS format has {len(OXTS_FIELDS)}")
    t = read_timestamps(d / "timestamps.txt")
    files = sorted((d / "data").glob("*.txt"))
    if not files:
        raise InputError(d / "data", "no OXTS records (*.txt)")
    if len(files) > len(t):
        raise InputError(d / "timestamps.txt", f"{len(t)} times for {len(files)} OXTS records")
    rows = []
    for f in files:
        vals = f.read_text().split()
        if len(vals) != len(OXTS_FIELDS):
            raise InputError(f, f"{len(vals)} values; an OXTS record has {len(OXTS_FIELDS)}", line=1)
        try:
            rows.append([float(v) for v in vals])
        except ValueError:
            raise InputError(f, "expected numbers", line=1) from None
    idx = [int(f.stem) for f in files]
    a = np.array(rows)
    return Oxts(t[idx], {k: a[:, n] for n, k in enumerate(OXTS_FIELDS)}, files)


def rot_zyx(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N, 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll), the KITTI devkit's OXTS orientation."""
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    R = np.empty((len(yaw), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sp, cp * sr, cp * cr
    return R


def camera_track(oxts: Oxts, calib: KittiCalib, working: WorkingFrame) -> dict[str, np.ndarray]:
    """Per OXTS record: camera centre ``x``, ``y`` (working CRS, m), ``yaw`` (rad), and the camera's
    ``pitch``/``roll`` (rad, skyfix convention) = mount combined with the vehicle's attitude."""
    ex, ny = working.to_xy(oxts["lon"], oxts["lat"])
    R = rot_zyx(oxts["yaw"], oxts["pitch"], oxts["roll"])
    lever = R @ calib.cam_in_imu_m
    R_level_from_vehicle = rot_zyx(np.zeros(len(oxts)), oxts["pitch"], oxts["roll"])
    att = np.array([mount_angles(Rl @ calib.R_body_from_cam) for Rl in R_level_from_vehicle])
    return {"x": ex + lever[:, 0], "y": ny + lever[:, 1], "yaw": oxts["yaw"].copy(), "pitch": att[:, 0],
            "roll": att[:, 1]}


# ---------------------------------------------------------------------------------------------
# consumer GPS
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GpsNoise:
    """A consumer receiver's error, per axis (east, north), sampled at ``rate_hz``:

    - a first-order Gauss-Markov bias, stationary sigma ``bias_sigma_m``, time constant
      ``bias_tau_s``: ``b_k = phi b_(k-1) + sqrt(1 - phi^2) sigma w``, ``phi = exp(-dt / tau)``;
    - white noise ``white_sigma_m``;
    - bursts (multipath jumps): start as a Poisson process of ``burst_rate_per_min``, last a uniform
      ``burst_duration_s`` range, and add a constant offset of sigma ``burst_sigma_m`` per axis.

    The receiver's reported ``sigma_h`` is ``hypot(bias_sigma, white_sigma)`` times a log-normal
    factor (sigma 0.3): a hint that does not know about the bursts, as phones' often do not."""

    rate_hz: float = 1.0
    bias_sigma_m: float = 3.0
    bias_tau_s: float = 60.0
    white_sigma_m: float = 1.0
    burst_rate_per_min: float = 0.5
    burst_duration_s: tuple[float, float] = (3.0, 10.0)
    burst_sigma_m: float = 8.0


def simulate_gps(t_s: np.ndarray, x_m: np.ndarray, y_m: np.ndarray, noise: GpsNoise,
                 seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample the true track (t, x, y: working CRS, m) at ``noise.rate_hz`` from its first time and
    add the noise -> (t, x, y, sigma_h) of the GPS fixes."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / noise.rate_hz
    tg = t_s[0] + np.arange(0.0, t_s[-1] - t_s[0] + 1e-9, dt)
    xt, yt = np.interp(tg, t_s, x_m), np.interp(tg, t_s, y_m)
    n = len(tg)
    phi = np.exp(-dt / noise.bias_tau_s)
    b = np.zeros((n, 2))
    b[0] = rng.normal(0.0, noise.bias_sigma_m, 2)
    for k in range(1, n):
        b[k] = phi * b[k - 1] + np.sqrt(1 - phi * phi) * noise.bias_sigma_m * rng.normal(size=2)
    e = b + rng.normal(0.0, noise.white_sigma_m, (n, 2))
    t_burst = 0.0  # the next burst's start, s after the first fix
    while True:
        t_burst += rng.exponential(60.0 / noise.burst_rate_per_min) if noise.burst_rate_per_min > 0 else np.inf
        if not np.isfinite(t_burst) or t_burst > tg[-1] - tg[0]:
            break
        dur = rng.uniform(*noise.burst_duration_s)
        sel = (tg - tg[0] >= t_burst) & (tg - tg[0] < t_burst + dur)
        e[sel] += rng.normal(0.0, noise.burst_sigma_m, 2)
    sig = np.hypot(noise.bias_sigma_m, noise.white_sigma_m) * np.exp(rng.normal(0.0, 0.3, n))
    return tg, xt + e[:, 0], yt + e[:, 1], sig


# ---------------------------------------------------------------------------------------------
# the converter
# ---------------------------------------------------------------------------------------------
def _copy_aerial(aerial: Path, out: Path) -> None:
    aerial = Path(aerial)
    if not aerial.exists():
        raise InputError(aerial, "orthophoto not found")
    ext = aerial.suffix.lower()
    if ext in (".tif", ".tiff"):
        shutil.copyfile(aerial, out / "aerial.tif")
        return
    if ext not in (".png", ".jpg", ".jpeg"):
        raise InputError(aerial, f"unsupported orthophoto {ext!r}; expected .tif, or .png/.jpg with a .json")
    js = next((p for p in (aerial.with_suffix(".json"), aerial.parent / "aerial.json") if p.exists()), None)
    if js is None:
        raise InputError(aerial, "no georeference: expected a .json beside it ({crs, transform})")
    try:
        json.loads(js.read_text())
    except json.JSONDecodeError as e:
        raise InputError(js, f"not valid JSON ({e.msg})", line=e.lineno) from None
    shutil.copyfile(aerial, out / f"aerial{'.png' if ext == '.png' else '.jpg'}")
    shutil.copyfile(js, out / "aerial.json")


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's header (its IHDR chunk), without decoding the image."""
    with open(path, "rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise InputError(path, "not a PNG image")
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def image_intrinsics(calib: KittiCalib, pngs: list[Path]) -> Intrinsics:
    """The calibration's camera for the drive's images: ``P_rect_02`` as it is for images of ``S_rect_02``'s
    size, scaled per axis (pixel centres kept) for images resized to another; all images one size."""
    sizes = {p: png_size(p) for p in pngs}
    w, h = sizes[pngs[0]]
    odd = next((p for p, wh in sizes.items() if wh != (w, h)), None)
    if odd is not None:
        raise InputError(odd, f"{sizes[odd][0]}x{sizes[odd][1]} px; the drive's first image is {w}x{h}")
    K = calib.intrinsics
    if (w, h) == (K.width, K.height):
        return K
    sx, sy = w / K.width, h / K.height
    return Intrinsics(w, h, K.fx * sx, K.fy * sy, (K.cx + 0.5) * sx - 0.5, (K.cy + 0.5) * sy - 0.5, K.distortion)


def convert_kitti_raw(drive: str | Path, out: str | Path, *, aerial: str | Path | None = None, seed: int = 0,
                      noise: GpsNoise | None = None, imu_height_m: float = KITTI_IMU_HEIGHT_M,
                      lidar: bool = True, max_frames: int | None = None, name: str | None = None,
                      force: bool = False) -> Path:
    """Write the KITTI raw ``drive`` as a sequence folder ``out`` (whole or not at all) and return it.

    ``seed`` drives the GPS noise (:class:`GpsNoise`); ``lidar`` copies velodyne scans where the
    drive has them; ``max_frames`` keeps the first frames only; ``force`` replaces a previous skyfix output
    at ``out`` (:func:`fusion.io.outdir.staged_folder`; anything else there is refused)."""
    drive = Path(drive)
    if not drive.is_dir():
        raise InputError(drive, "not a folder; expected a KITTI raw drive (oxts/, image_02/, ...)")
    check_output_folder(out, force=force)  # refused before the drive is read, not after
    calib = read_calibration(drive)
    oxts = read_oxts(drive)
    if len(oxts) < 2:
        raise InputError(drive / "oxts" / "data", f"{len(oxts)} OXTS record(s); a sequence needs at least 2")
    img_dir = drive / "image_02"
    t_img = read_timestamps(img_dir / "timestamps.txt")
    pngs = sorted((img_dir / "data").glob("*.png"))
    if not pngs:
        raise InputError(img_dir / "data", "no images (*.png)")
    idx = np.array([int(p.stem) for p in pngs])
    if idx.max() >= len(t_img):
        raise InputError(img_dir / "timestamps.txt", f"{len(t_img)} times; image {pngs[-1].name} needs more")
    if max_frames is not None:
        pngs, idx = pngs[:max_frames], idx[:max_frames]
    t_frames = t_img[idx]
    bins: list[Path | None] = [None] * len(idx)
    if lidar and (drive / "velodyne_points" / "data").is_dir():
        for n, k in enumerate(idx):
            p = drive / "velodyne_points" / "data" / f"{k:010d}.bin"
            bins[n] = p if p.exists() else None
    has_lidar = any(b is not None for b in bins)

    working = WorkingFrame.utm_for(float(oxts["lon"][0]), float(oxts["lat"][0]))
    cam = camera_track(oxts, calib, working)
    yaw_u = np.unwrap(cam["yaw"])
    truth = {k: np.interp(t_frames, oxts.t, v) for k, v in (("x", cam["x"]), ("y", cam["y"]), ("yaw", yaw_u),
                                                             ("pitch", cam["pitch"]), ("roll", cam["roll"]))}
    height = calib.camera_height_m(imu_height_m)
    p0, r0 = mount_angles(calib.R_body_from_cam)
    mount = CameraMount(image_intrinsics(calib, pngs), height, float(np.rad2deg(p0)), float(np.rad2deg(r0)))
    meta = SequenceMeta(name or drive.name, mount, working.name,
                        LidarMeta("kitti-bin", calib.T_body_from_velo) if has_lidar else None)
    tg, xg, yg, sg = simulate_gps(oxts.t, cam["x"], cam["y"], noise or GpsNoise(), seed)
    lon, lat = working.to_lonlat(xg, yg)
    alt = np.interp(tg, oxts.t, oxts["alt"])

    images = [f"images/{int(k):06d}.png" for k in idx]
    lidars = [f"lidar/{int(k):06d}.bin" if b is not None else "" for k, b in zip(idx, bins, strict=True)]
    frames = Frames(idx.astype(np.int64), t_frames, images, lidars if has_lidar else None)
    with staged_folder(Path(out), force=force, command="import-kitti") as tmp:
        write_sequence_yaml(tmp, meta)
        write_frames_csv(tmp, frames)
        write_gps_csv(tmp, GpsTrack(tg, np.asarray(lat), np.asarray(lon), alt, sg))
        write_reference_csv(tmp, Reference(oxts.t, cam["x"], cam["y"]))
        write_csv(tmp / "truth.csv", ["frame", "t", "x", "y", "yaw", "pitch_deg", "roll_deg", "height_m"],
                  [[int(f), float(t), float(truth["x"][n]), float(truth["y"][n]),
                    float((truth["yaw"][n] + np.pi) % (2 * np.pi) - np.pi), float(np.rad2deg(truth["pitch"][n])),
                    float(np.rad2deg(truth["roll"][n])), height] for n, (f, t) in enumerate(zip(idx, t_frames,
                                                                                                strict=True))])
        (tmp / "images").mkdir()
        for p, rel in zip(pngs, images, strict=True):
            shutil.copyfile(p, tmp / rel)
        if has_lidar:
            (tmp / "lidar").mkdir()
            for b, rel in zip(bins, lidars, strict=True):
                if b is not None:
                    shutil.copyfile(b, tmp / rel)
        if aerial is not None:
            _copy_aerial(Path(aerial), tmp)
    return Path(out)
