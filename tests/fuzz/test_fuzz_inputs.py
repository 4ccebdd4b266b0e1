"""Fuzz harness over every file and argument a user hands skyfix (issue "Hostile input, second round").

For every generated input: exit 0 with complete, valid outputs, or exit 1 with exactly one line on stderr
naming the file (or the argument); never exit 2, never a traceback, never a hang (each case runs under
``fuzz_inputs.time_limit``). Reproducible: derandomized, no example database. The default run is a few
thousand cases; ``SKYFIX_FUZZ_EXAMPLES=10`` multiplies every test's count by ten.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from fuzz_inputs import (
    FIXES,
    FRAMES,
    GPS,
    NASTY_CELLS,
    ODOMETRY,
    REFERENCE_EN,
    REFERENCE_LL,
    T0,
    aerial_json_bytes,
    assert_refused_or_done,
    chance,
    csv_bytes,
    finite,
    make_base_sequence,
    nasty_yaml,
    refused_naming,
    run_cli,
    sequence_yaml_bytes,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[2]
SCALE = max(1, int(os.environ.get("SKYFIX_FUZZ_EXAMPLES", "1")))


def fuzz_settings(n: int) -> settings:
    """``n`` examples (times SKYFIX_FUZZ_EXAMPLES), reproducible; each case's time limit is the
    harness's alarm (a hypothesis deadline would flake on the first, import-heavy case)."""
    return settings(max_examples=n * SCALE, derandomize=True, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                           HealthCheck.data_too_large, HealthCheck.filter_too_much])


@pytest.fixture()
def seq_dir(tmp_path: Path) -> Path:
    root = make_base_sequence(tmp_path / "seq")
    BASE.clear()
    BASE.update({n: (root / n).read_bytes() for n in ("sequence.yaml", "frames.csv", "gps.csv", "aerial.json")})
    return root


#: the valid base folder's files, restored before each case (hypothesis reuses the fixture's folder)
BASE: dict[str, bytes] = {}


# which of a sequence folder's files a case replaces with a generated one (the others stay valid)
SEQ_FILES = {
    "sequence.yaml": sequence_yaml_bytes(),
    "frames.csv": csv_bytes(FRAMES),
    "gps.csv": csv_bytes(GPS),
    "reference.csv": st.one_of(csv_bytes(REFERENCE_LL), csv_bytes(REFERENCE_EN)),
    "aerial.json": aerial_json_bytes(),
}


@st.composite
def hostile_folder(draw: st.DrawFn) -> dict[str, bytes]:
    names = draw(st.lists(st.sampled_from(sorted(SEQ_FILES)), min_size=1, max_size=3, unique=True))
    return {n: draw(SEQ_FILES[n]) for n in names}


def _write(folder: Path, files: dict[str, bytes]) -> None:
    for name in SEQ_FILES:
        data = files.get(name, BASE.get(name))
        if data is None:
            (folder / name).unlink(missing_ok=True)
        else:
            (folder / name).write_bytes(data)


# ---------------------------------------------------------------------------------------------
# the sequence folder: load_sequence, then `skyfix check`
# ---------------------------------------------------------------------------------------------
@fuzz_settings(1000)
@given(files=hostile_folder())
def test_load_sequence_returns_a_valid_sequence_or_names_the_file(seq_dir: Path, files: dict[str, bytes]) -> None:
    from fusion.io.sequence import load_sequence

    _write(seq_dir, files)
    names = [str(seq_dir / n) for n in ("sequence.yaml", "frames.csv", "gps.csv", "reference.csv", "aerial.json",
                                        "aerial.png")]
    seq = refused_naming(lambda: load_sequence(seq_dir), names)
    if seq is None:
        return
    f, g = seq.frames, seq.gps
    assert len(f) >= 1 and finite(f.t) and np.all(np.diff(f.t) > 0) and np.all(np.diff(f.frame) > 0)
    assert len(f.image) == len(f) and len(g) >= 1 and finite(g.t) and np.all(np.diff(g.t) > 0)
    assert np.all(np.abs(g.lat_deg) <= 90) and np.all(np.abs(g.lon_deg) <= 180) and finite(g.x) and finite(g.y)
    assert g.sigma_h_m is None or np.all(~(g.sigma_h_m <= 0))
    cam = seq.camera
    assert 0 < cam.intrinsics.fx and 0.2 <= cam.height_m <= 5 and finite(cam.intrinsics.distortion)
    if seq.reference is not None:
        assert finite(seq.reference.x) and finite(seq.reference.y) and np.all(np.diff(seq.reference.t) > 0)
    ortho = refused_naming(seq.read_aerial, names)
    if ortho is not None:
        assert ortho.image.ndim == 3


