"""skyfix check: what a sequence folder holds, and where it breaks the format page."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from fusion.check import check_sequence
from fusion.cli import main
from fusion.core.raster import RasterGeoref
from fusion.io.aerial import read_orthophoto
from fusion.io.sequence import load_sequence


@pytest.fixture()
def copy(tiny_seq: Path, tmp_path: Path) -> Path:
    dest = tmp_path / "seq"
    shutil.copytree(tiny_seq, dest)
    return dest


def _write_with_nodata(path: Path, bgr: np.ndarray, geo: RasterGeoref) -> None:
    """A GeoTIFF whose black pixels are nodata, as an orthophoto cut to a tile is delivered."""
    import rasterio
    from rasterio.transform import Affine

    x0, a, b, y0, d, e = geo.transform
    with rasterio.open(path, "w", driver="GTiff", width=geo.width, height=geo.height, count=3, dtype="uint8",
                       crs=geo.crs, transform=Affine(a, b, x0, d, e, y0), nodata=0) as ds:
        ds.write(np.transpose(bgr[:, :, ::-1], (2, 0, 1)))


def test_clean_sequence_facts(tiny_seq: Path) -> None:
    rep = check_sequence(tiny_seq)
    seq = load_sequence(tiny_seq)
    assert rep.ok, rep.problems
    text = rep.text()
    assert f"frames: {len(seq)}," in text
    assert f"gps: {len(seq.gps)} fixes" in text
    assert "orthophoto covers 100 %" in text


def test_missing_image_is_a_problem_naming_it(copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    victim = sorted((copy / "images").iterdir())[3]
    victim.unlink()
    rep = check_sequence(copy)
    assert not rep.ok
    assert str(victim) in rep.problems[0] and "1 of 16 images" in rep.problems[0]
    assert main(["check", str(copy)]) == 1
    assert "does NOT follow" in capsys.readouterr().out


def test_broken_csv_is_the_loaders_error(copy: Path) -> None:
    lines = (copy / "gps.csv").read_text().splitlines()
    lines[4] = lines[4].replace(",", ",x", 1)
    (copy / "gps.csv").write_text("\n".join(lines) + "\n")
    rep = check_sequence(copy)
    assert rep.problems and "gps.csv" in rep.problems[0] and ":5" in rep.problems[0]


def test_orthophoto_coverage_of_the_track(copy: Path) -> None:
    seq = load_sequence(copy)
    assert seq.aerial_path is not None
    ortho = read_orthophoto(seq.aerial_path)
    # mark everything east of the track's median easting as nodata: about half the frames lose their cover
    x_cut = float(np.median(seq.gps.x))
    cols = ortho.georef.px_from_map(np.array([[x_cut, float(np.median(seq.gps.y))]]))[0, 0]
    ortho.image[:, int(cols):] = 0
    _write_with_nodata(seq.aerial_path, ortho.image, ortho.georef)
    rep = check_sequence(copy)
    line = next(f for f in rep.facts if f.startswith("orthophoto covers"))
    share = float(line.split()[2])
    t = seq.frames.t
    east = np.interp(t, seq.gps.t, seq.gps.x) > x_cut + 10
    west = np.interp(t, seq.gps.t, seq.gps.x) < x_cut - 10
    # frames well east are uncovered, well west covered; those within 10 m may go either way
    assert 100 * west.mean() - 1 <= share <= 100 * (1 - east.mean()) + 1
    assert 20 < share < 80 and rep.warnings


def test_a_track_off_the_orthophoto_is_the_runs_own_refusal(copy: Path) -> None:
    lines = (copy / "gps.csv").read_text().splitlines()
    head = lines[0].split(",")
    ilat = head.index("lat")
    rows = [",".join(repr(float(v) + 0.05) if k == ilat else v for k, v in enumerate(r.split(",")))
            for r in lines[1:]]
    (copy / "gps.csv").write_text("\n".join([lines[0], *rows]) + "\n")
    rep = check_sequence(copy)
    assert not rep.ok and "never touches the orthophoto" in rep.problems[0]
