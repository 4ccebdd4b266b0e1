"""The front end's run files: fixes.csv (one row per frame) and odometry.csv (one row per pair).

fixes.csv: ``frame,t,status,x,y,sigma_x,sigma_y,cov_xy,matches,inliers,residual_px,score,aerial_cover`` —
status ``ok`` for a fix; any other value is the reason there is none (then x, y, ... are empty).
``aerial_cover``: the share of the BEV's ground on covered orthophoto pixels (at the fix; for a frame without
one, the largest share searched; empty where the frame never reached the aerial stage).
odometry.csv: ``frame_i,frame_j,dx,dy,dyaw,sigma_dx,sigma_dy,sigma_dyaw,source`` (body frame of
frame_i; extra optional columns ``cov_dxdy,cov_dxdyaw,cov_dydyaw`` carry the off-diagonal terms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusion.core.errors import InputError
from fusion.core.messages import show
from fusion.core.types import AbsoluteFix, FixQuality, OdometryDelta
from fusion.io.csvtable import read_csv, write_csv

#: positions beyond this are not metres of a working CRS (the Earth's circumference is 4e7 m)
MAX_COORD_M = 1e8
#: a sigma or a step beyond this is meaningless, and its square overflows the solver's arithmetic long before 1e308
MAX_SIGMA_M = 1e7

FIX_COLUMNS = ["frame", "t", "status", "x", "y", "sigma_x", "sigma_y", "cov_xy", "matches", "inliers",
               "residual_px", "score", "aerial_cover"]
ODO_COLUMNS = ["frame_i", "frame_j", "dx", "dy", "dyaw", "sigma_dx", "sigma_dy", "sigma_dyaw", "source",
               "cov_dxdy", "cov_dxdyaw", "cov_dydyaw"]


@dataclass(frozen=True)
class FrameStatus:
    """One frame's front-end outcome: ``status`` 'ok' with ``fix``, or the reason without one."""

    frame: int
    t: float
    status: str
    fix: AbsoluteFix | None = None
    aerial_cover: float | None = None  # share of the BEV's ground on covered orthophoto; None: not measured


def write_fixes_csv(path: Path, rows: list[FrameStatus]) -> None:
    out = []
    for r in rows:
        if r.fix is not None:
            f = r.fix
            q = f.quality
            out.append([r.frame, r.t, r.status, f.x, f.y, math.sqrt(f.cov[0, 0]), math.sqrt(f.cov[1, 1]),
                        f.cov[0, 1], q.matches, q.inliers, q.residual_px, q.score, r.aerial_cover])
        else:
            out.append([r.frame, r.t, r.status] + [None] * (len(FIX_COLUMNS) - 4) + [r.aerial_cover])
    write_csv(path, FIX_COLUMNS, out)


