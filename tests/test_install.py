"""A regular install (a wheel, not the source tree) works: presets are package data, the CLI runs anywhere."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_lists_every_package_of_the_source_tree() -> None:
    """pyproject lists the packages by hand (the presets map configs/ to fusion.presets): a new subpackage
    missing from the list would be left out of the wheel."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for top in ("fusion", "frontend", "backend")
             for p in (ROOT / top).rglob("__init__.py")}
    assert found | {"fusion.presets"} == listed


def _source_copy(dest: Path) -> Path:
    """The tracked files only, so the build sees what a clone or an sdist has."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for rel in filter(None, files.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            (dest / rel).write_bytes(src.read_bytes())
    return dest


@pytest.mark.slow
def test_wheel_installs_and_runs_from_another_folder(tmp_path: Path) -> None:
    if not (ROOT / ".git").exists():
        pytest.skip("needs a git checkout to list the tracked files")
    src = _source_copy(tmp_path / "src")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run(pip + ["wheel", "--no-build-isolation", "--no-deps", "-w", str(tmp_path / "dist"), str(src)],
                   check=True, capture_output=True)
    wheel = next((tmp_path / "dist").glob("skyfix-*.whl"))
    # a fresh environment; the dependencies come from this one's site-packages through a .pth (no download)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    Path(site, "deps-from-test-env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run(pip + ["--python", str(py), "install", "--no-deps", "--no-index", str(wheel)], check=True,
                   capture_output=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    where = subprocess.run([py, "-c", "import fusion; print(fusion.__file__)"], cwd=elsewhere, env=env,
                           capture_output=True, text=True, check=True).stdout
    assert where.startswith(site), f"fusion imported from {where!r}, not from the installed wheel"
    skyfix = str(venv / "bin" / "skyfix")
    shown = subprocess.run([skyfix, "config", "show", "demo"], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert shown.returncode == 0, shown.stderr
    assert "preset: demo" in shown.stdout
    demo = subprocess.run([skyfix, "demo", "--frames", "12", "--out", "d"], cwd=elsewhere, env=env,
                          capture_output=True, text=True)
    assert demo.returncode == 0, demo.stderr[-2000:]
    assert (elsewhere / "d" / "smooth" / "trajectory.csv").is_file()
    # the benchmarks live in the source tree only: the installed command says so in one line
    bench = subprocess.run([skyfix, "bench", "--quick"], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert bench.returncode == 1 and "source checkout" in bench.stderr and "Traceback" not in bench.stderr
