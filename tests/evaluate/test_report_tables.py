"""The report's tables: table 4.1 / 4.2 definitions, recall over all frames, units in the JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from report_helpers import make_series

from fusion.report import (
    FixVsGps,
    FrameSeries,
    combine_report_style,
    fix_vs_gps,
    interpolate_xy,
    metrics_json,
    report_markdown,
    sequence_metrics,
    write_report,
)


def test_table_4_1_definition_by_hand() -> None:
    # two frames with a fix: gps errors 4 and 2, fix errors 1 and 1 -> means 3 / 1, improvement 66.67 %
    truth = np.zeros((3, 2))
    gps = np.array([[4.0, 0], [0, 2.0], [0, 9.0]])
    fix = np.array([[1.0, 0], [0, -1.0], [np.nan, np.nan]])
    s = FrameSeries("a", [0, 1, 2], [0.0, 1, 2], truth, gps, fix, ["ok", "ok", "few-inliers"])
    m = sequence_metrics(s)
    r = m.table_4_1
    assert r.n == 2 and r.gps_mean == 3.0 and r.fix_mean == 1.0
    assert r.improvement_mean_pct == pytest.approx(200 / 3, abs=1e-12)
    # GPS over all frames includes the frame without a fix; table 4.1 does not
    assert m.errors["gps"].mean == pytest.approx(5.0)
    assert m.n_frames == 3 and m.n_with_fix == 2
    assert m.fix_status == {"few-inliers": 1, "ok": 2}


def test_report_total_row_reproduces_the_published_table() -> None:
    """Seed report table 4.1: per-set figures -> its Total row (1.17, 0.69, 3.69, 3.57, 57.08 %, 73.10 %)."""
    sets = [(1.38, 0.78, 4.35, 4.16), (1.63, 0.90, 1.66, 1.49), (0.66, 0.36, 5.33, 5.28), (1.01, 0.73, 3.44, 3.38)]
    rows = [FixVsGps(10, fm, fmed, gm, gmed) for fm, fmed, gm, gmed in sets]
    published = [(68.28, 81.25), (1.81, 39.60), (87.61, 93.18), (70.63, 78.40)]
    for r, (pm, pmed) in zip(rows, published, strict=True):
        assert abs(r.improvement_mean_pct - pm) < 0.01 and abs(r.improvement_median_pct - pmed) < 0.01
    tot = combine_report_style(rows)
    assert abs(tot["fix_mean"] - 1.17) < 0.005 and abs(tot["fix_median"] - 0.69) < 0.005
    assert abs(tot["gps_mean"] - 3.69) < 0.006 and abs(tot["gps_median"] - 3.57) < 0.008
    assert abs(tot["improvement_mean"] - 57.08) < 0.01 and abs(tot["improvement_median"] - 73.10) < 0.02
    # the improvement of the mean errors would have been 68 %, not the published 57 %
    assert (tot["gps_mean"] - tot["fix_mean"]) / tot["gps_mean"] * 100 > 65


def test_recall_counts_frames_without_fix_as_missed() -> None:
    s = make_series("s", 30, 0, fix_every=3)
    m = sequence_metrics(s)
    # fixes exist on 10 of 30 frames, so their recall can never exceed 1/3
    assert all(v <= 10 / 30 + 1e-12 for v in m.recall["fixes"].values())
    e = s.errors("fixes")
    assert m.recall["fixes"][1.0] == np.count_nonzero(e[np.isfinite(e)] <= 1.0) / 30
    assert m.recall["fused_offline"][5.0] == 1.0  # sigma 0.3 m: all within 5 m
    assert "fused_online" not in m.recall  # absent source


def test_fix_vs_gps_needs_both() -> None:
    r = fix_vs_gps(np.array([1.0, np.nan, 3.0]), np.array([np.nan, 1.0, 1.0]))
    assert r.n == 1 and r.gps_mean == 3.0 and r.fix_mean == 1.0


def test_metrics_json_has_units_and_is_valid_json(tmp_path: Path) -> None:
    series = [make_series("set1", 40, 1), make_series("set2", 25, 2, fix_every=5)]
    mpath, rpath = write_report(tmp_path, series, title="t")
    js = json.loads(mpath.read_text())
    s1 = js["sequences"][0]
    assert s1["fixes_vs_gps"]["fix_mean"]["unit"] == "m"
    assert s1["fixes_vs_gps"]["improvement_mean"]["unit"] == "%"
    assert s1["recall"]["gps"]["2m"]["unit"] == "%"
    assert s1["errors"]["fused_offline"]["rmse"]["unit"] == "m"
    assert s1["frames"]["total"] == 40 and s1["frames"]["with_visual_fix"] == 14
    assert js["total_pooled"]["frames"]["total"] == 65
    assert js["total_pooled"]["frames"]["with_visual_fix"] == 14 + 5
    # the report-style total is the mean of the two sets' figures
    a, b = (sequence_metrics(s).table_4_1 for s in series)
    assert js["total_report_style"]["fix_mean"]["value"] == pytest.approx((a.fix_mean + b.fix_mean) / 2)
    md = rpath.read_text()
    assert "| set1 | 14 |" in md and "Total (mean of sets)" in md and "Total (pooled frames)" in md
    assert "<= 0.5 m" in md and "roll-gate" in md


def test_missing_sources_give_nulls_not_crashes() -> None:
    s = FrameSeries("gps-only", [0, 1], [0.0, 1.0], np.zeros((2, 2)), np.ones((2, 2)))
    js = metrics_json(s)
    t = js["sequences"][0]["fixes_vs_gps"]
    assert t["n_frames"] == 0 and t["fix_mean"] == {"value": None, "unit": "m"}
    json.dumps(js, allow_nan=False)
    md = report_markdown(s)
    assert "gps-only" in md and "GPS" in md


def test_interpolate_xy() -> None:
    t = np.array([0.0, 1.0, 2.0, 10.0])
    xy = np.array([[0.0, 0], [1, 2], [2, 4], [10, 20]])
    q = interpolate_xy(t, xy, np.array([-1.0, 0.5, 2.0, 5.0]), max_gap_s=3.0)
    assert np.all(np.isnan(q[0])) and np.allclose(q[1], [0.5, 1.0]) and np.allclose(q[2], [2, 4])
    assert np.all(np.isnan(q[3]))  # inside an 8 s gap
    assert np.allclose(interpolate_xy(t, xy, np.array([5.0]))[0], [5.0, 10.0])


def test_shape_errors_are_clear() -> None:
    with pytest.raises(ValueError, match="gps_xy must be"):
        FrameSeries("x", [0, 1], [0.0, 1.0], gps_xy=np.zeros((3, 2)))
    assert math.isnan(FixVsGps(0, 1.0, 1.0, 0.0, 0.0).improvement_mean_pct)
