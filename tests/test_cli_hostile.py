"""Hostile input, second round, through the CLI: nothing of the user's is lost (``simulate``, ``import``
and ``import-kitti`` replace only their own previous output, and only with --force), and every OS
error a user can cause is one line naming the path with exit code 1, never an internal error (2)."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from fusion.cli import main
from fusion.io.outdir import MARKER

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"n_frames": 4, "width": 160, "height": 90, "aerial_gsd_m": 0.2}


def _tree(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` with its bytes (what 'nothing lost' compares)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """Run the CLI in-process; it must exit 1 with exactly one line on stderr, which is returned."""
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 1 and len(lines) == 1, (rc, err)
    assert "internal error" not in lines[0] and "Traceback" not in err
    return lines[0]


def _user_folder(root: Path) -> Path:
    (root / "notes").mkdir(parents=True)
    (root / "ride.mp4").write_bytes(b"\0\1\2 the user's video")
    (root / "notes" / "todo.txt").write_text("keep me\n")
    return root


@pytest.fixture()
def small_presets(monkeypatch: pytest.MonkeyPatch) -> None:
    """The CLI's simulate at a few small frames: the same code path, seconds instead of minutes."""
    import fusion.sim.run as run

    real = run.get_preset
    monkeypatch.setattr(run, "get_preset", lambda name: real(name).with_overrides(**SMALL))


# ---------------------------------------------------------------------------------------------
# output folders: never delete or replace what skyfix did not write
# ---------------------------------------------------------------------------------------------
def _commands(tmp_path: Path, out: str) -> dict[str, list[str]]:
    video = tmp_path / "in" / "ride.avi"
    video.parent.mkdir(exist_ok=True)
    video.write_bytes(b"not decoded: the output is refused before")
    drive = tmp_path / "in" / "drive_sync"
    drive.mkdir(exist_ok=True)
    return {"simulate": ["simulate", out],
            "import": ["import", str(video), "--track", str(tmp_path / "in" / "t.gpx"), "--aerial",
                       str(tmp_path / "in" / "a.tif"), "--out", out, "--hfov", "90"],
            "import-kitti": ["import-kitti", str(drive), "--out", out]}


