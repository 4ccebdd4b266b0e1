"""A GNSS track (WGS84) as the importer reads it from GPX or NMEA 0183, and the time helpers the
GPX / KML writers share. Every reader raises :class:`~fusion.core.errors.InputError` naming the file,
the line and the field."""

from __future__ import annotations

import math
import xml.parsers.expat
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from fusion.core.errors import InputError

#: a NMEA HDOP times this user-equivalent range error is the horizontal sigma hint (m)
NMEA_UERE_M = 2.5


@dataclass
class GeoTrack:
    """A GNSS track as read from GPX or NMEA: ``t`` (N,) Unix seconds (UTC), ``lat_deg``/``lon_deg``
    (N,) WGS84 degrees, ``alt_m`` (N,) or None, ``sigma_h_m`` (N,) a horizontal accuracy *hint* in
    metres (from GPX ``hdop`` or NMEA HDOP times :data:`NMEA_UERE_M`), NaN where unknown, or None.
    ``skipped`` counts lines dropped (bad checksum, no fix), ``warnings`` says why."""

    t: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray | None = None
    sigma_h_m: np.ndarray | None = None
    source: str = ""
    skipped: int = 0
    warnings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t)


# ---------------------------------------------------------------------------------------------
# times
# ---------------------------------------------------------------------------------------------
def iso_utc(t_s: float) -> str:
    """Unix seconds -> ISO 8601 UTC to the nearest millisecond, e.g. '2024-06-26T16:27:59.394Z'."""
    # whole milliseconds first: float seconds near 1.7e9 carry ~0.2 us of error, never a whole ms
    dt = datetime(1970, 1, 1, tzinfo=timezone.utc) + timedelta(milliseconds=round(t_s * 1000.0))
    return dt.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


#: a clock whose first time is at least this (s) is taken to be Unix time (1973 on)
UNIX_CLOCK_MIN_S = 1e8


def absolute_time_offset(t: np.ndarray, epoch_s: float | None) -> float | None:
    """What to add to a trajectory's ``t`` for Unix seconds: ``epoch_s`` where given, 0 where ``t``
    already looks like Unix time (>= :data:`UNIX_CLOCK_MIN_S`), else None (a relative clock has no date)."""
    if epoch_s is not None:
        return float(epoch_s)
    return 0.0 if len(t) and float(t[0]) >= UNIX_CLOCK_MIN_S else None


# ---------------------------------------------------------------------------------------------
# GPX
# ---------------------------------------------------------------------------------------------
def parse_iso_time(text: str) -> float:
    """ISO 8601 -> Unix seconds; 'Z' or no zone is UTC. ValueError when it is not ISO 8601."""
    s = text.strip()
    if s.endswith("Z") or s.endswith("z"):
        s = s[:-1] + "+00:00"
    dt = datetime.fromisoformat(s)
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.timestamp()


@dataclass
class _GpxPoint:
    kind: str
    line: int
    lat: float
    lon: float
    fields: dict[str, tuple[str, int]] = field(default_factory=dict)  # tag -> (text, line)


def _gpx_points(path: Path) -> list[_GpxPoint]:
    """Every ``trkpt`` and ``rtept`` of a GPX file with its lat/lon (checked) and the text of its ``ele``,
    ``time`` and ``hdop`` children, with line numbers."""
    points: list[_GpxPoint] = []
    stack: list[str] = []
    cur: list[_GpxPoint] = []  # the open point, if any
    text_buf: list[str] = []
    parser = xml.parsers.expat.ParserCreate()

    def local(name: str) -> str:
        return name.rsplit(":", 1)[-1].rsplit("}", 1)[-1]

    def start(name: str, attrs: dict[str, str]) -> None:
        tag = local(name)
        stack.append(tag)
        text_buf.clear()
        if tag in ("trkpt", "rtept"):
            line = parser.CurrentLineNumber
            vals = []
            for key in ("lat", "lon"):
                if key not in attrs:
                    raise InputError(path, f"<{tag}> has no '{key}' attribute", line=line, field=key)
                try:
                    vals.append(float(attrs[key]))
                except ValueError:
                    raise InputError(path, f"expected degrees, got {attrs[key]!r}", line=line, field=key) from None
            if not (abs(vals[0]) <= 90 and abs(vals[1]) <= 180):
                raise InputError(path, f"({vals[0]}, {vals[1]}) is not a WGS84 position", line=line, field="lat")
            cur.append(_GpxPoint(tag, line, vals[0], vals[1]))

    def chars(data: str) -> None:
        text_buf.append(data)

    def end(name: str) -> None:
        tag = local(name)
        stack.pop()
        if cur and tag in ("ele", "time", "hdop") and stack and stack[-1] == cur[-1].kind:
            cur[-1].fields[tag] = ("".join(text_buf).strip(), parser.CurrentLineNumber)
        if tag in ("trkpt", "rtept") and cur:
            points.append(cur.pop())
        text_buf.clear()

    parser.StartElementHandler = start
    parser.CharacterDataHandler = chars
    parser.EndElementHandler = end
    try:
        parser.Parse(path.read_bytes(), True)
    except xml.parsers.expat.ExpatError as e:
        raise InputError(path, f"not valid XML ({xml.parsers.expat.ErrorString(e.code)})", line=e.lineno) from None
    return points


