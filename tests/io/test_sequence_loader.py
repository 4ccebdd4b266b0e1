"""The v1 sequence contract: what others write to sequence-format.md loads unchanged; what breaks
it is refused with an error naming the file, the line/column and what was expected."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from fusion.core.errors import InputError
from fusion.io.sequence import load_sequence

YAML = textwrap.dedent("""\
    format: skyfix-sequence/1
    name: hand-written
    camera:
      width: 64
      height: 48
      hfov_deg: 90.0
      height_m: 1.65
      pitch_deg: null
      roll_deg: null
    """)


def make_seq(root: Path, *, yaml_text: str = YAML, frames: str | None = None, gps: str | None = None,
             ref: str | None = None, aerial: bool = True) -> Path:
    """A sequence written by hand, the way someone outside skyfix would write one."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "sequence.yaml").write_text(yaml_text)
    (root / "frames.csv").write_text(frames if frames is not None else
                                     "frame,t,image,extra_col\n0,1700000000.0,images/a.png,x\n"
                                     "2,1700000000.625,images/b.jpg,y\n")
    (root / "gps.csv").write_text(gps if gps is not None else
                                  "t,lat,lon,sigma_h,speed\n1699999999.5,48.15,11.45,4.0,3\n"
                                  "1700000000.5,48.15001,11.45002,,3\n")
    if ref is not None:
        (root / "reference.csv").write_text(ref)
    (root / "images").mkdir(exist_ok=True)
    img = np.full((48, 64, 3), 120, np.uint8)
    cv2.imwrite(str(root / "images" / "a.png"), img)
    cv2.imwrite(str(root / "images" / "b.jpg"), img)
    if aerial:
        cv2.imwrite(str(root / "aerial.png"), np.zeros((20, 30, 3), np.uint8))
        (root / "aerial.json").write_text(json.dumps({"crs": "EPSG:32632",
                                                      "transform": [682000.0, 0.05, 0, 5336000.0, 0, -0.05]}))
    return root


def test_hand_written_sequence_loads(tmp_path: Path) -> None:
    seq = load_sequence(make_seq(tmp_path / "s", ref="t,lat,lon\n1700000000.0,48.15,11.45\n"))
    assert list(seq.frames.frame) == [0, 2]  # gaps allowed
    assert seq.frames.t.dtype == np.float64 and seq.frames.t[1] - seq.frames.t[0] == pytest.approx(0.625)
    assert seq.working.name == "EPSG:32632"  # UTM zone of the first fix
    intr = seq.camera.intrinsics
    assert (intr.cx, intr.cy) == (31.5, 23.5) and intr.fx == pytest.approx(32.0)
    assert seq.gps.sigma_h_m is not None and np.isnan(seq.gps.sigma_h_m[1])
    assert float(seq.gps.x[0]) == pytest.approx(682222.530, abs=1e-3)
    assert seq.read_image(1).shape == (48, 64, 3)
    assert seq.reference is not None and seq.reference.x[0] == pytest.approx(682222.530, abs=1e-3)
    o = seq.read_aerial()
    assert o.georef.gsd_m == pytest.approx(0.05)
    fixes = seq.gps.fixes()
    assert fixes[0].sigma_m == 4.0 and fixes[1].sigma_m == 3.0  # reported where given, default elsewhere


def test_default_image_names(tmp_path: Path) -> None:
    root = make_seq(tmp_path / "s", frames="frame,t\n7,10.0\n8,10.5\n", gps="t,lat,lon\n10,48.15,11.45\n")
    seq = load_sequence(root)
    assert seq.frames.image == ["images/000007.png", "images/000008.png"]


@pytest.mark.parametrize("frames,line,field,what", [
    ("frame,t\n0,1.0\n1,abc\n", 3, "t", "expected a number"),
    ("frame,t\n0,1.0\n1,nan\n", 3, "t", "finite"),
    ("frame,t\n0,1.0\n1,inf\n", 3, "t", "finite"),
    ("frame,t\n0,2.0\n1,1.0\n", 3, "t", "out of order"),
    ("frame,t\n0,1.0\n1,1.0\n", 3, "t", "duplicated"),
    ("frame,t\n0,1700000000000.0\n1,1700000000500.0\n", 2, "t", "milliseconds"),
    ("frame,t\n3,1.0\n3,2.0\n", 3, "frame", "unique increasing"),
    ("frame,time\n0,1.0\n", 1, None, "missing column(s) 't'"),
    ("", None, None, "empty file"),
    ("frame,t\n", None, None, "no data rows"),
])
def test_bad_frames_csv(tmp_path: Path, frames: str, line: int | None, field: str | None, what: str) -> None:
    root = make_seq(tmp_path / "s", frames=frames, gps="t,lat,lon\n1.0,48.15,11.45\n")
    with pytest.raises(InputError) as ei:
        load_sequence(root)
    msg = str(ei.value)
    assert "frames.csv" in msg and what in msg
    if line is not None:
        assert f"frames.csv:{line}" in msg
    if field is not None:
        assert f"'{field}'" in msg


@pytest.mark.parametrize("yaml_text,what", [
    (YAML.replace("height_m", "heigth_m"), "'camera.heigth_m': unknown key"),
    (YAML.replace("skyfix-sequence/1", "skyfix-sequence/9"), "unsupported format"),
    (YAML.replace("hfov_deg: 90.0", "hfov_deg: wide"), "camera.hfov_deg"),
    (YAML.replace("  hfov_deg: 90.0\n", ""), "either fx, fy, cx, cy or hfov_deg"),
    (YAML + "crs: EPSG:4326\n", "projected"),
    ("format: [unclosed\n", "not valid YAML"),
])
def test_bad_sequence_yaml(tmp_path: Path, yaml_text: str, what: str) -> None:
    root = make_seq(tmp_path / "s", yaml_text=yaml_text)
    with pytest.raises(InputError) as ei:
        load_sequence(root)
    assert "sequence.yaml" in str(ei.value) and what in str(ei.value)


