"""evaluate_run and write_demo_report on a small written sequence: the run's metrics, report and plots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from report_helpers import check_png, tiny_sequence


def test_evaluate_run_writes_metrics_report_and_plots(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from fusion.core.config import Config
    from fusion.core.types import AbsoluteFix, Estimate
    from fusion.io.run import FrameStatus
    from fusion.io.sequence import load_sequence
    from fusion.report import evaluate_run

    t, x, y = tiny_sequence(tmp_path / "seq")
    seq = load_sequence(tmp_path / "seq")
    fr = seq.frames.frame
    ests = [Estimate(int(f), float(tt), float(xx) + 0.3, float(yy) - 0.4, 0.0, np.diag([0.04, 0.04, 0.01]))
            for f, tt, xx, yy in zip(fr, t, x, y, strict=True)]
    statuses = [FrameStatus(int(f), float(tt), "ok", AbsoluteFix(int(f), float(tt), float(xx) + 0.5, float(yy),
                                                                 np.eye(2) * 0.25))
                if k % 4 == 0 else FrameStatus(int(f), float(tt), "few-inliers")
                for k, (f, tt, xx, yy) in enumerate(zip(fr, t, x, y, strict=True))]
    run = tmp_path / "run"
    run.mkdir()
    head = evaluate_run(run, seq, SimpleNamespace(mode="smooth", statuses=statuses, estimates=ests), Config())
    # every estimate is off by (0.3, -0.4): 0.5 m, exactly, at every frame
    assert head["ate_rmse"]["unit"] == "m" and abs(head["ate_rmse"]["value"] - 0.5) < 1e-9
    assert head["recall_1m"] == {"value": 100.0, "unit": "%"}
    js = json.loads((run / "metrics.json").read_text())
    assert js["evaluation"]["n_poses"] == 25 and js["evaluation"]["alignment"] == "none"
    seq_js = js["sequences"][0]
    assert seq_js["frames"]["with_visual_fix"] == 7
    assert abs(seq_js["fixes_vs_gps"]["fix_mean"]["value"] - 0.5) < 1e-9
    md = (run / "report.md").read_text()
    assert "ATE (ground plane xy), alignment none, 25 associated poses" in md  # an ENU run: errors on x-y
    for name in ("trajectories.png", "errors.png", "sigma_fused_offline.png", "fix_status.png"):
        check_png(run / name)


def test_write_demo_report_compares_offline_and_online(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from fusion.core.types import Estimate
    from fusion.io.run import FrameStatus
    from fusion.report import write_demo_report

    t, x, y = tiny_sequence(tmp_path / "seq", n=12)
    fr = np.arange(12) * 2

    def run(dx: float) -> SimpleNamespace:
        es = [Estimate(int(f), float(tt), float(xx) + dx, float(yy), 0.0, np.eye(3) * 0.01)
              for f, tt, xx, yy in zip(fr, t, x, y, strict=True)]
        st = [FrameStatus(int(f), float(tt), "roll-gate") for f, tt in zip(fr, t, strict=True)]
        return SimpleNamespace(mode="x", statuses=st, estimates=es)

    rep = write_demo_report(tmp_path / "demo", tmp_path / "seq", run(0.2), run(1.5))
    assert rep.path.exists() and "fused offline" in rep.table_text and "fused online" in rep.table_text
    errs = rep.metrics["sequences"][0]["errors"]
    assert abs(errs["fused_offline"]["mean"]["value"] - 0.2) < 1e-9
    assert abs(errs["fused_online"]["mean"]["value"] - 1.5) < 1e-9
    assert "localised by fusion: 12/12" in rep.table_text
    ev = rep.metrics["evaluation"]
    assert abs(ev["fused_online"]["ate"]["rmse"]["value"] - 1.5) < 1e-9 and ev["fused_online"]["n_poses"] == 12
    md = rep.path.read_text()
    assert "## Trajectory error, fused offline" in md and "alignment none, 12 associated poses" in md


def test_evaluate_run_without_estimates_or_positions_still_writes_tables(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from fusion.core.config import Config
    from fusion.io.run import FrameStatus
    from fusion.io.sequence import load_sequence
    from fusion.report import evaluate_run

    t, _, _ = tiny_sequence(tmp_path / "seq", n=6)
    seq = load_sequence(tmp_path / "seq")
    st = [FrameStatus(int(f), float(tt), "few-inliers") for f, tt in zip(seq.frames.frame, t, strict=True)]
    run = tmp_path / "run"
    head = evaluate_run(run, seq, SimpleNamespace(mode="localize", statuses=st, estimates=[]), Config())
    assert all(v["value"] is not None for v in head.values())  # printable by the run summary
    assert "ate_rmse" not in head and head["frames_with_fix"]["value"] == 0.0
    js = json.loads((run / "metrics.json").read_text())
    assert js["sequences"][0]["fix_status"] == {"few-inliers": 6}
    assert (run / "report.md").exists() and (run / "trajectories.png").exists()
