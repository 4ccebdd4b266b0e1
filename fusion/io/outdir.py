"""Folders skyfix writes whole (a sequence from ``simulate``, ``import``, ``import-kitti``): never at
the cost of something skyfix did not write.

A folder is built in a staging sibling ``.NAME.partial-PID`` and renamed into place when complete.
Every such folder carries :data:`MARKER` (what wrote it, when). An existing output path is replaced
only when it is an empty folder, or, with ``force``, a folder carrying the marker; a file, a symbolic
link, the current folder or a folder of someone else's files is refused with the reason. Staging
folders of a killed run (their PID no longer alive) are cleared by the next run at the same path.

The marker is text: a header (``skyfix-output: 1``, ``written_by``, ``version``, ``time``), then, once
the folder is complete, ``files:`` and one ``SIZE PATH`` line per file skyfix wrote. ``force`` replaces
a marked folder only while it holds exactly those files: a file added or changed since is the user's,
and the folder is refused naming it.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

from fusion.core.errors import InputError
from fusion.io.csvtable import atomic_write_text

MARKER = ".skyfix-output"
_MARKER_HEAD = "skyfix-output: 1"


def marker_text(command: str, files: list[tuple[str, int]] | None = None) -> str:
    from fusion import __version__

    stamp = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    text = f"{_MARKER_HEAD}\nwritten_by: skyfix {command}\nversion: {__version__}\ntime: {stamp}\n"
    if files is not None:
        text += "files:\n" + "".join(f"{size} {rel}\n" for rel, size in files)
    return text


def has_marker(folder: Path) -> bool:
    """True when ``folder`` holds skyfix's marker (a regular file that starts as skyfix writes it)."""
    m = Path(folder) / MARKER
    try:
        if m.is_symlink() or not m.is_file():
            return False
        with m.open("rb") as f:
            return f.read(len(_MARKER_HEAD)) == _MARKER_HEAD.encode()
    except OSError:
        return False


def folder_files(folder: Path) -> list[tuple[str, int]]:
    """Every file below ``folder`` (symbolic links not followed, but listed) as (relative path, size)."""
    out = []
    for dirpath, dirs, names in os.walk(folder):
        for n in names + [d for d in dirs if (Path(dirpath) / d).is_symlink()]:
            p = Path(dirpath) / n
            out.append((p.relative_to(folder).as_posix(), p.lstat().st_size))
    return sorted(f for f in out if f[0] != MARKER)


def foreign_files(folder: Path) -> list[str]:
    """The files of a marked ``folder`` that skyfix did not write, or that changed size since (all of
    them when the marker has no file list)."""
    lines = (Path(folder) / MARKER).read_text(errors="replace").splitlines()
    listed: dict[str, int] = {}
    if "files:" in lines:
        for line in lines[lines.index("files:") + 1:]:
            size, _, rel = line.partition(" ")
            if size.isdigit() and rel:
                listed[rel] = int(size)
    return [rel for rel, size in folder_files(folder) if listed.get(rel) != size]


#: what the simulator writes into a sequence folder (images/ and lidar/ hold only frames)
SIMULATED_FILES = {"aerial.tif", "frames.csv", "gps.csv", "gps_truth.csv", "reference.csv", "sequence.yaml",
                   "truth.csv"}


def adopt_simulated(folder: Path) -> bool:
    """Give a simulated sequence written before the marker existed (an older ``skyfix demo``'s) its
    marker, so it can be replaced like any skyfix output; only a folder that holds nothing but what the
    simulator writes and names itself ``sim-...``. Returns whether the folder now carries a marker."""
    folder = Path(folder)
    if has_marker(folder):
        return True
    if not folder.is_dir() or not (folder / "sequence.yaml").is_file():
        return False
    try:
        head = (folder / "sequence.yaml").read_text(errors="replace").splitlines()[:3]
    except OSError:
        return False
    if not any(line.startswith("name: sim-") for line in head):
        return False
    files = folder_files(folder)
    if not all(rel in SIMULATED_FILES or rel.split("/")[0] in ("images", "lidar") for rel, _ in files):
        return False
    atomic_write_text(folder / MARKER, marker_text("simulate (adopted)", files))
    return True


