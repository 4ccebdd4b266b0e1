"""The offline front end's streaming passes, resumable row by row through the run's StepCache.

Pass 1 (:func:`pass_motion`): every row's attitude and the odometry from the previous row, one
``mot`` line per row (with the small state :mod:`fusion.resume` restores). A re-run takes the rows
the cache holds, brings the front end to its state after the last of them (:func:`fusion.resume.reprime`)
and computes the rest, so its values are those of an uninterrupted run.
Pass 3 (:func:`localize_pass`): every row's visual fix, one ``fix`` line per row; rows are
independent, so a re-run computes exactly the rows the cache lacks.
Every line records the row's share of its pass's wall time (ms: the time since the row before
it was done; the stages and rows overlap in threads), from which a resumed run says how much time
the reuse saved.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from fusion import frames
from fusion.cache import StepCache
from fusion.core.types import AbsoluteFix, Estimate, FixQuality, OdometryDelta
from fusion.frames import WARNED, prefetched, warn_once
from fusion.io.run import FrameStatus
from fusion.progress import progress_bar
from fusion.resume import reprime, resumable, snapshot


# ---------------------------------------------------------------------------------------------
# cache records
# ---------------------------------------------------------------------------------------------
def attitude_to_json(att: Any) -> dict[str, Any]:
    return {"pitch": float(att.pitch_rad), "roll": float(att.roll_rad), "sp": float(att.sigma_pitch_rad),
            "sr": float(att.sigma_roll_rad), "status": str(att.status), "method": str(att.method)}


def attitude_from_json(d: dict[str, Any]) -> Any:
    from frontend.attitude import Attitude

    return Attitude(d["pitch"], d["roll"], d["sp"], d["sr"], d["status"], d["method"])


def delta_to_json(d: OdometryDelta | None, status: str) -> dict[str, Any]:
    if d is None:
        return {"status": status}
    return {"status": status, "i": d.frame_i, "j": d.frame_j, "v": [d.dx, d.dy, d.dyaw],
            "cov": np.asarray(d.cov).tolist(), "src": d.source}


def delta_from_json(v: dict[str, Any] | None) -> OdometryDelta | None:
    if v is None or "v" not in v:
        return None
    dx, dy, dyaw = (float(a) for a in v["v"])
    return OdometryDelta(int(v["i"]), int(v["j"]), dx, dy, dyaw, np.array(v["cov"]), str(v["src"]))


def status_to_json(s: FrameStatus) -> dict[str, Any]:
    d: dict[str, Any] = {"status": s.status, "t": s.t}
    if s.aerial_cover is not None:
        d["cover"] = float(s.aerial_cover)  # type: ignore[arg-type]
    if s.fix is not None:
        q = s.fix.quality
        d.update(x=s.fix.x, y=s.fix.y, cov=np.asarray(s.fix.cov).tolist(),
                 q=[q.matches, q.inliers, q.residual_px, q.score, q.scale, q.yaw_rad])
    return d


def status_from_json(frame: int, d: dict[str, Any]) -> FrameStatus:
    extra = {"aerial_cover": d["cover"]} if "cover" in d else {}
    if "x" not in d:
        return FrameStatus(frame, d["t"], d["status"], **extra)
    q = d["q"]
    fix = AbsoluteFix(frame, d["t"], d["x"], d["y"], np.array(d["cov"]),
                      FixQuality(int(q[0]), int(q[1]), float(q[2]), float(q[3]), float(q[4]), float(q[5])))
    return FrameStatus(frame, d["t"], "ok", fix, **extra)


# ---------------------------------------------------------------------------------------------
# pass 1: attitude and odometry
# ---------------------------------------------------------------------------------------------
def _staged_rows(seq: Any, fe: Any, start: int) -> Any:
    """Rows ``start ..`` of pass 1, read and tracked ahead in threads (``fusion.frames.prefetched``),
    each as (row, the warnings its read gave, the track stage's state after it)."""
    key = str(seq.root)

    def read(k: int) -> tuple[Any, list[str]]:
        n0 = len(WARNED.get(key, []))
        row = fe.read(start + k)  # the only stage that warns, in one thread: the new warnings are this row's
        return row, list(WARNED.get(key, [])[n0:])

    def track(x: tuple[Any, list[str]]) -> tuple[Any, list[str], Any]:
        return fe.track(x[0]), x[1], snapshot(fe, "track")

    def detect(x: tuple[Any, list[str], Any]) -> tuple[Any, list[str], Any]:
        return fe.detect(x[0]), x[1], x[2]

    return prefetched(read, len(seq) - start, ahead=3, then=(track, detect))


def _take(rec: dict[str, Any], attitudes: list[Any], deltas: list[OdometryDelta]) -> None:
    attitudes.append(attitude_from_json(rec["att"]))
    d = delta_from_json(rec.get("odo"))
    if d is not None:
        deltas.append(d)


def pass_motion(seq: Any, fe: Any, cache: StepCache, *, progress: bool, kind: str = "mot"
                ) -> tuple[list[Any], list[OdometryDelta]]:
    """Pass 1: every row's attitude and the odometry deltas; the rows the cache holds (under ``kind``) are
    taken from it and only the others computed (all of them where the state cannot be restored)."""
    n = len(seq)
    fids = seq.frames.frame
    recs = [cache.data.get((kind, int(f))) for f in fids]
    done = next((k for k, r in enumerate(recs) if r is None), n)
    if 0 < done < n and not resumable(fe):
        done = 0  # computed whole; put() skips the rows the cache has
    attitudes: list[Any] = []
    deltas: list[OdometryDelta] = []
    for k in range(done):
        _take(cache.get(kind, int(fids[k])), attitudes, deltas)
        for w in recs[k].get("w", []):  # type: ignore[union-attr]
            warn_once(seq, w)  # the summary still names the unreadable files
    if 0 < done < n:
        reprime(fe, seq, recs[:done], attitudes)  # type: ignore[arg-type]
    with progress_bar("calibration + odometry", n, enabled=None if progress else False) as advance:
        if done:
            advance(done)
        rows = _staged_rows(seq, fe, done) if done < n else iter(())
        last = time.perf_counter()
        for i, (row, warned, track_state) in enumerate(rows, start=done):
            att, res = fe.motion(i, *row)
            rec: dict[str, Any] = {"att": attitude_to_json(att), "img": row[0] is not None,
                                   "odo": None if res is None else delta_to_json(res.delta if res.ok else None,
                                                                                 res.status),
                                   "st": {"track": track_state, "main": snapshot(fe, "main")}}
            if warned:
                rec["w"] = warned
            now = time.perf_counter()  # the row's share of the pass's wall time (the stages overlap)
            cache.put(kind, int(fids[i]), rec, 1e3 * (now - last))
            last = now
            _take(rec, attitudes, deltas)
            advance(1)
    return attitudes, deltas


# ---------------------------------------------------------------------------------------------
# pass 3: visual fixes
# ---------------------------------------------------------------------------------------------
def localize_pass(seq: Any, fe: Any, attitudes: list[Any], priors: list[Estimate] | None, cache: StepCache, *,
                  progress: bool, debug_dir: Path | None, kind: str = "fix") -> list[FrameStatus]:
    """Pass 3: every row's visual fix around its prior, in ``localize_threads`` threads (each with its
    own clone of the localizer), handed out and cached in row order under ``kind`` (another for a second
    pass with another localizer). With ``debug_dir`` every row is computed (for its images); the cache is
    not read."""
    out: list[FrameStatus] = []
    threads = int(fe.cfg.localize_threads)
    local = threading.local()

    def one(i: int) -> tuple[FrameStatus, bool]:
        f = int(seq.frames.frame[i])
        c = cache.get(kind, f) if debug_dir is None else None
        if c is not None:
            return status_from_json(f, c), False
        loc = getattr(local, "localizer", None)
        if loc is None:  # the first row this thread computes
            loc = local.localizer = fe.localizer if threads == 1 else fe.localizer.clone()
        return frames.localize_one(seq, fe, i, attitudes[i], priors[i] if priors else None, debug_dir,
                                localizer=loc)[0], True

    with progress_bar("visual fixes", len(seq), enabled=None if progress else False) as advance:
        last = time.perf_counter()
        for i, (st, new) in enumerate(prefetched(one, len(seq), ahead=2 * threads, workers=threads)):
            now = time.perf_counter()  # the row's share of the pass's wall time (rows run side by side)
            if new:
                cache.put(kind, int(seq.frames.frame[i]), status_to_json(st), 1e3 * (now - last))
            last = now
            out.append(st)
            advance(1)
    return out


def resume_note(cache: StepCache) -> str:
    """One line: the steps a run took from its cache, per pass, and the time they had cost."""
    kinds = {"mot": "calibration + odometry", "fix": "visual fixes", "recheck": "re-checks"}
    per: dict[str, int] = {}
    for kind, _f in cache.reused:  # "mot-h1": pass 1 again at a measured camera height
        base, _, again = kind.partition("-h")
        label = kinds.get(base, base) + (" at a measured camera height" if again else "")
        per[label] = per.get(label, 0) + 1
    parts = ", ".join(f"{k} {v}" for k, v in per.items())
    return (f"resumed {cache.hits} front-end steps from {cache.path} ({parts}): about {cache.saved_s:.1f} s "
            "saved")
