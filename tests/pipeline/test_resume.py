"""An interrupted run, resumed: the same outputs as an uninterrupted run, byte for byte, from only the
steps the first run did not finish; and a run folder re-used with another config never mixes runs.

Compared byte for byte: every output but ``metrics.json`` and ``report.md``, which carry the run's
notes, where a resumed run says how many steps it reused and the time they had cost, and what it
removed of the folder's previous run (compared with those notes and the folder's path taken out),
and ``run.json`` (start and end times) and ``.cache/`` (each step's time)."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import fusion.pipeline as pl
from fusion import frames
from fusion.cache import StepCache
from fusion.core.config import config_to_yaml
from fusion.io.csvtable import read_csv
from fusion.io.manifest import config_sha256, listing
from fusion.pipeline import localize_sequence, resolve_config, smooth_sequence
from fusion.sim import faults

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow
WITH_NOTES = ("metrics.json", "report.md")
#: the notes that tell how a run used its folder: what it reused (with the time saved), what it removed
RUN_NOTES = ("front-end steps from", "output file(s)")


class Calls:
    """Counts pass 1's rows (``_FrontEnd.motion``), the visual fixes and the re-checks computed
    (``fusion.frames.localize_one``, told apart by the localizer the visual pass hands it); with ``stage``, raises
    KeyboardInterrupt (a Ctrl-C) instead of computing that stage's step number ``stop_after + 1``."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, stage: str | None = None, stop_after: int = 0) -> None:
        self.n = {"motion": 0, "fix": 0, "recheck": 0}
        self.stage, self.stop_after = stage, stop_after
        self._lock = threading.Lock()
        motion, loc = pl._FrontEnd.motion, frames.localize_one

        def counted_motion(fe: pl._FrontEnd, *a: object, **k: object) -> object:
            self._tick("motion")
            return motion(fe, *a, **k)  # type: ignore[arg-type]

        def counted_loc(*a: object, **k: object) -> object:
            self._tick("fix" if "localizer" in k else "recheck")
            return loc(*a, **k)  # type: ignore[arg-type]

        monkeypatch.setattr(pl._FrontEnd, "motion", counted_motion)
        monkeypatch.setattr(frames, "localize_one", counted_loc)

    def _tick(self, kind: str) -> None:
        with self._lock:
            if kind == self.stage and self.n[kind] >= self.stop_after:
                raise KeyboardInterrupt
            self.n[kind] += 1


def _cache(out: Path) -> tuple[StepCache, list[tuple[str, int]]]:
    """The run's cache as a re-run reads it, and every key line of its file in order."""
    (path,) = (out / ".cache").glob("frontend-*.jsonl")
    c = StepCache(path)
    c.close()
    return c, [(r["k"], r["f"]) for r in map(json.loads, path.read_text().splitlines())]


def _count(c: StepCache, kind: str) -> int:
    return sum(1 for k, _f in c.data if k == kind)


def _outputs(out: Path) -> dict[str, bytes]:
    """Every output file's bytes; in the two that carry the notes, the resume note and the folder's path
    taken out."""
    got = {}
    for rel in listing(out):
        data = (out / rel).read_bytes()
        if rel in WITH_NOTES:
            text = data.decode().replace(str(out), "RUN")
            data = "\n".join(ln for ln in text.splitlines() if not any(m in ln for m in RUN_NOTES)).encode()
        got[rel] = data
    return got