@pytest.mark.parametrize("gps,what", [
    ("t,lat,lon\n1700000000.0,148.15,11.45\n", "latitude"),
    ("t,lon,lat\n1700000000.0,48.15,11.45\n1700000000.5,48.15,11.45\n", None),  # by name, not position
    ("t,lat,lon,sigma_h\n1700000000.0,48.15,11.45,-1\n", "positive accuracy"),
    ("t,lat,lon\n1.0,48.15,11.45\n2.0,48.15,11.45\n", "do not overlap"),
])
def test_gps_csv_checks(tmp_path: Path, gps: str, what: str | None) -> None:
    root = make_seq(tmp_path / "s", gps=gps)
    if what is None:
        seq = load_sequence(root)
        assert float(seq.gps.lat_deg[0]) == 11.45 and float(seq.gps.lon_deg[0]) == 48.15
        return
    with pytest.raises(InputError) as ei:
        load_sequence(root)
    assert "gps.csv" in str(ei.value) and what in str(ei.value)


def test_missing_gps_is_refused_or_allowed(tmp_path: Path) -> None:
    root = make_seq(tmp_path / "s")
    (root / "gps.csv").unlink()
    with pytest.raises(InputError, match="gps.csv"):
        load_sequence(root)
    yaml_crs = YAML + "crs: EPSG:32632\n"
    (root / "sequence.yaml").write_text(yaml_crs)
    assert len(load_sequence(root, require_gps=False).gps) == 0


def test_unreadable_and_wrong_size_images(tmp_path: Path) -> None:
    root = make_seq(tmp_path / "s")
    (root / "images" / "a.png").write_bytes(b"")
    cv2.imwrite(str(root / "images" / "b.jpg"), np.zeros((10, 10, 3), np.uint8))
    seq = load_sequence(root)
    with pytest.raises(InputError, match=r"a\.png.*zero bytes"):
        seq.read_image(0)
    with pytest.raises(InputError, match=r"b\.jpg.*10x10; sequence.yaml says 64x48"):
        seq.read_image(1)


@pytest.mark.parametrize("meta,what", [
    ({"crs": "EPSG:32632", "transform": [0, 0.05, 0.01, 0, 0, -0.05]}, "rotated"),
    ({"crs": "EPSG:32632", "transform": [0, 0.05, 0, 0, 0, 0.05]}, "not north-up"),
    ({"crs": "EPSG:4326", "transform": [0, 0.05, 0, 0, 0, -0.05]}, "not projected"),
    ({"transform": [0, 0.05, 0, 0, 0, -0.05]}, "'crs'"),
])
def test_bad_aerial_georeference(tmp_path: Path, meta: dict, what: str) -> None:
    root = make_seq(tmp_path / "s")
    (root / "aerial.json").write_text(json.dumps(meta))
    with pytest.raises(InputError) as ei:
        load_sequence(root).read_aerial()
    assert "aerial.json" in str(ei.value) and what in str(ei.value)


def test_geotiff_without_crs_is_refused(tmp_path: Path) -> None:
    import rasterio
    from rasterio.transform import Affine

    root = make_seq(tmp_path / "s", aerial=False)
    with rasterio.open(root / "aerial.tif", "w", driver="GTiff", width=8, height=8, count=3, dtype="uint8",
                       transform=Affine(0.05, 0, 0, 0, -0.05, 0)) as ds:
        ds.write(np.zeros((3, 8, 8), np.uint8))
    with pytest.raises(InputError, match=r"aerial\.tif.*no CRS"):
        load_sequence(root).read_aerial()


@pytest.mark.parametrize("count", [3, 4])
def test_geotiff_bands_become_bgr_exactly(tmp_path: Path, count: int) -> None:
    """GDAL's R, G, B bands (and an alpha band as the validity mask) read back as BGR, to the value."""
    import rasterio
    from rasterio.enums import ColorInterp
    from rasterio.transform import Affine

    from fusion.io.aerial import read_orthophoto

    rng = np.random.default_rng(7)
    bands = rng.integers(0, 256, (count, 9, 13), dtype=np.uint8)
    if count == 4:
        bands[3] = np.where(rng.random((9, 13)) < 0.3, 0, 255)
    path = tmp_path / "ortho.tif"
    with rasterio.open(path, "w", driver="GTiff", width=13, height=9, count=count, dtype="uint8", crs="EPSG:32632",
                       transform=Affine(0.05, 0, 500000.0, 0, -0.05, 5300000.0)) as ds:
        ds.write(bands)
        if count == 4:
            ds.colorinterp = [ColorInterp.red, ColorInterp.green, ColorInterp.blue, ColorInterp.alpha]
    o = read_orthophoto(path)
    assert o.image.shape == (9, 13, 3) and o.image.flags["C_CONTIGUOUS"]
    for c, band in enumerate((2, 1, 0)):
        assert np.array_equal(o.image[..., c], bands[band])
    assert np.array_equal(o.valid, bands[3] > 0 if count == 4 else np.ones((9, 13), bool))


def test_lidar_wrong_length(tmp_path: Path) -> None:
    root = make_seq(tmp_path / "s", frames="frame,t,lidar\n0,1700000000.0,lidar/0.bin\n")
    (root / "lidar").mkdir()
    (root / "lidar" / "0.bin").write_bytes(b"\0" * 20)
    seq = load_sequence(root)
    assert seq.meta.lidar is not None
    with pytest.raises(InputError, match=r"0\.bin.*not a multiple of 16"):
        seq.read_lidar(0)
