"""The CLI: every command has --help with an example; known errors are one line and exit 1."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fusion.cli import EXAMPLES, build_parser, main, parse_overrides

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fusion", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)


@pytest.mark.parametrize("cmd", sorted(EXAMPLES))
def test_help_has_an_example(cmd: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as ei:
        build_parser().parse_args([cmd, "--help"])
    assert ei.value.code == 0
    assert f"example:\n  {EXAMPLES[cmd]}" in capsys.readouterr().out


def test_bad_sequence_is_one_line_and_exit_1(tmp_path: Path) -> None:
    (tmp_path / "seq").mkdir()
    r = run_cli("smooth", str(tmp_path / "seq"), "--out", str(tmp_path / "run"))
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert "sequence.yaml" in lines[0] and "file not found" in lines[0]
    assert "Traceback" not in r.stderr


def test_debug_shows_the_traceback(tmp_path: Path) -> None:
    (tmp_path / "seq").mkdir()
    r = run_cli("--debug", "localize", str(tmp_path / "seq"), "--out", str(tmp_path / "run"))
    assert r.returncode == 1 and "Traceback" in r.stderr


def test_config_show_and_bad_override(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", "demo"]) == 0
    assert "preset: demo" in capsys.readouterr().out
    assert main(["config", "show", "nope"]) == 1
    err = capsys.readouterr().err
    assert "unknown preset 'nope'" in err and len(err.strip().splitlines()) == 1


def test_parse_overrides() -> None:
    assert parse_overrides(["matcher.name=orb", "ipm.gsd_m=0.1", "calibration.pitch_deg=null"]) == {
        "matcher": {"name": "orb"}, "ipm": {"gsd_m": 0.1}, "calibration": {"pitch_deg": None}}
    from fusion.core.errors import SkyfixError

    with pytest.raises(SkyfixError, match="SECTION.KEY=VALUE"):
        parse_overrides(["matcher.name"])


def test_export_with_a_bad_format_is_one_line_and_exit_1(tmp_path: Path) -> None:
    import numpy as np

    from fusion.core.geodesy import WorkingFrame
    from fusion.core.types import Estimate
    from fusion.io.trajectory import write_run_trajectory

    run = tmp_path / "run"
    write_run_trajectory(run, [Estimate(k, 1.7e9 + k, 690000.0 + k, 5335000.0, 0.0, np.eye(3)) for k in range(3)],
                         WorkingFrame("EPSG:32632"))
    r = run_cli("export", str(run), "--format", "shp", "--out", str(tmp_path / "run.shp"))
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert "unknown export format 'shp'" in lines[0] and "gpx" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "run.shp").exists()
    # a good one writes the file and says so
    r = run_cli("export", str(run), "--out", str(tmp_path / "run.gpx"))
    assert r.returncode == 0 and r.stdout.startswith(f"wrote {tmp_path / 'run.gpx'}") and r.stderr == ""


def test_simulate_takes_frames_or_a_duration_and_the_car_presets(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """``--frames`` / ``--duration`` set the length; ``kitti-like`` is KITTI's rig (1242x375, 1.65 m, about
    1 deg from level, 10 Hz); the presets and what they are show in --help; a length of 1 is one line."""
    from fusion.io.csvtable import read_csv
    from fusion.io.sequence import load_sequence

    with pytest.raises(SystemExit):
        build_parser().parse_args(["simulate", "--help"])
    helptext = capsys.readouterr().out
    for name in ("car-urban", "car-suburban", "kitti-like", "set-like"):
        assert f"\n  {name} " in helptext
    out = tmp_path / "kl"
    assert main(["simulate", str(out), "--preset", "kitti-like", "--duration", "0.9", "--seed", "2"]) == 0
    seq = load_sequence(out)
    assert len(seq.frames) == 10 and (seq.camera.intrinsics.width, seq.camera.intrinsics.height) == (1242, 375)
    tr = read_csv(out / "truth.csv")
    assert 0.3 <= float(np.median(tr.floats("pitch_deg"))) <= 2.0
    assert abs(float(np.median(tr.floats("height_m"))) - 1.65) < 0.05
    assert float(np.median(np.diff(tr.floats("t")))) == pytest.approx(0.1, abs=0.01)
    # the same drive in the KITTI raw layout, which import-kitti reads back
    assert main(["simulate", str(tmp_path / "kl3"), "--preset", "kitti-like", "--frames", "3",
                 "--kitti-raw", str(tmp_path / "raw")]) == 0
    drive = next((tmp_path / "raw").glob("*/*_drive_0001_sync"))
    assert main(["import-kitti", str(drive), "--out", str(tmp_path / "kseq"),
                 "--aerial", str(tmp_path / "kl3" / "aerial.tif")]) == 0
    assert len(load_sequence(tmp_path / "kseq").frames) == 3
    capsys.readouterr()
    assert main(["simulate", str(tmp_path / "one"), "--frames", "1"]) == 1
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "expected 2 to 100000" in err[0]
