"""An action-camera video, its GNSS track (GPX or NMEA) and an orthophoto -> a v1 sequence folder.

The video's frames are sampled at ``rate_hz`` and put on the track's clock: the video starts at
``start_time`` (Unix seconds UTC, an ISO 8601 string or an aware datetime) or, when that is not
given, at the track's first time; ``time_offset_s`` is added in both cases: the video frame ``i``
gets ``t = start + time_offset_s + i / fps`` (a video whose first frame was taken 2 s after the
track's first fix needs ``time_offset_s=2``).
Frame ids are the video's frame indices, so a frame can be found again in the video. Frames
outside the track's time span are left out (counted in ``import.json``). The folder is staged and
checked with :func:`fusion.io.sequence.load_sequence` before it replaces ``out``: it is written
whole or not at all.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from fusion.core.camera import CameraMount, Intrinsics
from fusion.core.errors import InputError
from fusion.io.aerial import read_orthophoto
from fusion.io.csvtable import atomic_write_text
from fusion.io.geotrack import GeoTrack, read_gpx_track, read_nmea_track
from fusion.io.outdir import check_output_folder
from fusion.io.sequence import (
    Frames,
    GpsTrack,
    SequenceMeta,
    load_sequence,
    staged_folder,
    write_frames_csv,
    write_gps_csv,
    write_image,
    write_sequence_yaml,
)
from fusion.io.trajectory import detect_format
from fusion.io.validate import check_intrinsics, check_mount

CAMERA_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "hfov_deg", "distortion", "height_m", "pitch_deg",
               "roll_deg", "lever_arm_m")


@dataclass(frozen=True)
class ImportSummary:
    """What an import did (also written to ``import.json`` in the sequence folder)."""

    video: str
    track: str
    aerial: str
    fps: float
    rate_hz: float
    video_start_s: float
    video_frames_read: int
    frames_written: int
    frames_outside_track: int
    gps_points: int
    track_lines_skipped: int


def read_track(path: str | Path) -> GeoTrack:
    """A GPX or NMEA track (by extension or content); InputError for anything else."""
    path = Path(path)
    fmt = detect_format(path)
    if fmt == "gpx":
        return read_gpx_track(path)
    if fmt == "nmea":
        return read_nmea_track(path)
    raise InputError(path, f"expected a GPX or NMEA track, got a {fmt} file")


def _start_seconds(start_time: float | str | datetime | None, track: GeoTrack) -> float:
    if start_time is None:
        return float(track.t[0])
    if isinstance(start_time, datetime):
        if start_time.tzinfo is None:
            raise InputError(None, f"start_time {start_time.isoformat()} has no time zone; give UTC explicitly",
                             field="start_time")
        return start_time.timestamp()
    if isinstance(start_time, str):
        s = start_time.strip()
        try:
            return float(s)
        except ValueError:
            pass
        try:
            dt = datetime.fromisoformat(s[:-1] + "+00:00" if s.endswith("Z") else s)
        except ValueError:
            raise InputError(None, f"expected Unix seconds or an ISO 8601 time, got {start_time!r}",
                             field="start_time") from None
        return (dt if dt.tzinfo else dt.replace(tzinfo=timezone.utc)).timestamp()
    return float(start_time)


def _camera_mount(camera: dict[str, Any], width: int, height: int, video: Path) -> CameraMount:
    unknown = sorted(set(camera) - set(CAMERA_KEYS))
    if unknown:
        raise InputError(None, f"unknown key(s) {', '.join(unknown)}; expected some of {', '.join(CAMERA_KEYS)}",
                         field=f"camera.{unknown[0]}")
    for key, actual in (("width", width), ("height", height)):
        if key in camera and int(camera[key]) != actual:
            raise InputError(video, f"camera.{key} is {camera[key]} but the video's frames are {width}x{height}",
                             field=f"camera.{key}")
    if "height_m" not in camera:
        raise InputError(None, "missing: the camera's optical centre above the ground in metres", field="camera.height_m")
    h_m = float(camera["height_m"])
    dist = tuple((list(camera.get("distortion") or []) + [0.0] * 5)[:5])
    pin = [camera.get(k) for k in ("fx", "fy", "cx", "cy")]
    if "hfov_deg" in camera:
        if any(v is not None for v in pin):
            raise InputError(None, "give either fx, fy, cx, cy or hfov_deg, not both", field="camera.hfov_deg")
        hfov = float(camera["hfov_deg"])
        if not 0 < hfov < 180:
            raise InputError(None, f"expected degrees in (0, 180), got {hfov}", field="camera.hfov_deg")
        intr = Intrinsics.from_hfov(width, height, hfov, dist)  # type: ignore[arg-type]
    else:
        if any(v is None for v in pin):
            missing = [k for k, v in zip(("fx", "fy", "cx", "cy"), pin, strict=True) if v is None]
            raise InputError(None, "the camera needs hfov_deg (skyfix import --hfov) or all of fx, fy, cx, cy "
                             "(pixels)", field=f"camera.{missing[0]}")
        fx, fy, cx, cy = (float(v) for v in pin)  # type: ignore[arg-type]
        check_intrinsics(None, width, height, fx, fy, cx, cy)
        intr = Intrinsics(width, height, fx, fy, cx, cy, dist)  # type: ignore[arg-type]
    lever = tuple(float(v) for v in camera.get("lever_arm_m", (0.0, 0.0, 0.0)))
    if len(lever) != 3:
        raise InputError(None, "expected 3 numbers (x forward, y left, z up)", field="camera.lever_arm_m")
    pitch = camera.get("pitch_deg")
    roll = camera.get("roll_deg")
    check_mount(None, h_m, pitch, roll, lever)
    return CameraMount(intr, h_m, None if pitch is None else float(pitch), None if roll is None else float(roll),
                       lever)  # type: ignore[arg-type]


def _scaled_mount(mount: CameraMount, size: tuple[int, int]) -> CameraMount:
    """The mount with intrinsics for the image resized to ``size`` (width, height) pixels."""
    k = mount.intrinsics
    sx, sy = size[0] / k.width, size[1] / k.height
    intr = Intrinsics(size[0], size[1], k.fx * sx, k.fy * sy, (k.cx + 0.5) * sx - 0.5, (k.cy + 0.5) * sy - 0.5,
                      k.distortion)
    return CameraMount(intr, mount.height_m, mount.pitch_deg, mount.roll_deg, mount.lever_arm_m)


def _copy_aerial(aerial: Path, dest: Path) -> None:
    read_orthophoto(aerial)  # validates the georeference before anything is copied
    ext = aerial.suffix.lower()
    if ext in (".tif", ".tiff"):
        shutil.copyfile(aerial, dest / "aerial.tif")
    elif ext in (".png", ".jpg", ".jpeg"):
        shutil.copyfile(aerial, dest / f"aerial{'.jpg' if ext == '.jpeg' else ext}")
        shutil.copyfile(aerial.with_suffix(".json"), dest / "aerial.json")
    else:
        raise InputError(aerial, "expected a GeoTIFF (.tif) or a PNG/JPEG with a .json georeference beside it")


def import_video(video: Path, track: Path, aerial: Path, out: Path, *, rate_hz: float, camera: dict[str, Any],
                 time_offset_s: float = 0.0, start_time: float | str | datetime | None = None,
                 name: str | None = None, crs: str | None = None, image_ext: str = ".jpg",
                 max_width: int | None = None, force: bool = False) -> Path:
    """Write the sequence folder ``out`` from a video, a GPX/NMEA track and an orthophoto; returns ``out``.

    ``rate_hz``: frames per second to keep (at most the video's rate); ``camera``: ``height_m`` and
    ``hfov_deg`` or ``fx, fy, cx, cy`` (pixels), optional ``width``/``height`` (checked against the
    video), ``distortion``, ``pitch_deg``, ``roll_deg``, ``lever_arm_m``; ``crs``: the working CRS
    written to sequence.yaml (default: the UTM zone of the first GPS fix); ``max_width``: frames wider
    than this many pixels are downscaled (aspect kept, INTER_AREA) and the intrinsics scaled with them
    (pixel-centre convention), so that 4K action-camera video does not become 4K sequences. ``out`` must
    be new or empty; ``force`` replaces a previous skyfix output (:func:`fusion.io.outdir.staged_folder`)."""
    import cv2

    video, track, aerial, out = Path(video), Path(track), Path(aerial), Path(out)
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise InputError(None, f"expected a positive rate in Hz, got {rate_hz}", field="rate_hz")
    if image_ext not in (".jpg", ".png"):
        raise InputError(None, f"expected '.jpg' or '.png', got {image_ext!r}", field="image_ext")
    if not video.is_file():
        raise InputError(video, "video not found" if not video.exists() else "is a folder; expected a video file")
    check_output_folder(out, force=force)  # before minutes of decoding, not after
    trk = read_track(track)
    if len(trk) < 2:
        raise InputError(track, f"the track has {len(trk)} point(s); expected at least 2")
    t_start = _start_seconds(start_time, trk) + float(time_offset_s)

    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise InputError(video, "cannot open the video (OpenCV has no decoder for it?)")
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if not (fps > 0 and math.isfinite(fps)):
            raise InputError(video, f"the video reports {fps} frames per second; expected a positive rate")
        mount = _camera_mount(camera, width, height, video)
        out_size = (width, height)
        if max_width is not None:
            if int(max_width) < 16:
                raise InputError(None, f"expected at least 16 pixels, got {max_width}", field="max_width")
            if width > max_width:
                out_size = (int(max_width), max(1, int(round(height * max_width / width))))
                mount = _scaled_mount(mount, out_size)
        step = max(1.0, fps / rate_hz)  # video frames per kept frame
        t_lo, t_hi = float(trk.t[0]), float(trk.t[-1])
        with staged_folder(out, force=force, command="import") as tmp:
            ids, times, images, outside, i = _write_frames(cap, tmp, video, (width, height), out_size, fps, step,
                                                           t_start, (t_lo, t_hi), image_ext)
            if i == 0:
                raise InputError(video, "no frame could be read from the video")
            if not ids:
                raise InputError(track, f"no video frame falls inside the track's time span [{t_lo:.3f}, "
                                 f"{t_hi:.3f}] s: the video runs [{t_start:.3f}, {t_start + i / fps:.3f}] s; "
                                 "check start_time / time_offset_s", field="time")
            write_frames_csv(tmp, Frames(np.array(ids, dtype=np.int64), np.array(times), images))
            write_gps_csv(tmp, GpsTrack(trk.t, trk.lat_deg, trk.lon_deg, trk.alt_m, trk.sigma_h_m))
            _copy_aerial(aerial, tmp)
            write_sequence_yaml(tmp, SequenceMeta(name if name is not None else video.stem, mount, crs))
            summary = ImportSummary(str(video), str(track), str(aerial), fps, float(rate_hz), t_start, i, len(ids),
                                    outside, len(trk), trk.skipped)
            atomic_write_text(tmp / "import.json", json.dumps(asdict(summary), indent=2) + "\n")
            load_sequence(tmp)  # the folder must satisfy the contract before it replaces `out`
    finally:
        cap.release()
    return out


def _write_frames(cap: Any, tmp: Path, video: Path, size: tuple[int, int], out_size: tuple[int, int], fps: float,
                  step: float, t_start: float, span: tuple[float, float], image_ext: str
                  ) -> tuple[list[int], list[float], list[str], int, int]:
    """Every ``step``-th frame of the open video ``cap`` whose time (``t_start + i / fps``) falls in the
    track's ``span``, written to ``tmp/images`` (resized to ``out_size``): (frame ids, times, image paths,
    kept frames outside the span, frames read)."""
    import cv2

    width, height = size
    ids: list[int] = []
    times: list[float] = []
    images: list[str] = []
    outside = 0
    i = 0
    next_keep = 0.0
    while cap.grab():
        if i >= next_keep - 1e-9:
            next_keep += step
            t = t_start + i / fps
            if span[0] <= t <= span[1]:
                ok, img = cap.retrieve()
                if not ok or img is None:
                    raise InputError(video, f"cannot decode frame {i}")
                if img.shape[1] != width or img.shape[0] != height:
                    raise InputError(video, f"frame {i} is {img.shape[1]}x{img.shape[0]}, "
                                     f"the video says {width}x{height}")
                if out_size != (width, height):
                    img = cv2.resize(img, out_size, interpolation=cv2.INTER_AREA)
                rel = f"images/{i:06d}{image_ext}"
                write_image(tmp, rel, img)
                ids.append(i)
                times.append(t)
                images.append(rel)
            else:
                outside += 1
        i += 1
    return ids, times, images, outside, i