@pytest.mark.parametrize("command", ["simulate", "import", "import-kitti"])
@pytest.mark.parametrize("force", [False, True])
def test_a_folder_of_the_users_is_refused_even_with_force(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                          command: str, force: bool) -> None:
    out = _user_folder(tmp_path / "mine")
    before = _tree(out)
    line = _one_line_error(capsys, _commands(tmp_path, str(out))[command] + (["--force"] if force else []))
    assert f"skyfix {command}: error: {out}: exists, is not empty and was not written by skyfix" in line
    assert ("even with --force" if force else "--force replaces only a previous skyfix output") in line
    assert _tree(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["in", "mine"]


@pytest.mark.parametrize("command", ["simulate", "import", "import-kitti"])
def test_a_file_at_the_output_path_is_refused_even_with_force(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                              command: str) -> None:
    out = tmp_path / "seq"
    out.write_bytes(b"a file, not a folder")
    line = _one_line_error(capsys, _commands(tmp_path, str(out))[command] + ["--force"])
    assert f"{out}: exists and is not a folder; skyfix will not replace it (not even with --force)" in line
    assert out.read_bytes() == b"a file, not a folder"


def test_simulate_dot_is_one_clear_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    here = _user_folder(tmp_path / "here")
    before = _tree(here)
    monkeypatch.chdir(here)
    for argv in (["simulate", "."], ["simulate", ".", "--force"], ["simulate", ".."]):
        line = _one_line_error(capsys, argv)
        assert "is the current folder (or holds it)" in line and "give a new folder's name" in line
    assert _tree(here) == before


def test_a_symbolic_link_is_not_replaced(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = _user_folder(tmp_path / "target")
    (tmp_path / "link").symlink_to(target)
    line = _one_line_error(capsys, ["simulate", str(tmp_path / "link"), "--force"])
    assert f"{tmp_path / 'link'}: is a symbolic link (to {target})" in line
    assert (tmp_path / "link").is_symlink() and (target / "ride.mp4").exists()


def test_force_replaces_only_a_previous_skyfix_output(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                      small_presets: None) -> None:
    out, beside = tmp_path / "seq", tmp_path / "beside.txt"
    beside.write_text("the user's, next to the output")
    assert main(["simulate", str(out), "--seed", "1"]) == 0
    assert (out / MARKER).read_text().startswith("skyfix-output: 1\nwritten_by: skyfix simulate\n")
    first = _tree(out)
    line = _one_line_error(capsys, ["simulate", str(out), "--seed", "2"])
    assert "exists (a previous skyfix output); pass --force to replace it" in line and _tree(out) == first
    assert main(["simulate", str(out), "--seed", "2", "--force"]) == 0
    second = _tree(out)
    assert second["gps.csv"] != first["gps.csv"] and set(second) == set(first)
    # a file the user put into the output, or changed there, is theirs: --force refuses, naming it
    (out / "my-notes.txt").write_text("mine")
    line = _one_line_error(capsys, ["simulate", str(out), "--force"])
    assert "holds files skyfix did not write or that changed since (my-notes.txt)" in line
    (out / "my-notes.txt").unlink()
    (out / "frames.csv").write_bytes(second["frames.csv"] + b"# edited by hand\n")
    assert "(frames.csv)" in _one_line_error(capsys, ["simulate", str(out), "--force"])
    assert (out / "frames.csv").read_bytes().endswith(b"# edited by hand\n")
    assert beside.read_text() == "the user's, next to the output"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["beside.txt", "seq"]  # no staging left


def test_an_empty_folder_is_filled(tmp_path: Path, small_presets: None) -> None:
    (tmp_path / "seq").mkdir()
    assert main(["simulate", str(tmp_path / "seq")]) == 0
    assert (tmp_path / "seq" / "frames.csv").is_file() and (tmp_path / "seq" / MARKER).is_file()


def test_staging_of_a_killed_run_is_removed_by_the_next(tmp_path: Path) -> None:
    out = tmp_path / "seq"
    code = textwrap.dedent(f"""\
        import os, signal
        from fusion.sim import simulate
        def die(done, total):
            if done == 2:
                os.kill(os.getpid(), signal.SIGKILL)
        simulate({str(out)!r}, "demo", 0, progress=die, **{SMALL!r})
        """)
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, timeout=120, capture_output=True)
    assert r.returncode == -signal.SIGKILL
    stale = [p for p in tmp_path.iterdir() if p.name.startswith(".seq.partial-")]
    assert len(stale) == 1 and (stale[0] / MARKER).is_file() and not out.exists()
    # a live run's staging and a user's folder that only looks like one are left alone
    sleeper = subprocess.Popen(["sleep", "60"])
    try:
        live = tmp_path / f".seq.partial-{sleeper.pid}"
        live.mkdir()
        (live / MARKER).write_text("skyfix-output: 1\n")
        lookalike = _user_folder(tmp_path / ".seq.partial-1")  # PID 1 is alive, but no marker anyway
        from fusion.sim import simulate

        simulate(out, "demo", 0, **SMALL)  # type: ignore[arg-type]
        assert not stale[0].exists() and (out / "frames.csv").is_file()
        assert live.is_dir() and (lookalike / "ride.mp4").is_file()
    finally:
        sleeper.kill()
        sleeper.wait()


def test_a_previous_output_moved_aside_by_a_killed_run_comes_back(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    old = tmp_path / f".seq.old-{int(dead.stdout)}"
    old.mkdir()
    (old / MARKER).write_text("skyfix-output: 1\nfiles:\n")
    (old / "frames.csv").write_text("frame,t\n0,1.0\n")
    from fusion.core.errors import InputError
    from fusion.io.outdir import check_output_folder

    with pytest.raises(InputError, match="a previous skyfix output"):
        check_output_folder(tmp_path / "seq")
    assert (tmp_path / "seq" / "frames.csv").read_text() == "frame,t\n0,1.0\n" and not old.exists()


# ---------------------------------------------------------------------------------------------
# OS errors: one line naming the path and what to do, exit 1
# ---------------------------------------------------------------------------------------------
def _hand_written_seq(root: Path) -> Path:
    root.mkdir()
    (root / "sequence.yaml").write_text("format: skyfix-sequence/1\ncamera: {width: 64, height: 48, "
                                        "hfov_deg: 90, height_m: 1.6}\n")
    (root / "frames.csv").write_text("frame,t\n0,1700000000.0\n1,1700000000.5\n")
    (root / "gps.csv").write_text("t,lat,lon\n1700000000.0,48.15,11.45\n1700000000.5,48.15001,11.45\n")
    (root / "images").mkdir()
    for k in range(2):
        cv2.imwrite(str(root / "images" / f"{k:06d}.png"), np.zeros((48, 64, 3), np.uint8))
    cv2.imwrite(str(root / "aerial.png"), np.full((20, 30, 3), 90, np.uint8))
    from fusion.core.geodesy import WorkingFrame

    x, y = (float(v) for v in WorkingFrame("EPSG:32632").to_xy(11.45, 48.15))  # under the GPS track
    (root / "aerial.json").write_text(json.dumps({"crs": "EPSG:32632",
                                                  "transform": [x - 0.75, 0.05, 0, y + 0.5, 0, -0.05]}))
    return root


@pytest.mark.parametrize("command", ["smooth", "localize", "filter"])
def test_a_run_folder_under_proc_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             command: str) -> None:
    seq = _hand_written_seq(tmp_path / "seq")
    line = _one_line_error(capsys, [command, str(seq), "--out", "/proc/skyfix-run"])
    assert line == (f"skyfix {command}: error: /proc/skyfix-run: cannot create the run folder (No such file or "
                    "directory); choose a path on a writable disk that you may write to")


def test_simulate_under_proc_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    line = _one_line_error(capsys, ["simulate", "/proc/skyfix-seq"])
    assert "/proc/skyfix-seq: cannot create the output folder (No such file or directory)" in line


def _exported_run(tmp_path: Path) -> tuple[Path, Path]:
    from fusion.core.geodesy import WorkingFrame
    from fusion.core.types import Estimate
    from fusion.io.trajectory import write_run_trajectory

    run = tmp_path / "run"
    write_run_trajectory(run, [Estimate(k, 1.7e9 + k, 690000.0 + k, 5335000.0, 0.0, np.eye(3)) for k in range(3)],
                         WorkingFrame("EPSG:32632"))
    previous = tmp_path / "track.gpx"
    previous.write_bytes(b"<gpx>the previous export</gpx>")
    return run, previous


@pytest.mark.parametrize("code,where,hint", [
    (errno.ENOSPC, "fsync", "no space left on the device; free some space or choose another disk"),
    (errno.EROFS, "mkstemp", "read-only file system; choose a path on a writable disk"),
    (errno.EACCES, "mkstemp", "permission denied; check its permissions or choose another path"),
])
def test_a_failed_write_is_one_line_and_keeps_the_previous_file(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                 monkeypatch: pytest.MonkeyPatch, code: int,
                                                                 where: str, hint: str) -> None:
    """Disk full, a read-only or forbidden folder (simulated: the tests run as root on a writable disk)."""
    import fusion.io.csvtable as csvtable

    run, previous = _exported_run(tmp_path)

    def fail(*args: object, **kwargs: object) -> None:
        raise OSError(code, os.strerror(code), *(() if where == "fsync" else (str(previous.parent),)))

    monkeypatch.setattr(csvtable.os if where == "fsync" else csvtable.tempfile, where, fail)
    line = _one_line_error(capsys, ["export", str(run), "--out", str(previous)])
    where_named = previous if where == "fsync" else previous.parent  # the file being written, or its folder
    assert line == f"skyfix export: error: {where_named}: {hint}" + (
        " (finished outputs are intact)" if code == errno.ENOSPC else "")
    assert previous.read_bytes() == b"<gpx>the previous export</gpx>"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "track.gpx"]  # no temporary left