def read_gpx_track(path: str | Path) -> GeoTrack:
    """GPX 1.0/1.1: every ``trkpt`` (else ``rtept``) with lat/lon attributes, ``ele``, ``time``
    (ISO 8601, required) and ``hdop`` (-> sigma hint ``hdop * NMEA_UERE_M``)."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    points = _gpx_points(path)
    use = "trkpt" if any(p.kind == "trkpt" for p in points) else "rtept"
    points = [p for p in points if p.kind == use]
    if not points:
        raise InputError(path, "no <trkpt> or <rtept> points; expected a GPX track")
    n = len(points)
    t = np.empty(n)
    alt = np.full(n, np.nan)
    sig = np.full(n, np.nan)
    for k, p in enumerate(points):
        if "time" not in p.fields:
            raise InputError(path, f"<{use}> has no <time>; the importer needs times", line=p.line, field="time")
        txt, ln = p.fields["time"]
        try:
            t[k] = parse_iso_time(txt)
        except ValueError:
            raise InputError(path, f"expected an ISO 8601 time, got {txt!r}", line=ln, field="time") from None
        for key, arr in (("ele", alt), ("hdop", sig)):
            if key in p.fields:
                txt, ln = p.fields[key]
                try:
                    arr[k] = float(txt)
                except ValueError:
                    raise InputError(path, f"expected a number, got {txt!r}", line=ln, field=key) from None
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if len(bad):
        k = int(bad[0]) + 1
        raise InputError(path, f"time {iso_utc(t[k])} is not after the previous point's {iso_utc(t[k - 1])}; "
                         "expected increasing times", line=points[k].line, field="time")
    sig = sig * NMEA_UERE_M
    lat = np.array([p.lat for p in points])
    lon = np.array([p.lon for p in points])
    return GeoTrack(t, lat, lon, None if np.all(np.isnan(alt)) else alt, None if np.all(np.isnan(sig)) else sig,
                    str(path))


# ---------------------------------------------------------------------------------------------
# NMEA 0183
# ---------------------------------------------------------------------------------------------
def _nmea_checksum_ok(s: str) -> bool | None:
    """True/False when the sentence has a '*hh' checksum, None when it has none."""
    if "*" not in s:
        return None
    body, _, cs = s[1:].partition("*")
    try:
        want = int(cs[:2], 16)
    except ValueError:
        return False
    got = 0
    for ch in body:
        got ^= ord(ch)
    return got == want


def _nmea_coord(value: str, hemi: str, is_lat: bool, path: Path, line: int) -> float:
    name = "lat" if is_lat else "lon"
    deg_digits = 2 if is_lat else 3
    try:
        deg = float(value[:deg_digits])
        minutes = float(value[deg_digits:])
    except ValueError:
        raise InputError(path, f"expected {'ddmm.mmmm' if is_lat else 'dddmm.mmmm'}, got {value!r}", line=line,
                         field=name) from None
    if minutes >= 60:
        raise InputError(path, f"minutes {minutes} >= 60 in {value!r}", line=line, field=name)
    v = deg + minutes / 60.0
    ok = ("N", "S") if is_lat else ("E", "W")
    if hemi not in ok:
        raise InputError(path, f"expected hemisphere {' or '.join(ok)}, got {hemi!r}", line=line, field=name)
    if hemi in ("S", "W"):
        v = -v
    if abs(v) > (90 if is_lat else 180):
        raise InputError(path, f"{v} is out of range", line=line, field=name)
    return v


def _nmea_tod(value: str, path: Path, line: int) -> float:
    try:
        hh, mm, ss = int(value[0:2]), int(value[2:4]), float(value[4:])
    except ValueError:
        raise InputError(path, f"expected hhmmss.ss, got {value!r}", line=line, field="time") from None
    if not (hh < 24 and mm < 60 and ss < 61):
        raise InputError(path, f"not a time of day: {value!r}", line=line, field="time")
    return hh * 3600 + mm * 60 + ss


@dataclass
class _NmeaEpoch:
    tod_s: float  # time of day, seconds
    line: int
    lat: float
    lon: float
    src: str  # 'GGA' or 'RMC': which sentence the position came from
    date: datetime | None = None
    hdop: float = math.nan
    alt_m: float = math.nan


def _nmea_float(value: str, name: str, path: Path, line: int) -> float:
    if not value:
        return math.nan
    try:
        return float(value)
    except ValueError:
        raise InputError(path, f"expected a number, got {value!r}", line=line, field=name) from None


def _nmea_sentence(f: list[str], path: Path, ln: int) -> _NmeaEpoch | None:
    """One GGA or RMC sentence's fields -> an epoch record, or None for no fix (GGA quality 0, RMC 'V')."""
    kind = f[0][2:]
    if len(f) < 10:
        raise InputError(path, f"{kind} needs at least 10 fields, got {len(f)}", line=ln)
    if kind == "GGA":
        if not f[6] or f[6] == "0" or not f[2]:
            return None
        return _NmeaEpoch(_nmea_tod(f[1], path, ln), ln, _nmea_coord(f[2], f[3], True, path, ln),
                          _nmea_coord(f[4], f[5], False, path, ln), "GGA",
                          hdop=_nmea_float(f[8], "hdop", path, ln), alt_m=_nmea_float(f[9], "alt", path, ln))
    if f[2] != "A":
        return None
    d = f[9]
    try:
        yy = int(d[4:6])
        date = datetime((1900 if yy >= 80 else 2000) + yy, int(d[2:4]), int(d[0:2]), tzinfo=timezone.utc)
    except (ValueError, IndexError):
        raise InputError(path, f"expected a date ddmmyy, got {d!r}", line=ln, field="date") from None
    return _NmeaEpoch(_nmea_tod(f[1], path, ln), ln, _nmea_coord(f[3], f[4], True, path, ln),
                      _nmea_coord(f[5], f[6], False, path, ln), "RMC", date)


