"""The attitude's users take its sigmas floored at calibration.attitude_sigma_floor_deg; the
calibrator's own smoothing does not (a floor there changed the attitudes and cost the online mode)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.core.config import load_config
from fusion.io.sequence import load_sequence
from fusion.pipeline import _FrontEnd
from fusion.sim import simulate


def test_the_odometry_gets_the_floored_attitude_sigmas_and_the_smoothing_keeps_its_own(tmp_path: Path) -> None:
    simulate(tmp_path / "seq", "set-like-sharp", 3, n_frames=(12, 12))
    seq = load_sequence(tmp_path / "seq")
    cfg = load_config(None)
    floor = np.deg2rad(cfg.calibration.attitude_sigma_floor_deg)
    assert floor > np.deg2rad(cfg.calibration.min_sigma_deg)  # else the case proves nothing
    fe = _FrontEnd(seq, cfg)
    pushed = []
    push = fe.odometry.push
    fe.odometry.push = lambda f: pushed.append(f) or push(f)  # type: ignore[method-assign]
    raw = []
    for i in range(len(seq.frames.frame)):
        row = fe.detect(fe.track(fe.read(i)))
        att, _ = fe.motion(i, *row)
        raw.append(att)
    assert len(pushed) == len(raw)
    below = 0
    for f, att in zip(pushed, raw, strict=True):
        if not np.isfinite(att.pitch_rad):
            assert f.attitude_sigma_rad is None
            continue
        assert f.attitude_sigma_rad == (max(att.sigma_pitch_rad, floor), max(att.sigma_roll_rad, floor))
        below += att.sigma_pitch_rad < floor
    assert below >= 3  # the calibrator's own sigmas (its smoothing's prior) stay under the floor