@pytest.fixture(scope="module")
def reference(longer_seq: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted smooth of longer_seq (its folder named ``run``, as the others: the GeoJSON names it)."""
    out = tmp_path_factory.mktemp("reference") / "run"
    smooth_sequence(longer_seq, out, preset="demo", progress=False)
    return out


def _check_resumed(out: Path, reference: Path, calls: Calls, before: StepCache, n: int) -> None:
    """The re-run's outputs are the reference's, it computed only the steps the cache lacked, and
    its cache holds each of the reference's steps once."""
    assert _outputs(out) == _outputs(reference)
    ref_cache, _ = _cache(reference)
    assert calls.n["motion"] == n - _count(before, "mot")
    assert calls.n["fix"] == n - _count(before, "fix")
    assert calls.n["recheck"] == _count(ref_cache, "recheck") - _count(before, "recheck")
    after, keys = _cache(out)
    assert len(keys) == len(set(keys))  # no step written twice
    assert set(keys) == set(ref_cache.data)
    assert json.loads((out / "run.json").read_text())["complete"] is True


@pytest.mark.parametrize("stage,stop_after", [("motion", 17), ("fix", 20)])
def test_interrupted_smooth_resumes_to_the_same_outputs(longer_seq: Path, reference: Path, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch, stage: str,
                                                       stop_after: int) -> None:
    out = tmp_path / "run"
    with monkeypatch.context() as m:
        Calls(m, stage, stop_after)
        with pytest.raises(KeyboardInterrupt):
            smooth_sequence(longer_seq, out, preset="demo", progress=False)
    assert json.loads((out / "run.json").read_text())["complete"] is False
    before, _ = _cache(out)
    n = len(read_csv(longer_seq / "frames.csv").ints("frame"))
    assert 0 < len(before) < 2 * n
    calls = Calls(monkeypatch)
    again = smooth_sequence(longer_seq, out, preset="demo", progress=False)
    _check_resumed(out, reference, calls, before, n)
    assert again.resumed_steps == len(before)
    assert any(f"resumed {len(before)} front-end steps" in s for s in again.notes)


@pytest.mark.parametrize("kind", ["mot", "fix"])
def test_smooth_killed_half_way_resumes_to_the_same_outputs(longer_seq: Path, reference: Path, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch, kind: str) -> None:
    """SIGKILL half way through pass 1 (``mot``) or the visual pass (``fix``): no handler runs, the
    cache's last line may be torn, an atomic write may be left as a temporary."""
    out = tmp_path / "run"
    n = len(read_csv(longer_seq / "frames.csv").ints("frame"))
    cmd = [sys.executable, "-m", "fusion", "smooth", str(longer_seq), "--out", str(out), "--config", "demo"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    mark = f'"k": "{kind}"'.encode()
    while time.time() < deadline and proc.poll() is None:
        files = list((out / ".cache").glob("*.jsonl")) if (out / ".cache").is_dir() else []
        if files and files[0].read_bytes().count(mark) >= n // 2:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert json.loads((out / "run.json").read_text())["complete"] is False
    before, _ = _cache(out)
    assert _count(before, kind) < n  # killed part way through that pass
    calls = Calls(monkeypatch)
    smooth_sequence(longer_seq, out, preset="demo", progress=False)
    _check_resumed(out, reference, calls, before, n)


def test_another_config_starts_clean_and_never_mixes(longer_seq: Path, reference: Path, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "run"
    shutil.copytree(reference, out)  # a finished run of the demo config
    old_cache = {p.name for p in (out / ".cache").iterdir()}
    other = {"registration": {"min_inliers": 13}}
    with monkeypatch.context() as m:
        Calls(m, "motion", 5)
        with pytest.raises(KeyboardInterrupt):
            smooth_sequence(longer_seq, out, preset="demo", overrides=other, progress=False)
    # interrupted: nothing of the old run is left beside the new run's config, and the manifest says so
    assert set(listing(out)) == {"config.yaml"}
    assert (out / "config.yaml").read_text() == config_to_yaml(resolve_config("demo", other))
    m = json.loads((out / "run.json").read_text())
    assert m["complete"] is False and m["config_sha256"] == config_sha256(resolve_config("demo", other))
    assert not old_cache & {p.name for p in (out / ".cache").iterdir()}
    # back to the demo config: clean again, and exactly the reference's outputs
    again = smooth_sequence(longer_seq, out, preset="demo", progress=False)
    assert any("another config" in s for s in again.notes)
    assert _outputs(out) == _outputs(reference)
    assert set(json.loads((out / "run.json").read_text())["outputs"]) == set(listing(out))


@pytest.fixture(scope="module")
def hostile_seq(longer_seq: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """longer_seq with a frozen stretch (rows 10-15 repeat row 10) and unreadable images (rows 20, 21, 30)."""
    root = tmp_path_factory.mktemp("hostile") / "seq"
    ids = read_csv(longer_seq / "frames.csv").ints("frame")
    faults.frozen_sequence(longer_seq, root, int(ids[10]), 5)
    imgs = read_csv(root / "frames.csv").strings("image")
    (root / imgs[20]).write_bytes(b"")
    (root / imgs[21]).write_bytes(b"\x89PNG not really")
    (root / imgs[30]).write_bytes(b"")
    return root


@pytest.mark.parametrize("overrides", [
    {},  # fused calibrator, ground odometry with vo and bev as fallbacks
    {"calibration": {"method": "ground-flow"}, "odometry": {"camera_primary": "vo"}},
    {"calibration": {"method": "horizon"}, "odometry": {"source": "bev"}},
], ids=["fused-ground", "flow-vo", "horizon-bev"])
def test_pass_one_resumes_exactly_after_repeated_and_unreadable_frames(
        hostile_seq: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, overrides: dict) -> None:
    """Each calibrator and odometry source keeps state from row to row: resumed inside the frozen
    stretch and right after the unreadable images, pass 1 gives the uninterrupted run's attitudes and
    odometry (fixes.csv, odometry.csv) and the same notes."""
    ref = localize_sequence(hostile_seq, tmp_path / "ref" / "run", preset="demo", overrides=overrides,
                            progress=False)
    n = len(ref.statuses)
    for stop_after in (13, 22):
        out = tmp_path / f"stop{stop_after}" / "run"
        with monkeypatch.context() as m:
            Calls(m, "motion", stop_after)
            with pytest.raises(KeyboardInterrupt):
                localize_sequence(hostile_seq, out, preset="demo", overrides=overrides, progress=False)
        with monkeypatch.context() as m:
            calls = Calls(m)
            again = localize_sequence(hostile_seq, out, preset="demo", overrides=overrides, progress=False)
        assert calls.n["motion"] == n - stop_after
        for name in ("fixes.csv", "odometry.csv"):
            assert (out / name).read_bytes() == (tmp_path / "ref" / "run" / name).read_bytes(), (stop_after, name)
        assert [s for s in again.notes if "front-end steps" not in s] == ref.notes  # the unreadable files named
