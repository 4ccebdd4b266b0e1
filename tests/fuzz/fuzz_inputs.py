"""Generators of hostile input files for the fuzz harness, and the one property every CLI run must have.

The generators start from a valid file and mutate it, so that a good share of the cases load and reach
the later checks (clock overlap, UTM zone, the back end) instead of all stopping at the first cell.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import strategies as st

from fusion.cli import main

T0 = 1_700_000_000.0
LAT0, LON0 = 48.15, 11.45
WIDTH, HEIGHT = 64, 48
#: a case that takes longer than this is a hang (the loaders answer in milliseconds)
CASE_LIMIT_S = 30.0

# ---------------------------------------------------------------------------------------------
# values
# ---------------------------------------------------------------------------------------------
#: cell texts a CSV must survive: non-finite, signed zero, overflow, huge ints, words, unicode, blanks
NASTY_CELLS = ["nan", "NaN", "-nan", "inf", "-inf", "Infinity", "-0", "-0.0", "0", "1e308", "-1e308", "1e309",
               "4.9e-324", "9" * 40, "-" + "9" * 25, "0x1A", "1_000", "1e", "--1", "+7", ".5", "5.", " 3 ", "",
               " ", "true", "False", "null", "None", "abc", "Ümlaut", "日本", "\u00a0", "1,5", '"', "a\tb",
               "\U0001f600", "1.7e12", "1.7e15", "1.7e18", "1e-10", "-1"]

nasty_cell = st.one_of(st.sampled_from(NASTY_CELLS), st.floats().map(repr),
                       st.integers(-(2**80), 2**80).map(str), st.text(max_size=6))

#: YAML scalars (as text) for a config value or a sequence.yaml number
NASTY_YAML = [".nan", ".inf", "-.inf", "nan", "-0", "-0.0", "0", "1e308", "1.0e+309", "-1", "9" * 40, "true",
              "false", "yes", "null", "~", "''", "'50'", "abc", "[]", "[1, 2]", "{}", "{a: 1}", "Ümlaut",
              "0x10", "1_000", "0o17", "2001-12-14", "!!binary aGVsbG8=", "&a 1", "*a", "[", "{", "'", "\"",
              ": x", "- 1", "!!python/object:os.system", "? x", "%TAG", "|\n  x", "0.5", "5", "100000", "1e-9"]
nasty_yaml = st.one_of(st.sampled_from(NASTY_YAML), st.floats().map(repr),
                       st.integers(-(2**70), 2**70).map(str), st.text(max_size=8))


@st.composite
def chance(draw: st.DrawFn, percent: int) -> bool:
    """True about ``percent`` % of the time (hypothesis' booleans are 50/50)."""
    return draw(st.integers(0, 99)) < percent


@st.composite
def times(draw: st.DrawFn, n: int, t0: float = T0, step: float = 0.5) -> list[float]:
    """Mostly sorted seconds near ``t0``; sometimes in ms/us/ns, shuffled, duplicated, or shifted."""
    ts = [t0 + step * k for k in range(n)]
    kind = draw(st.sampled_from(["ok"] * 6 + ["ms", "us", "ns", "shuffled", "dup", "shifted", "zero", "negative"]))
    if kind in ("ms", "us", "ns"):
        ts = [t * {"ms": 1e3, "us": 1e6, "ns": 1e9}[kind] for t in ts]
    elif kind == "shuffled" and n > 1:
        ts = draw(st.permutations(ts))
    elif kind == "dup" and n > 1:
        k = draw(st.integers(1, n - 1))
        ts[k] = ts[k - 1]
    elif kind == "shifted":  # another clock: GPS seconds of week against Unix time
        ts = [t - t0 + 345_600.0 for t in ts]
    elif kind == "zero":
        ts = [step * k for k in range(n)]
    elif kind == "negative":
        ts = [-t for t in reversed(ts)]
    return ts


# column kinds -> a valid cell for row k (the mutations below make them hostile)
def _valid_cell(kind: str, k: int, t: float) -> str:
    return {"time": repr(t), "id": str(k), "lat": repr(LAT0 + 1e-5 * k), "lon": repr(LON0 + 1e-5 * k),
            "x": repr(682_000.0 + 0.5 * k), "y": repr(5_336_000.0 + 0.1 * k), "sigma": "2.5", "small": "0.01",
            "zero": "0.0", "alt": "520.0", "status": "ok", "image": f"images/{k:06d}.png", "source": "external",
            "frame_j": str(k + 1), "count": "40"}[kind]


@st.composite
def csv_bytes(draw: st.DrawFn, columns: dict[str, str], *, max_rows: int = 6, t0: float = T0) -> bytes:
    """A CSV file of ``columns`` (name -> kind), valid or mutated: cells, columns, rows and encoding."""
    n = draw(st.integers(0, max_rows))
    ts = draw(times(n, t0))
    header = list(columns)
    rows = [[_valid_cell(columns[c], k, ts[k]) for c in header] for k in range(n)]
    if draw(chance(15)) and header:  # a column missing
        i = draw(st.integers(0, len(header) - 1))
        header.pop(i)
        rows = [r[:i] + r[i + 1:] for r in rows]
    if draw(chance(15)):  # an extra column, or a duplicated one
        header.append(draw(st.sampled_from(["extra", "note", header[0] if header else "t", "", " t "])))
        rows = [r + [draw(nasty_cell)] for r in rows]
    if draw(chance(10)) and len(header) > 1:  # another column order
        order = draw(st.permutations(range(len(header))))
        header = [header[i] for i in order]
        rows = [[r[i] for i in order] for r in rows]
    if draw(chance(10)) and len(header) > 1:  # lat and lon swapped
        if "lat" in header and "lon" in header:
            i, j = header.index("lat"), header.index("lon")
            header[i], header[j] = header[j], header[i]
    for _ in range(draw(st.integers(0, 2)) if rows else 0):  # hostile cells
        r = draw(st.integers(0, len(rows) - 1))
        if rows[r]:
            rows[r][draw(st.integers(0, len(rows[r]) - 1))] = draw(nasty_cell)
    if draw(chance(10)) and rows:  # a ragged row
        r = draw(st.integers(0, len(rows) - 1))
        rows[r] = rows[r][:-1] if draw(st.booleans()) else rows[r] + ["1"]
    if draw(chance(5)) and rows:  # a very long line
        rows[-1][-1 if rows[-1] else 0:] = ["7" * draw(st.sampled_from([5000, 200_000]))]
    lines = [",".join(_quote(c) for c in header)] + [",".join(_quote(c) for c in r) for r in rows]
    if draw(chance(10)):
        lines.insert(draw(st.integers(0, len(lines))), draw(st.sampled_from(["", "# comment", ",,,", "\t"])))
    nl = draw(st.sampled_from(["\n"] * 4 + ["\r\n", "\r"]))
    text = nl.join(lines) + (nl if draw(st.booleans()) else "")
    data = text.encode("utf-8")
    if draw(chance(10)):
        data = b"\xef\xbb\xbf" + data  # a BOM
    if draw(chance(5)):  # bytes that are not UTF-8
        at = draw(st.integers(0, len(data)))
        data = data[:at] + draw(st.sampled_from([b"\xff", b"\xc3", b"\xe9", b"\x00", b"\xfe\xff"])) + data[at:]
    if draw(chance(3)):
        data = draw(st.binary(max_size=64))
    return data


def _quote(cell: str) -> str:
    if any(c in cell for c in ',"\r\n'):
        return '"' + cell.replace('"', '""') + '"'
    return cell


FRAMES = {"frame": "id", "t": "time", "image": "image"}
GPS = {"t": "time", "lat": "lat", "lon": "lon", "sigma_h": "sigma", "alt": "alt"}
REFERENCE_LL = {"t": "time", "lat": "lat", "lon": "lon"}
REFERENCE_EN = {"t": "time", "easting": "x", "northing": "y"}
FIXES = {"frame": "id", "t": "time", "status": "status", "x": "x", "y": "y", "sigma_x": "sigma", "sigma_y": "sigma",
         "cov_xy": "zero", "matches": "count", "inliers": "count", "residual_px": "sigma", "score": "small",
         "aerial_cover": "small"}
ODOMETRY = {"frame_i": "id", "frame_j": "frame_j", "dx": "sigma", "dy": "zero", "dyaw": "zero", "sigma_dx": "small",
            "sigma_dy": "small", "sigma_dyaw": "small", "source": "source"}


# ---------------------------------------------------------------------------------------------
# sequence.yaml and aerial.json
# ---------------------------------------------------------------------------------------------
SEQUENCE_YAML = {
    "format": "skyfix-sequence/1", "name": "fuzz",
    "camera": {"width": WIDTH, "height": HEIGHT, "fx": 50.0, "fy": 50.0, "cx": 32.0, "cy": 24.0,
               "distortion": [0.0, 0.0, 0.0, 0.0, 0.0], "height_m": 1.65, "pitch_deg": 5.0, "roll_deg": 0.0},
    "gps": {"lever_arm_m": [0.0, 0.0, 0.0]},
}
#: every path of a value in SEQUENCE_YAML, and keys a user might add by mistake
YAML_PATHS = [("format",), ("name",), ("crs",), ("camera",), ("gps",), ("lidar",), ("camera", "width"),
              ("camera", "height"), ("camera", "fx"), ("camera", "fy"), ("camera", "cx"), ("camera", "cy"),
              ("camera", "hfov_deg"), ("camera", "distortion"), ("camera", "distortion", 1), ("camera", "height_m"),
              ("camera", "pitch_deg"), ("camera", "roll_deg"), ("camera", "heigth_m"), ("gps", "lever_arm_m"),
              ("gps", "lever_arm_m", 0), ("lidar", "format"), ("lidar", "T_body_from_lidar")]


def _yaml_line(key: str, value: str, indent: int) -> str:
    return " " * indent + f"{key}: {value}"


def _to_yaml_lines(d: dict[str, Any], indent: int = 0) -> list[str]:
    out = []
    for k, v in d.items():
        if isinstance(v, dict):
            out.append(" " * indent + f"{k}:")
            out += _to_yaml_lines(v, indent + 2)
        elif isinstance(v, list):
            out.append(_yaml_line(k, "[" + ", ".join(json.dumps(x) for x in v) + "]", indent))
        else:
            out.append(_yaml_line(k, json.dumps(v) if isinstance(v, str) else str(v), indent))
    return out


@st.composite
def sequence_yaml_bytes(draw: st.DrawFn) -> bytes:
    """sequence.yaml, valid or with hostile values at known keys, duplicate keys, bad encodings."""
    doc: dict[str, Any] = json.loads(json.dumps(SEQUENCE_YAML))
    if draw(chance(15)):  # the hfov form instead of fx/fy/cx/cy
        for k in ("fx", "fy", "cx", "cy"):
            doc["camera"].pop(k)
        doc["camera"]["hfov_deg"] = 90.0
    if draw(chance(10)):
        doc["crs"] = draw(st.sampled_from(["EPSG:32632", "EPSG:4326", "EPSG:3857", "EPSG:999999", "utm", ""]))
    raw: dict[tuple[Any, ...], str] = {}  # path -> YAML text put in place of the value
    for _ in range(draw(st.integers(0, 3))):
        raw[draw(st.sampled_from(YAML_PATHS))] = draw(nasty_yaml)
    text = "\n".join(_to_yaml_lines(doc)) + "\n"
    for path, value in raw.items():
        text = _set_yaml_text(text, path, value)
    if draw(chance(10)):  # a key given twice
        text += draw(st.sampled_from(["name: again\n", "camera:\n  width: 64\n", "format: skyfix-sequence/1\n"]))
    if draw(chance(5)):
        text = text.replace("  ", "\t", 1)  # a tab in the indentation
    nl = draw(st.sampled_from(["\n"] * 5 + ["\r\n"]))
    data = text.replace("\n", nl).encode("utf-8")
    if draw(chance(8)):
        data = b"\xef\xbb\xbf" + data
    if draw(chance(5)):
        at = draw(st.integers(0, len(data)))
        data = data[:at] + b"\xff\xfe" + data[at:]
    if draw(chance(3)):
        data = draw(st.binary(max_size=64))
    return data


def _set_yaml_text(text: str, path: tuple[Any, ...], value: str) -> str:
    """``text`` with the value at ``path`` replaced by raw YAML ``value`` (added where absent)."""
    lines = text.splitlines()
    key = path[-1]
    if isinstance(key, int):  # an item of a flow list: rewrite the list
        parent = path[-2]
        for i, ln in enumerate(lines):
            if ln.strip().startswith(f"{parent}: ["):
                items = ln.split("[", 1)[1].rstrip("]").split(", ")
                if key < len(items):
                    items[key] = value
                lines[i] = ln.split("[", 1)[0] + "[" + ", ".join(items) + "]"
        return "\n".join(lines) + "\n"
    indent = 2 * (len(path) - 1)
    for i, ln in enumerate(lines):
        if ln.startswith(" " * indent + f"{key}:") and (len(ln) - len(ln.lstrip())) == indent:
            lines[i] = _yaml_line(str(key), value, indent)
            return "\n".join(lines) + "\n"
    if len(path) == 1:
        lines.append(_yaml_line(str(key), value, 0))
    else:
        head = [i for i, ln in enumerate(lines) if ln == f"{path[0]}:"]
        if head:
            lines.insert(head[0] + 1, _yaml_line(str(key), value, 2))
        else:
            lines += [f"{path[0]}:", _yaml_line(str(key), value, 2)]
    return "\n".join(lines) + "\n"


AERIAL_JSON = {"crs": "EPSG:32632", "transform": [682_000.0, 0.05, 0, 5_336_000.0, 0, -0.05]}
JSON_NASTY = ["NaN", "Infinity", "-Infinity", "-0", "1e308", "1e999", "true", "null", '"5"', "[]", "{}", "0",
              "-0.05", "1" * 400, '""', '"EPSG:4326"', '"EPSG:999999"', '"\\ud800"']


@st.composite
def aerial_json_bytes(draw: st.DrawFn) -> bytes:
    doc: dict[str, Any] = json.loads(json.dumps(AERIAL_JSON))
    text = json.dumps(doc)
    kind = draw(st.sampled_from(["ok", "value", "value", "key", "drop", "dup", "extra", "bytes", "wrong-type"]))
    if kind == "value":
        i = draw(st.integers(0, 5))
        tr = [json.dumps(v) for v in doc["transform"]]
        tr[i] = draw(st.sampled_from(JSON_NASTY))
        text = '{"crs": "EPSG:32632", "transform": [' + ", ".join(tr) + "]}"
    elif kind == "key":
        text = '{"crs": ' + draw(st.sampled_from(JSON_NASTY)) + ', "transform": ' + json.dumps(doc["transform"]) + "}"
    elif kind == "drop":
        doc.pop(draw(st.sampled_from(["crs", "transform"])))
        text = json.dumps(doc)
    elif kind == "dup":
        text = text[:-1] + ', "crs": "EPSG:4326"}'
    elif kind == "extra":
        doc["transform"] = doc["transform"] + [1.0] if draw(st.booleans()) else doc["transform"][:5]
        text = json.dumps(doc)
    elif kind == "wrong-type":
        text = draw(st.sampled_from(["[]", "null", "5", '"x"', "", "{", '{"transform": "1,2,3,4,5,6"}']))
    data = text.encode("utf-8")
    if kind == "bytes":
        data = draw(st.sampled_from([b"\xef\xbb\xbf", b"\xff\xfe", b""])) + data
    return data


# ---------------------------------------------------------------------------------------------
# folders and the CLI property
# ---------------------------------------------------------------------------------------------
def make_base_sequence(root: Path, n_frames: int = 6) -> Path:
    """A valid hand-written sequence: 64x48 images, aerial.png + aerial.json (fuzzed files overwrite it)."""
    (root / "images").mkdir(parents=True, exist_ok=True)
    for k in range(n_frames):
        cv2.imwrite(str(root / "images" / f"{k:06d}.png"), np.full((HEIGHT, WIDTH, 3), 40 * (k % 5), np.uint8))
    cv2.imwrite(str(root / "aerial.png"), np.full((40, 60, 3), 90, np.uint8))
    (root / "aerial.json").write_text(json.dumps(AERIAL_JSON))
    (root / "sequence.yaml").write_text("\n".join(_to_yaml_lines(SEQUENCE_YAML)) + "\n")
    (root / "frames.csv").write_text("frame,t,image\n" + "".join(
        f"{k},{T0 + 0.5 * k!r},images/{k:06d}.png\n" for k in range(n_frames)))
    (root / "gps.csv").write_text("t,lat,lon,sigma_h\n" + "".join(
        f"{T0 + 0.5 * k!r},{LAT0 + 1e-5 * k!r},{LON0 + 1e-5 * k!r},2.5\n" for k in range(n_frames)))
    return root


class Hang(BaseException):
    """Raised in a case that ran past :data:`CASE_LIMIT_S` (a BaseException: no handler of skyfix's eats it)."""


@contextlib.contextmanager
def time_limit(seconds: float = CASE_LIMIT_S) -> Iterator[None]:
    def _raise(signum: int, frame: object) -> None:
        raise Hang(f"ran for more than {seconds} s")

    old = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def run_cli(capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str, str]:
    """``skyfix ARGV`` in-process under the time limit: (exit code, stdout, stderr)."""
    capsys.readouterr()
    with time_limit():
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse's own exit: the code it would give the shell
            rc = e.code if isinstance(e.code, int) else 1
    out, err = capsys.readouterr()
    return rc, out, err


def assert_refused_or_done(rc: int, err: str, names: list[str]) -> str | None:
    """The harness's property: exit 0, or exit 1 with exactly one line on stderr that names one of
    ``names`` (a file, or the argument); never 2, never a traceback. Returns the error line, if any."""
    assert "Traceback" not in err, err
    assert rc in (0, 1), (rc, err)
    if rc == 0:
        return None
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "internal error" not in lines[0], lines[0]
    assert any(n in lines[0] for n in names), (names, lines[0])
    return lines[0]


def refused_naming(fn: Callable[[], Any], names: list[str]) -> Any:
    """``fn()``'s result, or None when it raised a SkyfixError whose one-line message names one of ``names``."""
    from fusion.core.errors import SkyfixError

    with time_limit():
        try:
            return fn()
        except SkyfixError as e:
            msg = str(e)
            assert "\n" not in msg and "np.float64" not in msg and "np.int64" not in msg, msg
            assert any(n in msg for n in names), (names, msg)
            return None


def finite(a: Any) -> bool:
    return bool(np.all(np.isfinite(np.asarray(a, dtype=np.float64))))


def is_finite_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
