"""KML 2.2 for map tools (Google Earth, QGIS, GPS Visualizer): a trajectory as a time-stamped track.

The file holds one Document with two Placemarks: a ``gx:Track`` (one ``<when>`` and one
``<gx:coord>`` per pose, the standard KML way to carry per-point times; Google Earth's time slider
plays it) and a plain ``LineString`` of the same points, which every KML reader draws. Positions are
WGS84 longitude, latitude and altitude (z, metres, clamped to the ground: planar runs have z = 0).
Writes are atomic (:func:`fusion.io.csvtable.atomic_write_text`).
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import escape

from fusion.core.errors import InputError
from fusion.core.geodesy import WorkingFrame
from fusion.io.csvtable import atomic_write_text
from fusion.io.geotrack import absolute_time_offset, iso_utc
from fusion.io.trajectory import Trajectory

KML_NS = "http://www.opengis.net/kml/2.2"
GX_NS = "http://www.google.com/kml/ext/2.2"


def write_kml(path: str | Path, traj: Trajectory, working: WorkingFrame | None = None, *, name: str = "",
              epoch_s: float | None = None) -> bool:
    """Write ``traj`` as KML; returns whether per-point times were written.

    Times follow :func:`fusion.io.trajectory.write_gpx`: ``<when>`` is UTC ISO 8601 (to the ms) of
    ``t + epoch_s``; with ``epoch_s`` None, of ``t`` itself where it looks like Unix seconds (>= 1e8).
    A relative clock (small seconds, GPS seconds of week) has no date: then there is no gx:Track,
    only the LineString, and False is returned. ``working``: the CRS of ``traj.xyz`` (default
    ``traj.crs``)."""
    path = Path(path)
    if working is None:
        if not traj.crs:
            raise InputError(path, "cannot write WGS84: the trajectory has no CRS", field="crs")
        working = WorkingFrame(traj.crs)
    if len(traj) == 0:
        raise InputError(path, "cannot write an empty trajectory; expected at least one pose")
    lon, lat = working.to_lonlat(traj.xyz[:, 0], traj.xyz[:, 1])
    # repr keeps every digit of the degrees: far below a millimetre
    coords = [(repr(float(lon[k])), repr(float(lat[k])), repr(float(traj.xyz[k, 2]))) for k in range(len(traj))]
    offset = absolute_time_offset(traj.t, epoch_s)
    title = escape(name or path.stem)
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<kml xmlns="{KML_NS}" xmlns:gx="{GX_NS}">',
           "<Document>",
           f"  <name>{title}</name>",
           '  <Style id="skyfix-track"><IconStyle><scale>0.6</scale></IconStyle>'
           "<LineStyle><color>ff0000ff</color><width>3</width></LineStyle></Style>"]
    if offset is not None:
        out += ["  <Placemark>", f"    <name>{title} (track)</name>", "    <styleUrl>#skyfix-track</styleUrl>",
                "    <gx:Track>", "      <altitudeMode>clampToGround</altitudeMode>"]
        out += [f"      <when>{iso_utc(float(t) + offset)}</when>" for t in traj.t]
        out += [f"      <gx:coord>{a} {b} {c}</gx:coord>" for a, b, c in coords]
        out += ["    </gx:Track>", "  </Placemark>"]
    out += ["  <Placemark>", f"    <name>{title}</name>", "    <styleUrl>#skyfix-track</styleUrl>",
            "    <LineString>", "      <tessellate>1</tessellate>", "      <altitudeMode>clampToGround</altitudeMode>",
            "      <coordinates>", *(f"        {a},{b},{c}" for a, b, c in coords), "      </coordinates>",
            "    </LineString>", "  </Placemark>", "</Document>", "</kml>", ""]
    atomic_write_text(path, "\n".join(out))
    return offset is not None
