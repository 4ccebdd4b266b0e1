"""``skyfix check SEQ``: validate a sequence folder against docs/sequence-format.md without running anything.

The loader's own checks (sequence.yaml, frames.csv, gps.csv, reference.csv) run first and stop at the
first broken file, with the error that names it. Then every file frames.csv names is looked for, a few
images are decoded to check their size, and the GPS track is laid on the orthophoto to say how much of
the drive it covers. The result says what was found; ``problems`` are breaches of the contract,
``warnings`` what will cost accuracy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusion.core.errors import SkyfixError
from fusion.io.sequence import NO_ORTHOPHOTO, Sequence, load_sequence
from fusion.plausible import check_track_on_orthophoto

#: images decoded to check their size (first, last and evenly between): decoding all would take minutes
N_DECODED = 5
#: a frame counts as covered when the orthophoto holds valid pixels this far around its GPS position
COVER_RADIUS_M = 10.0


@dataclass
class CheckReport:
    path: Path
    facts: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def text(self) -> str:
        lines = [f"{self.path}: " + ("follows skyfix-sequence/1" if self.ok else "does NOT follow skyfix-sequence/1")]
        lines += [f"  {f}" for f in self.facts]
        lines += [f"  warning: {w}" for w in self.warnings]
        lines += [f"  problem: {p}" for p in self.problems]
        return "\n".join(lines)


def _rate(t: np.ndarray) -> str:
    if len(t) < 2:
        return "a single sample"
    dt = np.diff(t)
    return f"{1.0 / float(np.median(dt)):.2f} Hz (median step {float(np.median(dt)):.3f} s, longest gap {float(dt.max()):.2f} s)"


def _check_files(seq: Sequence, rep: CheckReport) -> None:
    images = [seq.image_path(i) for i in range(len(seq))]
    missing = [p for p in images if not p.is_file()]
    if missing:
        rep.problems.append(f"{len(missing)} of {len(images)} images named in frames.csv are missing, "
                            f"the first {missing[0]}")
    present = [i for i in range(len(seq)) if images[i].is_file()]
    for i in sorted({present[int(k)] for k in np.linspace(0, len(present) - 1, min(N_DECODED, len(present)))}
                    if present else set()):
        try:
            seq.read_image(i)
        except SkyfixError as e:
            rep.problems.append(str(e))
    if seq.frames.lidar is not None:
        scans = [seq.lidar_path(i) for i in range(len(seq))]
        named = [p for p in scans if p is not None]
        gone = [p for p in named if not p.is_file()]
        bad = [p for p in named if p.is_file() and p.stat().st_size % 16]
        rep.facts.append(f"lidar: {len(named)} scans named")
        if gone:
            rep.problems.append(f"{len(gone)} LiDAR scans named in frames.csv are missing, the first {gone[0]}")
        if bad:
            rep.problems.append(f"{bad[0]}: size is not a multiple of 16 bytes (float32 x, y, z, intensity)"
                                + (f", and {len(bad) - 1} more" if len(bad) > 1 else ""))


def _gps_at_frames(seq: Sequence) -> np.ndarray:
    """The GPS position interpolated at each frame's time (NaN outside the track)."""
    t = seq.frames.t
    inside = (t >= seq.gps.t[0]) & (t <= seq.gps.t[-1])
    xy = np.column_stack([np.interp(t, seq.gps.t, seq.gps.x), np.interp(t, seq.gps.t, seq.gps.y)])
    xy[~inside] = np.nan
    return xy


def _check_aerial(seq: Sequence, rep: CheckReport) -> None:
    if seq.aerial_path is None:
        rep.problems.append(f"{seq.root}: {NO_ORTHOPHOTO}")
        return
    try:
        # the run's own refusal of a track that never touches the orthophoto (before it is read whole)
        rep.warnings += check_track_on_orthophoto(seq)
        ortho = seq.read_aerial()
    except SkyfixError as e:
        rep.problems.append(str(e))
        return
    g = ortho.georef
    x0, y0, x1, y1 = g.bounds
    rep.facts.append(f"orthophoto: {seq.aerial_path.name}, {g.width} x {g.height} px at {g.gsd_m:.3f} m/px, "
                     f"{x1 - x0:.0f} x {y1 - y0:.0f} m, {100 * float(ortho.valid.mean()):.0f} % valid pixels")
    xy = _gps_at_frames(seq)
    ok = np.isfinite(xy).all(axis=1)
    if not ok.any():
        return
    r = max(1, int(round(COVER_RADIUS_M / g.gsd_m)))
    uv = np.round(g.px_from_map(xy[ok])).astype(int)
    covered = np.zeros(len(uv), dtype=bool)
    for k, (u, v) in enumerate(uv):
        patch = ortho.valid[max(0, v - r):max(0, v + r + 1), max(0, u - r):max(0, u + r + 1)]
        covered[k] = patch.size > 0 and bool(patch.mean() > 0.5)
    share = float(covered.mean())
    rep.facts.append(f"orthophoto covers {100 * share:.0f} % of the frames' GPS positions "
                     f"(valid pixels over most of {COVER_RADIUS_M:.0f} m around them)")
    if share < 0.9:
        rep.warnings.append(f"{int((~covered).sum())} frames' GPS positions are off the orthophoto or at its edge: "
                            "they get no visual fix")


def check_sequence(path: str | Path) -> CheckReport:
    """Check the folder at ``path``; a broken file the loader refuses is the report's one problem."""
    rep = CheckReport(Path(path))
    try:
        seq = load_sequence(path)
    except SkyfixError as e:
        rep.problems.append(str(e))
        return rep
    f, g = seq.frames, seq.gps
    ids = np.diff(f.frame)
    rep.facts.append(f"frames: {len(f)}, t {float(f.t[0]):.3f} .. {float(f.t[-1]):.3f} s "
                     f"({float(f.t[-1] - f.t[0]):.1f} s), {_rate(f.t)}"
                     + (f", {int((ids - 1).sum())} ids skipped (dropped frames)" if (ids > 1).any() else ""))
    intr = seq.camera.intrinsics
    rep.facts.append(f"camera: {intr.width} x {intr.height} px, fx {intr.fx:.1f} px, height {seq.camera.height_m:.2f} m")
    sig = "" if g.sigma_h_m is None else f", sigma_h median {float(np.nanmedian(g.sigma_h_m)):.1f} m"
    rep.facts.append(f"gps: {len(g)} fixes, {_rate(g.t)}{sig}; working CRS {seq.working.name}")
    lo, hi = float(max(f.t[0], g.t[0])), float(min(f.t[-1], g.t[-1]))
    share = float(np.mean((f.t >= g.t[0]) & (f.t <= g.t[-1])))
    if share < 1.0:
        rep.warnings.append(f"the GPS covers {100 * share:.0f} % of the frames' time span ({lo:.1f} .. {hi:.1f} s)")
    if seq.reference is not None:
        rep.facts.append(f"reference: {len(seq.reference.t)} positions, t {float(seq.reference.t[0]):.3f} .. "
                         f"{float(seq.reference.t[-1]):.3f} s")
    _check_files(seq, rep)
    _check_aerial(seq, rep)
    return rep