@pytest.mark.parametrize("exc,expected", [
    (FileNotFoundError(errno.ENOENT, "No such file or directory", "/data/odo.csv"),
     "/data/odo.csv: no such file or folder; check the path"),
    (IsADirectoryError(errno.EISDIR, "Is a directory", "/data/images/000001.png"),
     "/data/images/000001.png: is a folder; expected a file"),
    (PermissionError(errno.EACCES, "Permission denied", "/data/run"),
     "/data/run: permission denied; check its permissions or choose another path"),
    (OSError(errno.EROFS, "Read-only file system", "/mnt/ro/run"),
     "/mnt/ro/run: read-only file system; choose a path on a writable disk"),
    (OSError(errno.ENOSPC, "No space left on device", "/data/run/fixes.csv"),
     "/data/run/fixes.csv: no space left on the device"),
    (OSError(errno.EXDEV, "Invalid cross-device link", "/a", None, "/b"),
     "/a -> /b: Invalid cross-device link (errno 18)"),
])
def test_os_errors_anywhere_become_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            monkeypatch: pytest.MonkeyPatch, exc: OSError, expected: str) -> None:
    """The CLI's one mapping, for an OS error raised from code that does not know it is the user's."""
    import fusion.pipeline as pipeline

    def boom(*args: object, **kwargs: object) -> None:
        raise exc

    monkeypatch.setattr(pipeline, "smooth_sequence", boom)
    line = _one_line_error(capsys, ["smooth", str(tmp_path), "--out", str(tmp_path / "run")])
    assert line.startswith(f"skyfix smooth: error: {expected}"), line