@fuzz_settings(400)
@given(files=hostile_folder())
def test_check_says_follows_or_names_the_file(seq_dir: Path, files: dict[str, bytes],
                                               capsys: pytest.CaptureFixture[str]) -> None:
    _write(seq_dir, files)
    rc, out, err = run_cli(capsys, ["check", str(seq_dir)])
    if rc == 1 and not err.strip():  # the check's own report on stdout: it says so and names the broken file
        problems = [ln for ln in out.splitlines() if ln.startswith("  problem: ")]
        assert "does NOT follow" in out and problems and all(str(seq_dir) in p for p in problems), out
        assert "Traceback" not in out and "np.float64" not in out
        return
    assert_refused_or_done(rc, err, [str(seq_dir)])
    assert out.startswith(f"{seq_dir}: follows skyfix-sequence/1")


# ---------------------------------------------------------------------------------------------
# skyfix fuse: frames.csv, gps.csv and a run's fixes.csv / odometry.csv
# ---------------------------------------------------------------------------------------------
@st.composite
def fuse_case(draw: st.DrawFn) -> dict[str, bytes | None]:
    clean = {"frames.csv": FRAMES, "gps.csv": GPS, "fixes.csv": FIXES, "odometry.csv": ODOMETRY}
    out: dict[str, bytes | None] = {}
    hostile = draw(st.sets(st.sampled_from(sorted(clean)), min_size=1, max_size=2))
    for name, cols in clean.items():
        if name in ("fixes.csv", "odometry.csv") and name not in hostile and draw(st.booleans()):
            out[name] = None  # not given
        elif name in hostile:
            out[name] = draw(csv_bytes(cols, max_rows=5))
        else:
            out[name] = _clean_csv(cols)
    return out


def _clean_csv(cols: dict[str, str], n: int = 5) -> bytes:
    from fuzz_inputs import _valid_cell

    rows = [",".join(cols)] + [",".join(_valid_cell(cols[c], k, T0 + 0.5 * k) for c in cols) for k in range(n)]
    return ("\n".join(rows) + "\n").encode()


def _fuse_argv(d: Path, files: dict[str, bytes | None]) -> list[str]:
    argv = ["fuse", "--frames", str(d / "frames.csv"), "--gps", str(d / "gps.csv"), "--out", str(d / "run")]
    for name, flag in (("fixes.csv", "--fixes"), ("odometry.csv", "--odometry")):
        if files[name] is not None:
            argv += [flag, str(d / name)]
    return argv


def _check_run(run: Path, frames_csv: Path) -> None:
    """A finished run: one trajectory row per frame with finite positions, the TUM, GeoJSON and metrics
    beside it, and run.json complete where the command writes one (smooth; fuse does not)."""
    from fusion.io.csvtable import read_csv
    from fusion.io.sequence import read_frames_csv

    frames = read_frames_csv(frames_csv)
    traj = read_csv(run / "trajectory.csv")
    assert len(traj) == len(frames) and np.array_equal(traj.ints("frame"), frames.frame)
    assert finite(traj.floats("x")) and finite(traj.floats("y"))
    tum = [ln for ln in (run / "trajectory.tum").read_text().splitlines() if ln and not ln.startswith("#")]
    assert len(tum) == len(frames)
    assert len(json.loads((run / "trajectory.geojson").read_text())["features"]) >= 1
    json.loads((run / "metrics.json").read_text())
    if (run / "run.json").exists():
        assert json.loads((run / "run.json").read_text())["complete"] is True


