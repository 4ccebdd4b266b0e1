"""A sequence.yaml whose camera height is 10 % off: the fixes measure the height and are made again with it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fusion.pipeline import filter_sequence, smooth_sequence
from fusion.sim import load_truth, simulate
from fusion.sim.faults import wrong_height_sequence

pytestmark = pytest.mark.slow

ON = {"calibration": {"estimate_height": True}}  # the default, said here for the reader
OFF = {"calibration": {"estimate_height": False}}


@pytest.fixture(scope="module")
def seqs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The same simulated drive twice: sequence.yaml with the true height, and with 1.1 times it."""
    root = tmp_path_factory.mktemp("height")
    simulate(root / "true", "set-like-sharp", 3, n_frames=(48, 48))
    return root / "true", wrong_height_sequence(root / "true", root / "off", 1.1)


def _fix_median(run, root: Path) -> float:  # noqa: ANN001
    tr = load_truth(root)
    idx = {int(f): i for i, f in enumerate(tr.frame)}
    e = [np.hypot(s.fix.x - tr.x[idx[s.frame]], s.fix.y - tr.y[idx[s.frame]]) for s in run.statuses if s.fix]
    return float(np.median(e))


def test_smooth_measures_a_wrong_height_and_its_fixes_match_the_true_heights(seqs, tmp_path: Path) -> None:  # noqa: ANN001
    true, off = seqs
    h_true = float(np.mean(load_truth(true).height_m))
    a = smooth_sequence(true, tmp_path / "a", preset="default", overrides=ON, progress=False)
    b = smooth_sequence(off, tmp_path / "b", preset="default", overrides=ON, progress=False)
    plain = smooth_sequence(off, tmp_path / "c", preset="default", overrides=OFF, progress=False)
    assert a.camera_height is not None and not a.camera_height["applied"]
    assert b.camera_height is not None and b.camera_height["applied"]
    assert abs(b.camera_height["estimated_m"] - h_true) < 0.03 * h_true
    assert abs(_fix_median(b, off) - _fix_median(a, true)) < 0.1
    assert _fix_median(plain, off) > _fix_median(b, off) + 0.3  # what the wrong height costs without it
    m = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert m["camera_height"]["applied"] and m["camera_height"]["given_m"] == pytest.approx(2.2, abs=1e-3)
    assert any(n.startswith("camera height:") for n in m["notes"])


def test_filter_switches_to_the_measured_height(tmp_path: Path) -> None:
    # online, a wrong height gives fewer fixes (35-40 % of the frames) and the switch waits for 25 of them
    simulate(tmp_path / "seq", "set-like-sharp", 5, n_frames=(130, 130), height_error=-0.1)
    tr = load_truth(tmp_path / "seq")
    h_true = float(np.mean(tr.height_m))
    r = filter_sequence(tmp_path / "seq", tmp_path / "f", preset="default", overrides=ON, progress=False)
    assert r.camera_height is not None and r.camera_height["applied"]
    assert r.camera_height["given_m"] == pytest.approx(1.8, abs=1e-3)
    assert abs(r.camera_height["estimated_m"] - h_true) < 0.03 * h_true
    k = int(np.searchsorted(tr.frame, r.camera_height["switched_at_frames"][0]))
    after = [s for s in r.statuses[k + 1:] if s.fix is not None]
    idx = {int(f): i for i, f in enumerate(tr.frame)}
    e = [np.hypot(s.fix.x - tr.x[idx[s.frame]], s.fix.y - tr.y[idx[s.frame]]) for s in after]
    assert len(e) >= 10 and np.median(e) < 0.5  # the fixes after the switch: at the measured height
