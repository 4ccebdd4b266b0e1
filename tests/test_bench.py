"""``skyfix bench``: the collector runs a benchmark script in a fresh process and writes its figures,
each with a unit, to JSON (the back-end benchmark, quick: about 10 s)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest


@pytest.mark.slow
def test_bench_quick_writes_every_figure_with_a_unit(tmp_path: Path) -> None:
    from fusion.bench import run_bench

    out = tmp_path / "bench.json"
    assert run_bench(quick=True, json_path=out, only=["bench_backend"]) == 0
    d = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))
    assert d["quick"] is True and d["failed"] == [] and d["machine"]
    assert set(d["script_s"]) == {"bench_backend.py"} and d["script_s"]["bench_backend.py"] > 0
    names = {f["name"] for f in d["figures"]}
    assert len(names) == len(d["figures"])  # one figure per name
    for f in d["figures"]:
        assert f["suite"] == "backend" and isinstance(f["unit"], str)
        assert isinstance(f["value"], (int, float)) and math.isfinite(f["value"])  # (null where none exists)
    # the goals the issue names, and the graph measured against the EKF in the same run
    for key in ("batch 1k frames: total (build+LM+covariances)", "batch wall time growth exponent (fit of log t on log N)",
                "online isam2: latency per frame, p99", "online ekf: latency per frame, p99",
                "graph vs EKF: iSAM2 / EKF latency, mean"):
        assert key in names
    units = {f["name"]: f["unit"] for f in d["figures"]}
    assert units["online isam2: latency per frame, p99"] == "ms" and units["graph vs EKF: iSAM2 / EKF latency, mean"] == "x"