def test_an_os_error_without_errno_stays_an_internal_error(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    import fusion.pipeline as pipeline

    def boom(*args: object, **kwargs: object) -> None:
        raise OSError("cannot encode image")  # skyfix's own failure, not the file system's

    monkeypatch.setattr(pipeline, "smooth_sequence", boom)
    assert main(["smooth", str(tmp_path), "--out", str(tmp_path / "run")]) == 2
    assert "internal error: OSError: cannot encode image" in capsys.readouterr().err


def test_a_closed_pipe_is_one_line(tmp_path: Path) -> None:
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before skyfix writes a byte
    try:
        r = subprocess.run([sys.executable, "-m", "fusion", "config", "show", "demo"], stdout=write_end,
                           stderr=subprocess.PIPE, text=True, cwd=ROOT, timeout=120)
    finally:
        os.close(write_end)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert lines[0].startswith("skyfix config: error: output closed early (broken pipe)")


def test_nan_in_the_aerial_json_transform_is_refused_naming_it(tmp_path: Path) -> None:
    from fusion.core.errors import InputError
    from fusion.io.sequence import load_sequence

    seq = _hand_written_seq(tmp_path / "seq")
    (seq / "aerial.json").write_text('{"crs": "EPSG:32632", "transform": [NaN, 0.05, 0, 5336000.0, 0, -0.05]}')
    with pytest.raises(InputError, match=r"aerial\.json: 'transform': .*finite"):
        load_sequence(seq).read_aerial()


# ---------------------------------------------------------------------------------------------
# found by the fuzz harness (tests/fuzz/test_fuzz_inputs.py)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv,expected", [
    (["evaluate", "a.tum"], "skyfix evaluate: error: the following arguments are required: ref"),
    (["evaluate", "a.tum", "b.tum", "--max-dt", "abc"], "argument --max-dt: invalid float value: 'abc'"),
    (["config", "show", "--bogus"], "skyfix: error: unrecognized arguments: --bogus"),
    (["fuse", "--frames"], "argument --frames: expected one argument"),
    (["nope"], "argument COMMAND: invalid choice: 'nope'"),
])
def test_a_bad_command_line_is_one_line_and_exit_1(capsys: pytest.CaptureFixture[str], argv: list[str],
                                                   expected: str) -> None:
    """argparse printed its usage block and exited 2, the code of skyfix's internal errors."""
    line = _one_line_error(capsys, argv)
    assert expected in line and line.endswith("--help)"), line