def check_output_folder(root: Path | str, *, force: bool = False) -> Path:
    """The absolute output path, after making sure that replacing it loses nothing of the user's;
    InputError naming the path and the reason otherwise. A killed run's staging folders beside it are
    cleared first (:func:`clear_stale_staging`), so that the check sees what the next run will."""
    root = Path(os.path.abspath(root))
    if not root.name:
        raise InputError(root, "is the file system's root; give a new folder's name, e.g. /tmp/seq")
    clear_stale_staging(root)
    real, cwd = root.resolve(), Path.cwd().resolve()
    if real == cwd or real in cwd.parents:
        raise InputError(root, "is the current folder (or holds it); skyfix writes its output folder whole and "
                         "will not replace the folder you are in: give a new folder's name, e.g. ./seq")
    if root.is_symlink():
        raise InputError(root, f"is a symbolic link (to {os.readlink(root)}); skyfix replaces its output folder "
                         "whole and would replace the link: give the folder itself, or a new name")
    parent = next(p for p in root.parents if p.exists() or p == Path(p.anchor))
    if not parent.is_dir():
        raise InputError(parent, f"is a file, not a folder: {root} cannot be created inside it")
    if not root.exists():
        return root
    if not root.is_dir():
        raise InputError(root, "exists and is not a folder; skyfix will not replace it (not even with --force): "
                         "remove it yourself or choose another output path")
    if not any(root.iterdir()):
        return root
    if not has_marker(root):
        refusal = "even with --force" if force else "--force replaces only a previous skyfix output"
        raise InputError(root, f"exists, is not empty and was not written by skyfix (no {MARKER} in it): not "
                         f"replaced ({refusal}); remove it yourself or choose another folder")
    if not force:
        raise InputError(root, "exists (a previous skyfix output); pass --force to replace it, or choose "
                         "another folder")
    foreign = foreign_files(root)
    if foreign:
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        raise InputError(root, f"holds files skyfix did not write or that changed since ({', '.join(foreign[:3])}"
                         f"{more}): not replaced, even with --force; move them out or choose another folder")
    return root


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    except (OverflowError, ValueError):
        return False
    return True


def clear_stale_staging(root: Path) -> None:
    """Remove the staging siblings of ``root`` that a killed run left (``.NAME.partial-PID`` with a dead
    PID and skyfix's marker); a previous output a killed run had moved aside (``.NAME.old-PID``) goes
    back into place when ``root`` is missing, else it is removed as the run meant to."""
    prefix = f".{root.name}."
    try:
        siblings = [p for p in root.parent.iterdir() if p.name.startswith(prefix)]
    except OSError:
        return
    for p in siblings:
        kind, _, pid = p.name[len(prefix):].partition("-")
        if kind not in ("partial", "old") or not pid.isdigit() or _alive(int(pid)):
            continue
        if p.is_symlink() or not p.is_dir() or not has_marker(p):
            continue
        if kind == "old" and not os.path.lexists(root):
            p.rename(root)
        else:
            shutil.rmtree(p, ignore_errors=True)


def _cannot_create(path: Path, e: OSError) -> InputError:
    return InputError(path, f"cannot create the output folder ({e.strerror}); choose a path on a writable disk "
                      "that you may write to")


@contextlib.contextmanager
def staged_folder(root: Path | str, *, force: bool = False, command: str = "write") -> Iterator[Path]:
    """Yield a staging folder (with the marker, naming ``command``); on success it replaces ``root``
    whole, on failure it is removed and ``root`` is untouched. ``root`` is checked with
    :func:`check_output_folder` before any work and again before it is replaced."""
    root = check_output_folder(root, force=force)
    try:
        root.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _cannot_create(root.parent, e) from None
    tmp = root.with_name(f".{root.name}.partial-{os.getpid()}")
    if tmp.exists() and has_marker(tmp):  # this PID's earlier, killed namesake
        shutil.rmtree(tmp)
    try:
        tmp.mkdir()
    except OSError as e:
        raise _cannot_create(root, e) from None
    try:
        atomic_write_text(tmp / MARKER, marker_text(command))
        yield tmp
        atomic_write_text(tmp / MARKER, marker_text(command, folder_files(tmp)))
        check_output_folder(root, force=force)  # it may have appeared since
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if root.exists():
        old = root.with_name(f".{root.name}.old-{os.getpid()}")
        root.rename(old)
        tmp.rename(root)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(root)