@fuzz_settings(300)
@given(files=fuse_case())
def test_fuse_writes_a_complete_run_or_names_the_file(tmp_path: Path, files: dict[str, bytes | None],
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "in"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir()
    for name, data in files.items():
        if data is not None:
            (d / name).write_bytes(data)
    rc, _, err = run_cli(capsys, _fuse_argv(d, files))
    assert_refused_or_done(rc, err, [str(d / n) for n in files])
    if rc == 0:
        _check_run(d / "run", d / "frames.csv")


# ---------------------------------------------------------------------------------------------
# skyfix evaluate: two small trajectory files and its numeric arguments
# ---------------------------------------------------------------------------------------------
@st.composite
def tum_bytes(draw: st.DrawFn) -> bytes:
    n = draw(st.integers(0, 6))
    rows = [[repr(T0 + 0.5 * k), repr(0.5 * k), repr(0.1 * k), "0.0", "0.0", "0.0", "0.0", "1.0"] for k in range(n)]
    for _ in range(draw(st.integers(0, 2)) if rows else 0):
        r = draw(st.integers(0, n - 1))
        rows[r][draw(st.integers(0, 7))] = draw(st.sampled_from(NASTY_CELLS))
    if draw(chance(10)) and rows:
        rows[-1] = rows[-1][:-1]
    sep = draw(st.sampled_from([" ", " ", "\t", ","]))
    text = draw(st.sampled_from(["", "# t x y z qx qy qz qw\n"])) + "\n".join(sep.join(r) for r in rows) + "\n"
    return text.encode() if not draw(chance(5)) else b"\xff" + text.encode()


TRAJ = st.one_of(st.tuples(st.just("tum"), tum_bytes()),
                 st.tuples(st.just("csv"), csv_bytes({"frame": "id", "t": "time", "x": "x", "y": "y", "yaw": "zero"})),
                 st.tuples(st.just("csv"), st.one_of(csv_bytes(REFERENCE_EN), csv_bytes(REFERENCE_LL))))
NUMBER_ARGS = ["--max-dt", "--max-gap", "--rpe-delta"]
NASTY_ARGS = ["nan", "inf", "-inf", "-1", "0", "-0", "1e308", "abc", "", "1e-300", "0.05", "5"]


@fuzz_settings(500)
@given(est=TRAJ, ref=TRAJ, opts=st.lists(st.one_of(
    st.tuples(st.sampled_from(NUMBER_ARGS), st.sampled_from(NASTY_ARGS)),
    st.tuples(st.sampled_from(["--align"]), st.sampled_from(["none", "se2", "sim3", "se3"])),
    st.tuples(st.sampled_from(["--rpe-unit"]), st.sampled_from(["frames", "m"])),
    st.tuples(st.sampled_from(["--frame"]), st.sampled_from(["body", "camera", "auto"])),
    st.tuples(st.sampled_from(["--dims"]), st.sampled_from(["2", "3"])),
    st.tuples(st.sampled_from(["--crs"]), st.sampled_from(["EPSG:32632", "EPSG:4326", "nope", ""])),
    st.tuples(st.just("--interpolate"))), max_size=3))
def test_evaluate_prints_finite_figures_or_names_the_file(tmp_path: Path, est: tuple[str, bytes],
                                                          ref: tuple[str, bytes], opts: list[tuple[str, ...]],
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    e, r = tmp_path / f"est.{est[0]}", tmp_path / f"ref.{ref[0]}"
    for p in tmp_path.glob("*.*"):
        p.unlink()
    e.write_bytes(est[1])
    r.write_bytes(ref[1])
    argv = ["evaluate", str(e), str(r), "--json"] + [a for o in opts for a in o]
    rc, out, err = run_cli(capsys, argv)
    assert_refused_or_done(rc, err, [str(e), str(r)] + [o[0] for o in opts])
    if rc == 0:
        assert isinstance(json.loads(out), dict)


# ---------------------------------------------------------------------------------------------
# configs: `skyfix config show` with --set, and config files
# ---------------------------------------------------------------------------------------------
def _config_keys() -> list[str]:
    from fusion.core.config import Config

    keys = []
    for name, f in Config.model_fields.items():
        sub = getattr(f.annotation, "model_fields", None)
        keys += [f"{name}.{k}" for k in sub] if sub else [name]
    return keys


CONFIG_KEYS = _config_keys()
override_item = st.one_of(
    st.tuples(st.sampled_from(CONFIG_KEYS), nasty_yaml).map(lambda kv: f"{kv[0]}={kv[1]}"),
    st.tuples(st.sampled_from(CONFIG_KEYS + ["ipm", "matcher", "nope.key", "ipm.gsd_m.x", ".gsd_m", "ipm.", "",
                                             "a..b", " ipm . gsd_m "]), nasty_yaml).map(lambda kv: f"{kv[0]}={kv[1]}"),
    st.sampled_from(["ipm.gsd_m", "=", "==", "ipm.gsd_m==1", "=5", "\u00fc=1"]))


@fuzz_settings(600)
@given(preset=st.sampled_from([None, "default", "demo", "nope"]), items=st.lists(override_item, max_size=3))
def test_config_show_with_overrides_prints_a_valid_config_or_names_the_key(tmp_path: Path, preset: str | None,
                                                                           items: list[str],
                                                                           capsys: pytest.CaptureFixture[str]) -> None:
    from fusion.core.config import config_to_yaml, load_config

    argv = ["config", "show"] + ([preset] if preset else []) + [a for it in items for a in ("--set", it)]
    rc, out, err = run_cli(capsys, argv)
    keys = [it.split("=", 1)[0].strip() for it in items]
    assert_refused_or_done(rc, err, ["--set", "nope"] + [k for k in keys if k])
    if rc == 0:  # the printed config is complete: it loads back to itself
        p = tmp_path / "shown.yaml"
        p.write_text(out)
        assert config_to_yaml(load_config(p)) == out


@st.composite
def config_file_bytes(draw: st.DrawFn) -> bytes:
    lines = []
    if draw(st.booleans()):
        lines.append(f"inherit: {draw(st.sampled_from(['default', 'demo', 'nope', '[]', 'run']))}")
    for key in draw(st.lists(st.sampled_from(CONFIG_KEYS), max_size=4)):
        sec, _, k = key.partition(".")
        lines += [f"{sec}:", f"  {k}: {draw(nasty_yaml)}"] if k else [f"{sec}: {draw(nasty_yaml)}"]
    text = "\n".join(lines) + "\n"
    data = text.encode()
    if draw(chance(10)):
        data = b"\xef\xbb\xbf" + data
    if draw(chance(5)):
        data = data + b"\xff"
    return data


@fuzz_settings(400)
@given(data=config_file_bytes())
def test_a_config_file_shows_or_names_the_file(tmp_path: Path, data: bytes,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "run.yaml"
    cfg.write_bytes(data)
    rc, out, err = run_cli(capsys, ["config", "show", str(cfg)])
    assert_refused_or_done(rc, err, [str(cfg)])
    if rc == 0:
        assert yaml.safe_load(out)["preset"]


# ---------------------------------------------------------------------------------------------
# CLI arguments of every command that reads files, pointed at odd paths and given odd values
# ---------------------------------------------------------------------------------------------
ODD_PATHS = ["", ".", "/", "/proc/self/mem", "/dev/null", "/nonexistent/x", "seq", "seq/frames.csv", "a\u00fcb",
             "x" * 300, "-", "seq/images"]


@fuzz_settings(500)
@given(command=st.sampled_from(["check", "evaluate", "fuse", "export", "smooth", "localize", "filter", "config"]),
       paths=st.lists(st.sampled_from(ODD_PATHS), min_size=0, max_size=3),
       extra=st.lists(st.sampled_from(["--out", "--crs", "--epoch", "--format", "--config", "--set", "--max-dt",
                                        "--frame", "--bogus", "-x", "--estimator", "--", "nan", "1e309", "show",
                                        "list", "EPSG:32632", "kml", "ekf"]), max_size=4))
def test_odd_arguments_are_one_line(seq_dir: Path, command: str, paths: list[str], extra: list[str],
                                    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(seq_dir.parent)
    argv = [command] + paths + extra
    if command in ("smooth", "localize", "filter") and "--out" not in extra:
        return  # with valid arguments these run the pipeline: the slow test does that
    rc, out, err = run_cli(capsys, argv)
    if command == "check" and rc == 1 and not err.strip():  # the check's report, on stdout
        assert "does NOT follow" in out and "problem: " in out and "Traceback" not in out, out
        return
    # the line names an argument or a path of the command line, or says what is missing
    assert_refused_or_done(rc, err, [a for a in argv if a] + ["argument", "usage", "the following arguments",
                                                              "sequence.yaml", "frames.csv", "gps.csv"])


# ---------------------------------------------------------------------------------------------
# the pipeline on the tiny sequence, mutated (slow: a subprocess per case, under a timeout)
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from fusion.sim import simulate

    root = tmp_path_factory.mktemp("tiny-fuzz") / "seq"
    simulate(root, "demo", 4, n_frames=16, width=320, height=180)
    return root


def _mutate_gps(text: str, how: str) -> str:
    lines = text.splitlines()
    head, rows = lines[0], lines[1:]
    cols = head.split(",")
    if how == "nan-sigma" and "sigma_h" in cols:
        i = cols.index("sigma_h")
        rows = [",".join("" if j == i else c for j, c in enumerate(r.split(","))) for r in rows]
    elif how == "gap":
        rows = rows[: len(rows) // 3] + rows[2 * len(rows) // 3:]
    elif how == "crlf-bom":
        return "\ufeff" + "\r\n".join([head] + rows) + "\r\n"
    elif how == "one-fix":
        rows = rows[:1]
    return "\n".join([head] + rows) + "\n"


@pytest.mark.slow
@settings(max_examples=4 * SCALE, derandomize=True, database=None, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(command=st.sampled_from(["localize", "smooth"]),
       gps=st.sampled_from(["nan-sigma", "gap", "crlf-bom", "one-fix", "none"]),
       drop_image=st.booleans())
def test_the_pipeline_on_a_mutated_tiny_sequence_finishes_or_names_the_file(tiny: Path, tmp_path: Path,
                                                                             command: str, gps: str,
                                                                             drop_image: bool) -> None:
    seq = tmp_path / f"seq-{command}-{gps}-{drop_image}"
    if seq.exists():
        shutil.rmtree(seq)
    shutil.copytree(tiny, seq)
    (seq / "gps.csv").write_text(_mutate_gps((tiny / "gps.csv").read_text(), gps), newline="")
    if drop_image:
        next(iter(sorted((seq / "images").iterdir()))).write_bytes(b"")
    run = tmp_path / f"run-{command}-{gps}-{drop_image}"
    r = subprocess.run([sys.executable, "-m", "fusion", command, str(seq), "--out", str(run)], capture_output=True,
                       text=True, cwd=ROOT, timeout=600)
    assert_refused_or_done(r.returncode, r.stderr, [str(seq)])
    if r.returncode == 0:
        from fusion.io.csvtable import read_csv

        n = len(read_csv(seq / "frames.csv"))
        assert len(read_csv(run / "fixes.csv")) == n
        if command == "smooth":
            _check_run(run, seq / "frames.csv")
