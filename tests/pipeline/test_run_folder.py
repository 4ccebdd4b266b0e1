"""The run folder's manifest (fusion.io.manifest) and the resume cache's file (fusion.cache), without
running the pipeline: what a re-run keeps, what it removes, and what it never touches."""

from __future__ import annotations

import json
import os
from pathlib import Path
from types import SimpleNamespace

import pytest

from fusion.cache import StepCache
from fusion.core.config import Config, config_to_yaml
from fusion.io.manifest import MANIFEST, config_sha256, listing, read_manifest, start_run


class FakeSeq:
    """What start_run reads of a sequence: its folder and its frames' files."""

    def __init__(self, root: Path, n: int = 3) -> None:
        self.root, self.n = root, n
        self.frames = SimpleNamespace(lidar=None)
        (root / "images").mkdir(parents=True, exist_ok=True)
        for name in ("sequence.yaml", "frames.csv", "gps.csv"):
            (root / name).write_text(name)
        for i in range(n):
            self.image_path(i).write_bytes(b"img%d" % i)

    def __len__(self) -> int:
        return self.n

    def image_path(self, i: int) -> Path:
        return self.root / "images" / f"{i:06d}.png"

    def lidar_path(self, i: int) -> Path | None:
        return None


def _cfg(min_inliers: int = 12) -> Config:
    c = Config()
    return c.model_copy(update={"registration": c.registration.model_copy(update={"min_inliers": min_inliers})})


def _complete_run(out: Path, seq: FakeSeq, cfg: Config, command: str = "smooth") -> None:
    run = start_run(out, cfg, seq, command=command)
    (out / "fixes.csv").write_text(f"fixes of {command}\n")
    (out / "plots").mkdir(exist_ok=True)
    (out / "plots" / "a.png").write_bytes(b"png")
    (out / ".cache").mkdir(exist_ok=True)
    (out / ".cache" / "frontend-x.jsonl").write_text("{}\n")
    run.finish()


def _files(out: Path) -> set[str]:
    return set(listing(out))


def test_complete_manifest_lists_every_output_with_size_and_hash(tmp_path: Path) -> None:
    seq = FakeSeq(tmp_path / "seq")
    out = tmp_path / "run"
    _complete_run(out, seq, _cfg())
    m = read_manifest(out)
    assert m is not None and m["complete"] is True and m["command"] == "smooth"
    assert m["config_sha256"] == config_sha256(_cfg())
    assert set(m["outputs"]) == {"config.yaml", "fixes.csv", "plots/a.png"}  # not run.json, not .cache
    assert m["outputs"]["fixes.csv"]["size"] == len("fixes of smooth\n")
    assert set(m["inputs"]["files"]) == {"sequence.yaml", "frames.csv", "gps.csv"}
    assert m["inputs"]["frame_files"]["count"] == 3


def test_a_run_in_progress_says_so(tmp_path: Path) -> None:
    seq = FakeSeq(tmp_path / "seq")
    out = tmp_path / "run"
    start_run(out, _cfg(), seq, command="smooth")
    m = json.loads((out / MANIFEST).read_text())
    assert m["complete"] is False and "outputs" not in m
    assert (out / "config.yaml").read_text() == config_to_yaml(_cfg())


def test_same_config_and_inputs_keep_the_outputs_and_cache(tmp_path: Path) -> None:
    seq = FakeSeq(tmp_path / "seq")
    out = tmp_path / "run"
    _complete_run(out, seq, _cfg())
    run = start_run(out, _cfg(), seq, command="smooth")
    assert run.notes == []
    assert {"fixes.csv", "plots/a.png"} <= _files(out)
    assert (out / ".cache" / "frontend-x.jsonl").exists()


