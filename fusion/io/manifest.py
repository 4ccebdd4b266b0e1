"""A run folder's manifest, ``RUN/run.json``: what wrote the folder, from what, and whether it finished.

It is written (atomically, as every output) when a run starts, with ``"complete": false``, and again
last, when the run has written everything, with ``"complete": true`` and every output the run wrote
(size and SHA-256). It names the skyfix version, the command (and the process's command line), the
SHA-256 of the resolved config and the inputs: the sequence folder's files with their sizes and
modification times, and one digest over the images' and scans' names, sizes and times.

- ``complete: false`` marks a half-updated folder: a run in progress, or one interrupted. Its
  ``before`` lists the folder as the run found it, so the files changed since are that run's.
- A re-run with the same config and inputs (the resume) keeps the previous outputs until it replaces
  them, and the front end's cache in ``.cache/``.
- A run with another config or other inputs starts clean: the outputs earlier runs wrote here (the
  manifest's ``outputs``; for an unfinished run also the files changed since it started) and
  ``.cache/`` are removed before anything is written, so old and new outputs never mix. The same
  config and inputs under another command (``localize``, then ``smooth``) removes the previous
  command's outputs but keeps the cache, whose results are the same. Files skyfix did not write stay.
- A folder without run.json (an older skyfix) is taken as the same run when its config.yaml is this
  run's config; otherwise the files skyfix writes by name (:data:`LEGACY_OUTPUTS`) are removed.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shlex
import shutil
import sys
from dataclasses import dataclass, field
from datetime import datetime, timezone
from fnmatch import fnmatch
from pathlib import Path
from typing import Any

from fusion.core.config import Config, config_to_yaml
from fusion.core.errors import SkyfixError
from fusion.io.csvtable import atomic_write_text

MANIFEST = "run.json"
FORMAT = "skyfix-run/1"
CACHE_DIR = ".cache"
#: what a run folder written before run.json existed may hold from skyfix (removed by a run with another config)
LEGACY_OUTPUTS = ("config.yaml", "fixes.csv", "odometry.csv", "latency.csv", "trajectory.csv", "trajectory.tum",
                  "trajectory.geojson", "metrics.json", "report.md", "trajectories.png", "errors.png",
                  "fix_status.png", "sigma_*.png", "debug/*.png")


def make_folder(out: Path) -> None:
    """Create the run folder ``out`` (refused, naming it, where that is not possible)."""
    if out.exists() and not out.is_dir():
        raise SkyfixError(f"{out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SkyfixError(f"{out}: cannot create the run folder ({e.strerror}); choose a path on a writable "
                          "disk that you may write to") from None


def config_sha256(cfg: Config) -> str:
    return hashlib.sha256(json.dumps(cfg.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()


def _stat(p: Path) -> dict[str, int]:
    st = p.stat()
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns}


def input_fingerprint(seq: Any, cfg: Config) -> dict[str, Any]:
    """The run's inputs: the sequence folder's files (size, mtime), a digest over its images' and
    scans' names, sizes and mtimes (one stat each, no reading), and an external pose file if any."""
    root = Path(seq.root)
    files = {p.name: _stat(p) for p in sorted(root.iterdir()) if p.is_file()}
    h = hashlib.sha256()
    count = total = 0
    for i in range(len(seq)):
        for p in (seq.image_path(i), seq.lidar_path(i) if seq.frames.lidar is not None else None):
            if p is None:
                continue
            try:
                s = _stat(p)
            except OSError:
                h.update(f"{p.relative_to(root)}\0missing\n".encode())
                continue
            count, total = count + 1, total + s["size"]
            h.update(f"{p.relative_to(root)}\0{s['size']}\0{s['mtime_ns']}\n".encode())
    out: dict[str, Any] = {"sequence": str(root.resolve()), "files": files,
                           "frame_files": {"count": count, "bytes": total, "sha256": h.hexdigest()}}
    ext = cfg.odometry.external_path
    if ext is not None and Path(ext).is_file():
        out["external"] = {"path": str(Path(ext).resolve()), **_stat(Path(ext))}
    return out