def read_nmea_track(path: str | Path) -> GeoTrack:
    """NMEA 0183: ``$GPGGA``/``$GNGGA`` (position, altitude, HDOP) and ``$GPRMC``/``$GNRMC`` (position,
    date). Sentences of one epoch (same time of day) merge; GGA wins for position. The date comes
    from RMC (an epoch before the first RMC takes the first RMC's date; a time of day that jumps
    back by over 12 h without a new date rolls to the next day). Lines with a bad checksum, GGA
    without a fix and RMC with status V are skipped and counted. HDOP * :data:`NMEA_UERE_M` is the
    sigma hint. Two-digit years 80-99 are 19xx, 00-79 20xx."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    text = path.read_text(encoding="ascii", errors="replace")
    epochs: list[_NmeaEpoch] = []
    skipped = 0
    warnings: list[str] = []
    for ln, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s.startswith("$"):
            continue
        if _nmea_checksum_ok(s) is False:
            skipped += 1
            if len(warnings) < 10:
                warnings.append(f"{path}:{ln}: bad checksum, line skipped")
            continue
        f = s[1:].split("*")[0].split(",")
        if len(f[0]) != 5 or f[0][2:] not in ("GGA", "RMC"):
            continue
        rec = _nmea_sentence(f, path, ln)
        if rec is None:
            skipped += 1
            continue
        last = epochs[-1] if epochs else None
        if last is not None and abs(last.tod_s - rec.tod_s) < 1e-6:
            # the same epoch: GGA's position (with altitude and HDOP) wins; RMC adds the date
            if rec.src == "GGA" or last.src != "GGA":
                last.line, last.lat, last.lon, last.src = rec.line, rec.lat, rec.lon, rec.src
            if rec.date is not None:
                last.date = rec.date
            if not math.isnan(rec.hdop):
                last.hdop = rec.hdop
            if not math.isnan(rec.alt_m):
                last.alt_m = rec.alt_m
        else:
            epochs.append(rec)
    if not epochs:
        raise InputError(path, "no usable $--GGA or $--RMC sentence with a fix")
    first_date = next((e.date for e in epochs if e.date is not None), None)
    if first_date is None:
        raise InputError(path, "no $--RMC sentence: NMEA GGA has no date, so the track cannot be put on a clock")
    date = first_date
    day_offset = 0
    prev_tod: float | None = None
    t = np.empty(len(epochs))
    for k, e in enumerate(epochs):
        if e.date is not None:
            if e.date != date:
                date = e.date
                day_offset = 0
        elif prev_tod is not None and e.tod_s < prev_tod - 43200:
            day_offset += 1
        prev_tod = e.tod_s
        t[k] = (date + timedelta(days=day_offset)).timestamp() + e.tod_s
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if len(bad):
        k = int(bad[0]) + 1
        raise InputError(path, "time is not after the previous epoch; expected increasing times",
                         line=epochs[k].line, field="time")
    lat = np.array([e.lat for e in epochs])
    lon = np.array([e.lon for e in epochs])
    alt = np.array([e.alt_m for e in epochs])
    hdop = np.array([e.hdop for e in epochs])
    return GeoTrack(t, lat, lon, None if np.all(np.isnan(alt)) else alt,
                    None if np.all(np.isnan(hdop)) else hdop * NMEA_UERE_M, str(path), skipped, warnings)