@pytest.mark.parametrize("change", ["config", "image", "gps"])
def test_another_config_or_other_inputs_start_clean(tmp_path: Path, change: str) -> None:
    seq = FakeSeq(tmp_path / "seq")
    out = tmp_path / "run"
    _complete_run(out, seq, _cfg())
    (out / "mine.txt").write_text("the user's own file")
    cfg = _cfg()
    if change == "config":
        cfg = _cfg(13)
    elif change == "image":
        st = seq.image_path(1).stat()
        os.utime(seq.image_path(1), ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    else:
        (seq.root / "gps.csv").write_text("other gps")
    run = start_run(out, cfg, seq, command="smooth")
    assert _files(out) == {"config.yaml", "mine.txt"}  # the old outputs went, the user's file stayed
    assert not (out / ".cache").exists()
    assert len(run.notes) == 1 and "started clean" in run.notes[0]
    assert ("another config" in run.notes[0]) == (change == "config")


def test_another_command_removes_its_outputs_but_keeps_the_cache(tmp_path: Path) -> None:
    seq = FakeSeq(tmp_path / "seq")
    out = tmp_path / "run"
    _complete_run(out, seq, _cfg(), command="filter")
    start_run(out, _cfg(), seq, command="smooth")
    assert _files(out) == {"config.yaml"}
    assert (out / ".cache" / "frontend-x.jsonl").exists()


def test_an_interrupted_runs_outputs_are_known_from_its_start(tmp_path: Path) -> None:
    """A run killed before its manifest listed anything: the files changed since it started are its own."""
    seq = FakeSeq(tmp_path / "seq")
    out = tmp_path / "run"
    out.mkdir()
    (out / "mine.txt").write_text("the user's own file")
    start_run(out, _cfg(), seq, command="smooth")
    (out / "fixes.csv").write_text("half a run")  # written, then the run was killed
    start_run(out, _cfg(13), seq, command="smooth")
    assert _files(out) == {"config.yaml", "mine.txt"}
    # and a third run, of the same config as the second, keeps what the second wrote
    (out / "odometry.csv").write_text("second run")
    start_run(out, _cfg(13), seq, command="smooth")
    assert "odometry.csv" in _files(out)


def test_stale_outputs_of_the_same_run_go_when_it_completes(tmp_path: Path) -> None:
    seq = FakeSeq(tmp_path / "seq")
    out = tmp_path / "run"
    _complete_run(out, seq, _cfg())
    run = start_run(out, _cfg(), seq, command="smooth")
    (out / "fixes.csv").write_text("again\n")  # this run rewrites fixes.csv only
    m = run.finish()
    assert set(m["outputs"]) == {"config.yaml", "fixes.csv"}
    assert _files(out) == {"config.yaml", "fixes.csv"}  # plots/a.png was not this run's: removed


def test_a_hostile_manifest_deletes_nothing_outside_the_folder(tmp_path: Path) -> None:
    seq = FakeSeq(tmp_path / "seq")
    out = tmp_path / "run"
    _complete_run(out, seq, _cfg())
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    (out / "link.csv").symlink_to(victim)
    m = json.loads((out / MANIFEST).read_text())
    for rel in ("../victim.txt", str(victim), "link.csv", "", 7):
        m["outputs"][rel] = {"size": 1, "sha256": "0"}
    (out / MANIFEST).write_text(json.dumps(m, default=str))
    start_run(out, _cfg(13), seq, command="smooth")
    assert victim.read_text() == "keep me"
    assert (out / "link.csv").is_symlink()


def test_a_folder_from_an_older_skyfix_is_judged_by_its_config_yaml(tmp_path: Path) -> None:
    seq = FakeSeq(tmp_path / "seq")
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.yaml").write_text(config_to_yaml(_cfg()))
    (out / "trajectory.csv").write_text("old")
    (out / "notes.txt").write_text("the user's own file")
    start_run(out, _cfg(), seq, command="smooth")
    assert "trajectory.csv" in _files(out)  # the same config: kept until replaced
    (out / MANIFEST).unlink()
    run = start_run(out, _cfg(13), seq, command="smooth")
    assert _files(out) == {"config.yaml", "notes.txt"} and "another config" in run.notes[0]


def test_cache_cuts_a_torn_line_and_never_writes_a_key_twice(tmp_path: Path) -> None:
    p = tmp_path / "c.jsonl"
    c = StepCache(p)
    c.put("fix", 1, {"a": 1}, ms=250.0)
    c.put("fix", 2, {"a": 2}, ms=750.0)
    c.close()
    with p.open("a") as f:
        f.write('{"k": "fix", "f": 3, "v": {"a"')  # a kill in the middle of a line
    c = StepCache(p)
    assert len(c) == 2
    c.put("fix", 2, {"a": 2})  # already there: not written again
    c.put("fix", 3, {"a": 3})
    assert c.get("fix", 1) == {"a": 1} and c.get("fix", 1) == {"a": 1} and c.get("fix", 9) is None
    assert c.hits == 1  # a step read twice counts once
    assert c.saved_s == pytest.approx(0.25)
    c.close()
    keys = [(r["k"], r["f"]) for r in map(json.loads, p.read_text().splitlines())]
    assert keys == [("fix", 1), ("fix", 2), ("fix", 3)]


def test_a_folder_that_is_not_a_skyfix_run_is_refused_and_left_as_it_was(tmp_path: Path) -> None:
    """A user's folder that happens to hold files named as a run's outputs (its own config.yaml, a
    report.md) and no run.json: a run there would replace them, so it is refused, byte for byte untouched."""
    from fusion.core.errors import SkyfixError

    seq = FakeSeq(tmp_path / "seq")
    out = tmp_path / "mine"
    out.mkdir()
    files = {"config.yaml": b"camera: {fx: 1}\nmy_tool: true\n", "report.md": b"# my report\n",
             "notes.txt": b"notes\n", ".draft.tmp": b"an editor's file\n"}
    for name, data in files.items():
        (out / name).write_bytes(data)
    with pytest.raises(SkyfixError, match="not a skyfix run folder"):
        start_run(out, _cfg(), seq, command="smooth")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == files


def test_a_file_the_user_adds_after_an_interrupt_stays(tmp_path: Path) -> None:
    seq = FakeSeq(tmp_path / "seq")
    out = tmp_path / "run"
    start_run(out, _cfg(), seq, command="smooth")
    (out / "fixes.csv").write_text("half a run")  # written, then the run was killed
    (out / "notes.txt").write_text("the user's note, written after the kill")
    start_run(out, _cfg(13), seq, command="smooth")  # another config: starts clean
    assert _files(out) == {"config.yaml", "notes.txt"}