def _same_inputs(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """The same files by size and time; where the sequence folder lies is not compared (it may move)."""
    return all(a.get(k) == b.get(k) for k in ("files", "frame_files", "external"))


def listing(out: Path) -> dict[str, list[int]]:
    """Every file under ``out`` (relative path: size, mtime, inode), without run.json, .cache/ and
    the temporaries of atomic writes. An atomic write gives a file a new inode, so the entries that
    differ between two listings are the files written in between."""
    found: dict[str, list[int]] = {}
    for dirpath, dirnames, filenames in os.walk(out):
        d = Path(dirpath)
        if d == out:
            dirnames[:] = [n for n in dirnames if n != CACHE_DIR]
        dirnames.sort()
        for name in sorted(filenames):
            rel = (d / name).relative_to(out).as_posix()
            if rel == MANIFEST or _is_temp(name):
                continue
            try:
                st = (d / name).stat(follow_symlinks=False)
            except OSError:
                continue
            found[rel] = [st.st_size, st.st_mtime_ns, st.st_ino]
    return found


def _is_temp(name: str) -> bool:
    """A temporary of fusion.io.csvtable.atomic_write_bytes: mkstemp's ``.NAME.XXXXXXXX.tmp``, nothing else."""
    return re.fullmatch(r"\..+\.[A-Za-z0-9_]{8}\.tmp", name) is not None


def read_manifest(out: Path) -> dict[str, Any] | None:
    """The folder's run.json, or None where there is none or it cannot be read as one."""
    try:
        rec = json.loads((out / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("format") == FORMAT else None


def _inside(out: Path, rel: Any) -> Path | None:
    """``out / rel`` if ``rel`` names a regular file inside ``out`` (no absolute path, no '..', no
    symlink): a manifest is input too, and a hostile one must not delete anything elsewhere."""
    if not isinstance(rel, str) or not rel or Path(rel).is_absolute() or ".." in Path(rel).parts:
        return None
    p = out / rel
    try:
        if p.is_symlink() or not p.is_file() or not p.resolve().is_relative_to(out.resolve()):
            return None
    except OSError:
        return None
    return p


def _remove(out: Path, rels: set[str]) -> int:
    """Remove the listed files (those that are safe, :func:`_inside`) and the folders they leave empty."""
    n = 0
    for rel in sorted(rels):
        p = _inside(out, rel)
        if p is None:
            continue
        p.unlink()
        n += 1
        d = p.parent
        while d != out and d.is_relative_to(out) and not any(d.iterdir()):
            d.rmdir()
            d = d.parent
    return n


def _owned(out: Path, old: dict[str, Any]) -> set[str]:
    """The files earlier runs wrote in ``out``, by their manifest."""
    owned = {r for r in (old.get("outputs") or {}) if isinstance(r, str)}
    owned |= {r for r in (old.get("owned") or []) if isinstance(r, str)}
    before = old.get("before")
    if not old.get("complete") and isinstance(before, dict):  # interrupted: what it wrote before it stopped
        owned |= {r for r, v in listing(out).items() if before.get(r) != v and _skyfix_name(r)}
    return owned


def _skyfix_name(rel: str) -> bool:
    """Is ``rel`` named as a file a run writes (a user's notes.txt added after an interrupt is not)?"""
    return any(fnmatch(rel, pat) for pat in LEGACY_OUTPUTS)


def check_not_foreign(out: Path) -> None:
    """Refuse a folder without run.json that holds files named as a run's outputs but is not a skyfix run
    folder (its config.yaml is not a skyfix config, or its fixes.csv not skyfix's): a run would replace them."""
    if read_manifest(out) is not None:
        return
    clash = _legacy_outputs(out)
    if not clash:
        return
    from fusion.core.config import load_config
    from fusion.core.errors import ConfigError

    ours = (out / "config.yaml").is_file()
    if ours:
        try:
            load_config(out / "config.yaml")
        except (ConfigError, OSError):
            ours = False
    fixes = out / "fixes.csv"
    if ours and fixes.is_file():
        with fixes.open(errors="replace") as f:
            ours = f.readline().startswith("frame,t,status")
    if not ours:
        raise SkyfixError(f"{out}: holds {', '.join(sorted(clash)[:3])} and no run.json, and is not a skyfix "
                          "run folder: a run would replace those files; choose an empty or new folder")


def _legacy_outputs(out: Path) -> set[str]:
    return {rel for rel in listing(out) if _skyfix_name(rel)}


def _sha256(p: Path) -> str:
    h = hashlib.sha256()
    with p.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


@dataclass
class RunFolder:
    """A run in progress in ``out`` (:func:`start_run`); :meth:`finish` completes its manifest.
    ``notes``: what starting it did to the folder, for the run's summary."""

    out: Path
    record: dict[str, Any]
    notes: list[str] = field(default_factory=list)

    def finish(self, **extra: Any) -> dict[str, Any]:
        """Write the complete manifest, last: the outputs this run wrote with sizes and hashes. Files
        earlier runs of the same config left and this one did not write again are removed."""
        before = self.record["before"]
        now = listing(self.out)
        written = [r for r, v in now.items() if before.get(r) != v]
        _remove(self.out, set(self.record["owned"]) - set(written))
        outputs = {r: {"size": now[r][0], "sha256": _sha256(self.out / r)} for r in written
                   if (self.out / r).is_file()}
        rec = {k: v for k, v in self.record.items() if k not in ("before", "owned")}
        rec.update(complete=True, finished=_now(), outputs=outputs, **extra)
        atomic_write_text(self.out / MANIFEST, json.dumps(rec, indent=1, sort_keys=False) + "\n")
        self.record = rec
        return rec


def _clean(out: Path, old: dict[str, Any] | None, cfg: Config, inputs: dict[str, Any],
           command: str) -> tuple[set[str], list[str]]:
    """Apply the module's rules to what ``out`` holds: returns the files that stay as this run's
    (same config, inputs and command) and the notes saying what was removed."""
    cfg_sha = config_sha256(cfg)
    if old is None:
        cfg_file = out / "config.yaml"
        if not cfg_file.is_file() or cfg_file.read_text(errors="replace") == config_to_yaml(cfg):
            return set(), []
        n = _remove(out, _legacy_outputs(out))
        _remove_cache(out)
        return set(), [f"{out} held the outputs of a run with another config (no run.json); its {n} output "
                       "file(s) and cache were removed"]
    owned = _owned(out, old)
    if old.get("config_sha256") != cfg_sha or not _same_inputs(old.get("inputs") or {}, inputs):
        what = "another config" if old.get("config_sha256") != cfg_sha else "other inputs"
        n = _remove(out, owned)
        _remove_cache(out)
        return set(), [f"{out} held a run with {what}: its {n} output file(s) and cache were removed "
                       "(started clean)"]
    if old.get("command") != command:
        n = _remove(out, owned)
        return set(), [f"{out} held a `{old.get('command')}` run of the same config: its {n} output file(s) "
                       "were removed (the front-end cache stays)"]
    return owned, []


def _remove_cache(out: Path) -> None:
    p = out / CACHE_DIR
    if p.is_symlink():
        p.unlink()
    elif p.is_dir():
        shutil.rmtree(p)


def start_run(out: Path, cfg: Config, seq: Any, *, command: str) -> RunFolder:
    """Begin a run of ``command`` (``smooth``, ``localize``, ``filter``) in ``out``: the folder made,
    cleaned as the module says, the manifest written with ``complete: false``, then config.yaml."""
    out = Path(out)
    make_folder(out)
    check_not_foreign(out)
    inputs = input_fingerprint(seq, cfg)
    keep, notes = _clean(out, read_manifest(out), cfg, inputs, command)
    for rel in listing_temporaries(out):  # torn atomic writes of a killed run
        rel.unlink(missing_ok=True)
    from fusion import __version__

    record = {"format": FORMAT, "skyfix": __version__, "command": command, "argv": shlex.join(sys.argv),
              "config_sha256": config_sha256(cfg), "inputs": inputs, "complete": False, "started": _now(),
              "owned": sorted(keep), "before": listing(out)}
    atomic_write_text(out / MANIFEST, json.dumps(record, indent=1) + "\n")
    atomic_write_text(out / "config.yaml", config_to_yaml(cfg))
    return RunFolder(out, record, notes)


def listing_temporaries(out: Path) -> list[Path]:
    """The temporaries atomic writes left under ``out`` (a kill between write and rename)."""
    return [Path(d) / n for d, _dirs, names in os.walk(out) for n in names if _is_temp(n)
            and not (Path(d) / n).is_symlink()]