@pytest.mark.parametrize("items,expected", [
    (["ipm.gsd_m=["], "--set 'ipm.gsd_m=[': the value is not valid YAML"),  # was a yaml ScannerError
    (["ipm=5", "ipm.gsd_m=0.1"], "an earlier --set gave 'ipm' a value, not a section"),  # was a TypeError
    (["ipm..gsd_m=0.1"], "has an empty name; expected SECTION.KEY=VALUE"),
    (["ipm.gsd_m=.nan"], "ipm.gsd_m"),
])
def test_bad_set_overrides_are_one_line(capsys: pytest.CaptureFixture[str], items: list[str], expected: str) -> None:
    argv = ["config", "show", "demo"] + [a for it in items for a in ("--set", it)]
    assert expected in _one_line_error(capsys, argv)


def test_config_show_applies_set(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", "demo", "--set", "ipm.gsd_m=0.07"]) == 0
    assert "gsd_m: 0.07" in capsys.readouterr().out


@pytest.mark.parametrize("crs", ["EPSG:4326", "nope"])
def test_a_crs_argument_that_is_not_a_working_crs_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                              crs: str) -> None:
    """`--crs EPSG:4326` was an internal error (ValueError: working CRS must be projected)."""
    est = tmp_path / "est.tum"
    est.write_text("1700000000.0 0 0 0 0 0 0 1\n1700000001.0 1 0 0 0 0 0 1\n")
    for argv in (["evaluate", str(est), str(est), "--crs", crs],
                 ["fuse", "--frames", str(est), "--gps", str(est), "--out", str(tmp_path / "run"), "--crs", crs]):
        assert _one_line_error(capsys, argv).startswith(f"skyfix {argv[0]}: error: --crs '{crs}': ")


def _fuse_files(root: Path) -> dict[str, Path]:
    root.mkdir()
    files = {"frames": root / "frames.csv", "gps": root / "gps.csv", "odometry": root / "odometry.csv",
             "fixes": root / "fixes.csv"}
    files["frames"].write_text("frame,t\n0,1700000000.0\n1,1700000000.5\n")
    files["gps"].write_text("t,lat,lon\n1700000000.0,48.15,11.45\n1700000000.5,48.15001,11.45\n")
    files["odometry"].write_text("frame_i,frame_j,dx,dy,dyaw,sigma_dx,sigma_dy,sigma_dyaw,source\n"
                                 "0,1,0.5,0,0,0.01,0.01,0.01,external\n1,2,0.5,0,0,0.01,0.01,0.01,external\n")
    files["fixes"].write_text("frame,t,status,x,y,sigma_x,sigma_y\n0,1700000000.0,ok,682000,5336000,1,1\n"
                              "7,1700000003.5,ok,682001,5336000,1,1\n")
    return files


@pytest.mark.parametrize("which,line,field,fid", [("odometry", 3, "frame_j", 2), ("fixes", 3, "frame", 7)])
def test_fuse_names_the_run_file_with_a_frame_frames_csv_lacks(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                               which: str, line: int, field: str, fid: int) -> None:
    """The back end said "'frame_j': odometry 1->2: frame 2 is not among the frames", naming no file."""
    f = _fuse_files(tmp_path / "in")
    argv = ["fuse", "--frames", str(f["frames"]), "--gps", str(f["gps"]), "--out", str(tmp_path / "run"),
            f"--{which}", str(f[which])]
    msg = _one_line_error(capsys, argv)
    assert msg.startswith(f"skyfix fuse: error: {f[which]}:{line}: '{field}': frame {fid} is not in frames.csv"), msg


def test_too_few_poses_to_align_names_both_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """'se2 alignment needs at least 2 associated poses, got 1' named neither file."""
    est = tmp_path / "one.tum"
    est.write_text("1700000000.0 0 0 0 0 0 0 1\n")
    line = _one_line_error(capsys, ["evaluate", str(est), str(est), "--align", "se2", "--frame", "body"])
    assert line.startswith(f"skyfix evaluate: error: {est} against {est}: se2 alignment needs at least 2"), line