def read_fixes_csv(path: Path) -> list[FrameStatus]:
    """Read fixes.csv; rows with status 'ok' must have x, y, sigma_x, sigma_y."""
    table = read_csv(path, required=("frame", "t", "status"), allow_empty=True)
    fid = table.ints("frame")
    t = table.floats("t")
    status = table.strings("status")
    ok = [s == "ok" for s in status]
    shares = table.floats("aerial_cover", optional_empty=True) if table.has("aerial_cover") else np.full(len(fid), np.nan)
    cover = [float(c) if math.isfinite(c) else None for c in shares]
    out: list[FrameStatus] = []
    if not any(ok):
        return [FrameStatus(int(f), float(tt), s, None, c) for f, tt, s, c in zip(fid, t, status, cover, strict=True)]
    table.require("x", "y", "sigma_x", "sigma_y")
    cols = {c: table.floats(c, optional_empty=True) for c in ("x", "y", "sigma_x", "sigma_y")}
    cxy = table.floats("cov_xy", optional_empty=True) if table.has("cov_xy") else np.zeros(len(fid))
    extra = {c: (table.floats(c, optional_empty=True) if table.has(c) else np.full(len(fid), np.nan))
             for c in ("matches", "inliers", "residual_px", "score")}
    for k in range(len(fid)):
        if not ok[k]:
            out.append(FrameStatus(int(fid[k]), float(t[k]), status[k], None, cover[k]))
            continue
        for c in ("x", "y", "sigma_x", "sigma_y"):
            if not math.isfinite(cols[c][k]):
                raise InputError(path, "status 'ok' needs a finite value", line=table.lines[k], field=c)
        for c in ("x", "y"):  # 1e308 passed and made the solver's system indeterminate (exit 2)
            if abs(cols[c][k]) > MAX_COORD_M:
                raise InputError(path, f"expected metres in the working CRS (|{c}| <= {MAX_COORD_M:g}), got "
                                 f"{show(cols[c][k])}", line=table.lines[k], field=c)
        sx, sy = cols["sigma_x"][k], cols["sigma_y"][k]
        if sx <= 0 or sy <= 0:
            raise InputError(path, "sigmas must be positive", line=table.lines[k], field="sigma_x")
        if max(sx, sy) > MAX_SIGMA_M:
            raise InputError(path, f"expected a sigma in metres <= {MAX_SIGMA_M:g}, got {show(max(sx, sy))}",
                             line=table.lines[k], field="sigma_x" if sx >= sy else "sigma_y")
        cv = 0.0 if not math.isfinite(cxy[k]) else float(cxy[k])
        cov = np.array([[sx * sx, cv], [cv, sy * sy]])
        if np.linalg.det(cov) <= 0:
            raise InputError(path, "covariance is not positive definite", line=table.lines[k], field="cov_xy")
        q = FixQuality(matches=int(np.nan_to_num(extra["matches"][k])), inliers=int(np.nan_to_num(extra["inliers"][k])),
                       residual_px=float(extra["residual_px"][k]), score=float(extra["score"][k]))
        fix = AbsoluteFix(int(fid[k]), float(t[k]), float(cols["x"][k]), float(cols["y"][k]), cov, q)
        out.append(FrameStatus(int(fid[k]), float(t[k]), "ok", fix, cover[k]))
    return out


def write_odometry_csv(path: Path, deltas: list[OdometryDelta]) -> None:
    rows = []
    for d in deltas:
        c = d.cov
        rows.append([d.frame_i, d.frame_j, d.dx, d.dy, d.dyaw, math.sqrt(c[0, 0]), math.sqrt(c[1, 1]),
                     math.sqrt(c[2, 2]), d.source, c[0, 1], c[0, 2], c[1, 2]])
    write_csv(path, ODO_COLUMNS, rows)


def read_odometry_csv(path: Path) -> list[OdometryDelta]:
    table = read_csv(path, required=ODO_COLUMNS[:8], allow_empty=True)
    fi, fj = table.ints("frame_i"), table.ints("frame_j")
    v = {c: table.floats(c) for c in ("dx", "dy", "dyaw", "sigma_dx", "sigma_dy", "sigma_dyaw")}
    off = {c: (table.floats(c, optional_empty=True) if table.has(c) else np.zeros(len(fi)))
           for c in ("cov_dxdy", "cov_dxdyaw", "cov_dydyaw")}
    src = table.strings("source", default="external") if table.has("source") else ["external"] * len(fi)
    out = []
    for k in range(len(fi)):
        s = [v["sigma_dx"][k], v["sigma_dy"][k], v["sigma_dyaw"][k]]
        if min(s) <= 0:
            raise InputError(path, "sigmas must be positive", line=table.lines[k], field="sigma_dx")
        for c in ("dx", "dy", "sigma_dx", "sigma_dy", "sigma_dyaw"):  # their squares must stay finite
            if abs(v[c][k]) > MAX_SIGMA_M:
                raise InputError(path, f"expected at most {MAX_SIGMA_M:g} (metres or radians), got {show(v[c][k])}",
                                 line=table.lines[k], field=c)
        o = [0.0 if not math.isfinite(off[c][k]) else off[c][k] for c in ("cov_dxdy", "cov_dxdyaw", "cov_dydyaw")]
        cov = np.array([[s[0] ** 2, o[0], o[1]], [o[0], s[1] ** 2, o[2]], [o[1], o[2], s[2] ** 2]])
        try:
            out.append(OdometryDelta(int(fi[k]), int(fj[k]), float(v["dx"][k]), float(v["dy"][k]),
                                     float(v["dyaw"][k]), cov, src[k] or "external"))
        except ValueError as e:
            raise InputError(path, str(e), line=table.lines[k]) from None
    return out
