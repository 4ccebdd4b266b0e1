"""Pass 1 resumed part way: the front end brought to its state after the last cached row.

Pass 1's calibrator and odometry carry state from row to row, so row N cannot be computed alone. To
give exactly the values an uninterrupted run gives, a resumed pass 1 restores two kinds of state:

- small state, recorded with every row's cache entry (:func:`snapshot`, as JSON): the horizon's own
  track and inlier count, the ground-flow calibrator's random generator (its bootstrap draws), VO's
  speed and BEV's last step (their constant-velocity guesses). The horizon's part is taken in the
  calibrator's ``track`` stage, which runs rows ahead of the main thread, the rest after ``motion``;
- heavy state, recomputed from the images (:func:`reprime`): the last image's repeat signature, the
  ground features of the last row the calibrator measured (on the BEV for the prior it was drawn
  for), and the odometry source's previous frame (pushed to it again).

Components this module does not know (KISS-ICP keeps a map of every scan) make :func:`resumable`
false: pass 1 is then computed whole, and its cached rows are not written again.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np

from fusion.frames import read_frame
from fusion.repeats import REPEATED


def _plain(v: Any) -> Any:
    return v


def _tuple(v: Any) -> Any:
    return None if v is None else tuple(v)


#: the attributes that carry information from one row to the next, per class, with their decoder
_STATE: dict[str, dict[str, Callable[[Any], Any]]] = {
    "FixedCalibrator": {},
    "HorizonCalibrator": {"_last_n": _plain, "last_fit": _plain},
    "FusedCalibrator": {"_track": _tuple},
    "GroundFlowCalibrator": {"_rng": _plain},
    "FallbackOdometry": {},
    "NoOdometry": {},
    "ExternalOdometry": {},
    "GroundOdometry": {},
    "MonoVo": {"_speed": _plain, "_speed_t": _plain, "_speed_rel_se": _plain},
    "BevOdometry": {"_last": _tuple},
}


def _components(fe: Any) -> list[tuple[str, str, Any]]:
    """(name, stage, object) of every stateful part of the front end; stage ``track`` for the parts
    the calibrator's track stage advances (in its own thread), ``main`` for the others."""
    cal = fe.calibrator
    staged = "track" if hasattr(cal, "track") else "main"
    out = [("cal", staged, cal)]
    if hasattr(cal, "horizon"):
        out.append(("cal.horizon", staged, cal.horizon))
    if hasattr(cal, "flow"):
        out.append(("cal.flow", "main", cal.flow))
    od = fe.odometry
    out.append(("odo", "main", od))
    if hasattr(od, "primary"):
        out += [(f"odo.{k}", "main", s) for k, s in enumerate([od.primary, *od.secondaries])]
    return out


def resumable(fe: Any) -> bool:
    """Whether :func:`reprime` can restore this front end's state (every part known; the fused
    calibrator's ground BEV drawn for the horizon's track, the prior a cached row records)."""
    if not all(type(obj).__name__ in _STATE for _n, _s, obj in _components(fe)):
        return False
    cal = fe.calibrator
    return not (type(cal).__name__ == "FusedCalibrator" and not cal.cfg.flow_prior_from_horizon)


def snapshot(fe: Any, stage: str) -> dict[str, dict[str, Any]]:
    """The small state of ``stage``'s parts, as JSON values (a copy: later rows do not change it)."""
    out: dict[str, dict[str, Any]] = {}
    for name, st, obj in _components(fe):
        attrs = _STATE.get(type(obj).__name__, {})
        if st != stage or not attrs:
            continue
        vals = {}
        for a in attrs:
            v = getattr(obj, a)
            vals[a] = v.bit_generator.state if isinstance(v, np.random.Generator) else v
        out[name] = vals
    return json.loads(json.dumps(out))


def restore(fe: Any, state: dict[str, dict[str, dict[str, Any]]]) -> None:
    """Set the small state a row recorded (``{"track": snapshot, "main": snapshot}``)."""
    objs = {name: obj for name, _s, obj in _components(fe)}
    for part in state.values():
        for name, vals in part.items():
            obj = objs[name]
            decoders = _STATE[type(obj).__name__]
            for a, v in vals.items():
                cur = getattr(obj, a)
                if isinstance(cur, np.random.Generator):
                    cur.bit_generator.state = v
                else:
                    setattr(obj, a, decoders[a](v))


def _finite(att: Any) -> bool:
    return bool(np.isfinite(att.pitch_rad))


def _flow_prior(fe: Any, recs: list[dict[str, Any]], atts: list[Any], q: int) -> tuple[float, float] | None:
    """The prior attitude the ground-flow features of row ``q`` were detected for."""
    if type(fe.calibrator).__name__ == "FusedCalibrator":  # the horizon's track after row q
        tr = recs[q]["st"]["track"]["cal"]["_track"]
        return None if tr is None else (float(tr[0]), float(tr[1]))
    prev = next((atts[k] for k in range(q - 1, -1, -1) if _finite(atts[k])), None)  # fe._prev_att at row q
    if prev is not None and np.isfinite(prev.roll_rad):
        return float(prev.pitch_rad), float(prev.roll_rad)
    return None


def reprime(fe: Any, seq: Any, recs: list[dict[str, Any]], atts: list[Any]) -> None:
    """Bring a freshly built front end to its state after rows ``0 .. len(recs) - 1``, whose cache
    records ``recs`` and attitudes ``atts`` are given (see the module docstring)."""
    n = len(recs)
    fids = seq.frames.frame
    with_image = [k for k in range(n) if recs[k]["img"]]
    pushed = [k for k in range(n) if atts[k].status != REPEATED]  # repeated rows never reach the odometry
    measured = [k for k in pushed if recs[k]["img"]]  # rows the calibrator measured
    fe._prev_att = next((atts[k] for k in range(n - 1, -1, -1) if _finite(atts[k])), None)
    fe._last_pushed = int(fids[pushed[-1]]) if pushed else None
    if with_image:
        img, _ = read_frame(seq, with_image[-1], warn=False)[:2]
        if img is not None:
            fe.repeat.repeats(img)
    kp = None
    q = measured[-1] if measured else None
    if q is not None and fe._flow is not None:
        img, _ = read_frame(seq, q, warn=False)[:2]
        kp = fe._flow.detect(img, _flow_prior(fe, recs, atts, q))
        fe._flow._prev_feats = kp
    # the odometry's previous frame: the last measured row, then the last pushed one if it had no image
    again = ([q] if q is not None else []) + ([pushed[-1]] if pushed and pushed[-1] != q else [])
    for k in again:
        img, scan = read_frame(seq, k, warn=False)[:2]
        fe.odometry.push(fe.odometry_frame(k, img, scan, atts[k], kp if k == q else None))
    restore(fe, recs[-1]["st"])  # last: the pushes above may have touched it

