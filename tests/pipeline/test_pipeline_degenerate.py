"""Bad or degenerate sequences through the whole pipeline: a sensible run carries on and says why
per frame; a run that cannot be made is refused with one clear error."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from fusion.core.errors import InputError
from fusion.io.csvtable import read_csv
from fusion.pipeline import smooth_sequence

pytestmark = pytest.mark.slow


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_unreadable_frames_are_localised_without_a_fix(tiny_seq: Path, tmp_path: Path) -> None:
    seq = _copy(tiny_seq, tmp_path / "seq")
    imgs = read_csv(seq / "frames.csv").strings("image")
    (seq / imgs[3]).write_bytes(b"")  # zero bytes
    (seq / imgs[7]).write_bytes(b"\x89PNG not really")  # corrupt
    (seq / imgs[10]).unlink()
    (seq / imgs[10]).mkdir()  # a folder where the image should be
    s = smooth_sequence(seq, tmp_path / "run", preset="demo", progress=False)
    st = {f.frame: f.status for f in s.statuses}
    fr = read_csv(seq / "frames.csv").ints("frame")
    assert st[int(fr[3])] == "bad-image" and st[int(fr[7])] == "bad-image" and st[int(fr[10])] == "bad-image"
    assert len(s.estimates) == len(fr)  # still every frame
    assert any("unreadable image" in n for n in s.diagnostics())
    assert any("zero bytes" in n for n in s.notes)


def test_gps_far_outside_the_orthophoto(tiny_seq: Path, tmp_path: Path) -> None:
    seq = _copy(tiny_seq, tmp_path / "seq")
    text = (seq / "gps.csv").read_text().splitlines()
    head = text[0].split(",")
    ilat = head.index("lat")
    rows = []
    for line in text[1:]:
        c = line.split(",")
        c[ilat] = repr(float(c[ilat]) + 0.05)  # ~5.5 km north
        rows.append(",".join(c))
    (seq / "gps.csv").write_text("\n".join([text[0], *rows]) + "\n")
    # refused before any work, with the distance and what to check; nothing written
    with pytest.raises(InputError, match=r"gps.csv: the GPS track never touches the orthophoto aerial.tif "
                                         r"\(its nearest frame is [45]\.\d km from it\): check"):
        smooth_sequence(seq, tmp_path / "run", preset="demo", progress=False)
    assert not (tmp_path / "run").exists()


def test_gps_with_latitude_and_longitude_swapped(tiny_seq: Path, tmp_path: Path) -> None:
    seq = _copy(tiny_seq, tmp_path / "seq")
    text = (seq / "gps.csv").read_text().splitlines()
    head = text[0].split(",")
    ilat, ilon = head.index("lat"), head.index("lon")
    head[ilat], head[ilon] = "lon", "lat"  # the columns' names swapped, as a careless export does
    (seq / "gps.csv").write_text("\n".join([",".join(head), *text[1:]]) + "\n")
    seq_crs = (seq / "sequence.yaml").read_text()
    assert "crs:" in seq_crs  # the orthophoto is not reprojected to another continent's UTM zone first
    with pytest.raises(InputError, match="latitude and longitude look swapped"):
        smooth_sequence(seq, tmp_path / "run", preset="demo", progress=False)


def test_a_track_partly_on_the_orthophoto_is_a_note(tiny_seq: Path, tmp_path: Path) -> None:
    from fusion.io.sequence import load_sequence
    from fusion.plausible import check_track_on_orthophoto

    seq = _copy(tiny_seq, tmp_path / "seq")
    s = load_sequence(seq)
    half = len(s.frames.t) // 2
    s.gps.lat_deg = np.where(s.gps.t > s.frames.t[half], s.gps.lat_deg + 0.05, s.gps.lat_deg)
    notes = check_track_on_orthophoto(s)
    assert len(notes) == 1 and "% of the frames' GPS positions lie on the orthophoto" in notes[0]


def test_one_frame_sequence(tiny_seq: Path, tmp_path: Path) -> None:
    seq = _copy(tiny_seq, tmp_path / "seq")
    lines = (seq / "frames.csv").read_text().splitlines()
    (seq / "frames.csv").write_text("\n".join(lines[:2]) + "\n")
    s = smooth_sequence(seq, tmp_path / "run", preset="demo", progress=False)
    assert len(s.estimates) == 1
    assert np.isfinite(s.estimates[0].x)
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m  # evaluated even with one frame


def test_sequence_without_gps_is_refused(tiny_seq: Path, tmp_path: Path) -> None:
    seq = _copy(tiny_seq, tmp_path / "seq")
    (seq / "gps.csv").write_text("t,lat,lon\n")
    with pytest.raises(InputError, match=r"gps\.csv.*no data rows"):
        smooth_sequence(seq, tmp_path / "run", preset="demo", progress=False)
