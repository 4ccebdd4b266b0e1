"""Integrity under faults: each injected fault against the clean run, on every simulator regime.

For each regime and seed: simulate (cached under --cache), run the front end once (`skyfix localize`:
visual fixes and odometry, resumable in the run folder), then solve the back end on the clean measurements
and on each faulty copy, with GPS + odometry alone and with the visual fixes as well:

- ``odometry outliers``: 10 % of the pairs moved by 2-6 m, their small sigmas kept;
- ``scale 20 %``: the steps of 30 frames from a third of the way in scaled by 1.2;
- ``frozen camera``: 40 frames from a third of the way in show the same image (a copy of the sequence whose
  frames.csv names one image again), through the whole front end;
- ``GPS 500 m``: the middle GPS fix moved 500 m; ``GPS burst``: 10 s of GPS shifted by 15 m;
- ``KITTI camera frame``: the true trajectory with 1 % step noise written as a KITTI pose file (camera frame)
  and declared body-frame odometry (``odometry.external_frame: body``), against the same file read right.

Odometry and GPS faults change the back end's input only: the visual fixes are the clean run's (the faulty
odometry would also move pass 3's priors, which this leaves out). Printed per case: fused median / p95 (m),
its ratio to the clean run (over all frames, and with the visual fixes also over the frames outside the
fault's: what it costs where it is not), GPS's figures, whether the result is worse than GPS alone, and
whether the integrity verdict names the fault's source on its frames. Then per regime: the clean runs'
share of frames within 1.5 sigma and the largest error in sigmas.

    python benchmarks/bench_integrity.py [--quick] [--regimes set-like-sharp car-canyon ...] [--seeds 1 2 3]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import CACHE, Recorder, simulated  # noqa: E402

#: the sharp worlds (the unkind camera is bench_accuracy's): the faults are what is injected
REGIMES = ("set-like-sharp", "car-canyon", "car-open", "car-10hz")


@dataclass
class Case:
    name: str
    source: str  # which source the fault is in: odometry, gps, camera
    frames: set[int]  # the frames the verdict should name
    gps: list
    odometry: list
    fixes: list
    found: list = field(default_factory=list)  # the front end's findings (a frozen camera)


@dataclass
class _Status:
    status: str  # what frozen_camera_findings reads of an attitude


def _errors(est: list, truth_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from fusion.evaluate import sigma_errors

    xy = np.array([[e.x, e.y] for e in est])
    cov = np.array([np.asarray(e.cov)[:2, :2] for e in est])
    return np.linalg.norm(xy - truth_xy, axis=1), sigma_errors(xy - truth_xy, cov)


def _names(report, case: Case) -> bool:
    """Does the report's verdict name the fault's source on (some of) its frames?"""
    if not case.frames:
        return True
    for f in report.findings:
        if f.source == case.source and any(f.first_frame <= k <= f.last_frame for k in case.frames):
            return True
    return False


def _kitti_case(seq_root: Path, seq, tr, cfg, rng: np.random.Generator, frame: str):
    from frontend.odometry.external import deltas_from_file
    from fusion.sim import faults

    path = seq_root.parent / f"{seq_root.name}-kitti-poses.txt"
    if not path.exists():
        # the truth with 1 % step noise and 0.05 deg of heading noise per frame, as a SLAM system might give
        n = len(tr)
        steps = np.hypot(np.diff(tr.x), np.diff(tr.y))
        noise = rng.normal(0, 1, (n - 1, 2)) * 0.01 * steps[:, None]
        x = tr.x.copy()
        y = tr.y.copy()
        x[1:] += np.cumsum(noise[:, 0])
        y[1:] += np.cumsum(noise[:, 1])
        yaw = tr.yaw + np.concatenate([[0.0], np.cumsum(rng.normal(0, math.radians(0.05), n - 1))])
        faults.kitti_camera_poses(tr.t, x, y, yaw, path)
    ocfg = cfg.odometry.model_copy(update={"external_frame": frame, "external_path": path})
    notes: list[str] = []
    deltas = deltas_from_file(path, seq.frames.frame, seq.frames.t, ocfg, seq.camera, notes=notes)
    return deltas, notes


def run_sequence(regime: str, seed: int, cache: Path, rec: Recorder, quick: bool) -> list[dict]:
    from backend.screen import Finding
    from fusion.core.config import load_config
    from fusion.io.sequence import load_sequence
    from fusion.pipeline import backend_solve, frozen_camera_findings, localize_sequence
    from fusion.sim import faults, load_truth

    n_frames = 70 if quick else None
    name = f"{regime}-{seed}" + ("-q70" if quick else "")
    root = simulated(cache / name, regime, seed, n_frames)
    cfg = load_config("default")
    seq = load_sequence(root)
    tr = load_truth(root)
    truth = np.column_stack([tr.x, tr.y])
    ids, t = seq.frames.frame, seq.frames.t
    run = localize_sequence(root, cache / "runs" / "integrity" / name, progress=False)
    fixes = [s.fix for s in run.statuses if s.fix is not None]
    odo = run.odometry
    gps = sorted(seq.gps.fixes(cfg.gps), key=lambda g: g.t)
    gx, gy = np.interp(t, seq.gps.t, seq.gps.x), np.interp(t, seq.gps.t, seq.gps.y)
    e_gps = np.hypot(gx - tr.x, gy - tr.y)
    rng = np.random.default_rng(seed)
    n = len(ids)
    f0 = int(ids[n // 3])
    cases = [Case("clean", "", set(), gps, odo, fixes)]
    o, hit = faults.odometry_outliers(odo, rng)
    cases.append(Case("odometry outliers", "odometry", set(hit), gps, o, fixes))
    o, hit = faults.odometry_scale(odo, f0, 30)
    cases.append(Case("scale 20 %", "odometry", set(hit), gps, o, fixes))
    frozen_root = cache / f"{name}-frozen"
    if not (frozen_root / "frames.csv").exists() or not (frozen_root / "truth.csv").exists():
        faults.frozen_sequence(root, frozen_root, f0, 40)
    frozen = localize_sequence(frozen_root, cache / "runs" / "integrity" / f"{name}-frozen", progress=False)
    k0 = int(np.searchsorted(ids, f0))
    hit = {int(f) for f in ids[k0 + 1:k0 + 41]}
    frozen_att = [_Status(s.status) for s in frozen.statuses]
    found = frozen_camera_findings(load_sequence(frozen_root), frozen_att, gps, frozen.odometry)[1]
    cases.append(Case("frozen camera", "camera", hit, gps, frozen.odometry,
                      [s.fix for s in frozen.statuses if s.fix is not None], found))
    mid = len(gps) // 2
    cases.append(Case("GPS 500 m", "gps", {int(ids[np.argmin(np.abs(t - gps[mid].t))])},
                      faults.gps_jump(gps, mid), odo, fixes))
    g, hit_g = faults.gps_burst(gps, float(t[0] + 0.5 * (t[-1] - t[0])))
    cases.append(Case("GPS burst 15 m", "gps", {int(ids[np.argmin(np.abs(t - gps[k].t))]) for k in hit_g},
                      g, odo, fixes))
    kitti_right, _ = _kitti_case(root, seq, tr, cfg, np.random.default_rng(seed + 100), "camera")
    kitti_wrong, notes = _kitti_case(root, seq, tr, cfg, np.random.default_rng(seed + 100), "body")
    # the pose file's own reader may put the frame right (a note): that names the fault as well
    read_as = [Finding("odometry", int(ids[0]), int(ids[-1]), "read as camera-frame", n, against="its declared frame")
               for n in notes if "read as camera-frame" in n]
    cases.append(Case("KITTI, right frame", "", set(), gps, kitti_right, fixes))
    cases.append(Case("KITTI camera frame", "odometry", {int(f) for f in ids[1:]}, gps, kitti_wrong, fixes, read_as))
    rows = []
    clean: dict[str, np.ndarray] = {}  # the reference runs' per-frame errors, per case/mode
    for c in cases:
        row: dict = {"regime": regime, "seed": seed, "case": c.name}
        for mode, fx in (("gps+odo", []), ("full", c.fixes)):
            est, report = backend_solve(ids, t, c.gps, fx, c.odometry, cfg)
            report.add(c.found)
            e, ns = _errors(est, truth)
            med, p95 = float(np.median(e)), float(np.percentile(e, 95))
            if c.name in ("clean", "KITTI, right frame"):
                clean[f"{c.name}/{mode}"] = e
            ref = clean[f"{'KITTI, right frame' if c.name == 'KITTI camera frame' else 'clean'}/{mode}"]
            outside = ~np.isin(ids, list(c.frames))  # the frames the fault is not on
            ratio_out = (float(np.median(e[outside]) / max(np.median(ref[outside]), 1e-9))
                         if outside.sum() >= 10 else float("nan"))
            row[mode] = {"median": med, "p95": p95, "ratio": med / max(float(np.median(ref)), 1e-9),
                         "ratio_outside": ratio_out,
                         "worse_than_gps": med > float(np.median(e_gps)) or p95 > 1.1 * float(np.percentile(e_gps, 95)),
                         "named": _names(report, c), "within_1.5": float(np.mean(ns <= 1.5)), "max_sigma": float(ns.max()),
                         "verdict": report.verdict[0]}
        row["gps"] = {"median": float(np.median(e_gps)), "p95": float(np.percentile(e_gps, 95))}
        rows.append(row)
        for mode in ("gps+odo", "full"):
            r = row[mode]
            rec.add(f"{name} {c.name}: {mode} median", r["median"], "m", ratio=round(r["ratio"], 3),
                    ratio_outside=round(r["ratio_outside"], 3), named=r["named"], worse_than_gps=r["worse_than_gps"])
    return rows


def print_table(rows: list[dict]) -> None:
    head = (f"{'regime':<11}{'seed':>5} {'case':<20}| {'GPS med/p95':>12} | {'GPS+odo med/p95':>16} {'x clean':>7} "
            f"{'>GPS':>4} {'named':>5} | {'full med/p95':>13} {'x clean':>7} {'outside':>7} {'>GPS':>4} {'named':>5} "
            "| verdict (full)")
    print(head)
    print("-" * len(head))
    for r in rows:
        a, b, g = r["gps+odo"], r["full"], r["gps"]
        print(f"{r['regime']:<11}{r['seed']:>5} {r['case']:<20}| {g['median']:5.2f}/{g['p95']:6.2f} | "
              f"{a['median']:6.2f}/{a['p95']:7.2f}  {a['ratio']:6.2f} {'yes' if a['worse_than_gps'] else 'no':>4} "
              f"{'yes' if a['named'] else 'NO':>5} | {b['median']:5.2f}/{b['p95']:6.2f}  {b['ratio']:6.2f} "
              f"{b['ratio_outside']:7.2f} "
              f"{'yes' if b['worse_than_gps'] else 'no':>4} {'yes' if b['named'] else 'NO':>5} | {b['verdict']}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="one 70-frame car-open sequence")
    ap.add_argument("--regimes", nargs="*", default=None)
    ap.add_argument("--seeds", type=int, nargs="*", default=None)
    ap.add_argument("--cache", type=Path, default=CACHE)
    args = ap.parse_args()
    regimes = args.regimes or (["car-open"] if args.quick else list(REGIMES))
    seeds = args.seeds or ([1] if args.quick else [1, 2, 3])
    rec = Recorder("integrity")
    rows = []
    for reg in regimes:
        for s in seeds:
            rows += run_sequence(reg, s, args.cache, rec, args.quick)
    print()
    print_table(rows)
    print()
    for reg in regimes:
        cl = [r for r in rows if r["regime"] == reg and r["case"] == "clean"]
        if not cl:
            continue
        w = float(np.mean([r["full"]["within_1.5"] for r in cl]))
        mx = float(max(r["full"]["max_sigma"] for r in cl))
        rec.add(f"{reg} clean, full: frames within 1.5 sigma", 100 * w, "%", goal="55-80 %")
        rec.add(f"{reg} clean, full: largest error", mx, "sigma", goal="<= 5")
    faulty = [r for r in rows if r["case"] not in ("clean", "KITTI, right frame")]
    for mode in ("gps+odo", "full"):
        rec.add(f"faults, {mode}: median ratio to clean, worst", max(r[mode]["ratio"] for r in faulty), "x",
                goal="<= 1.2")
        rec.add(f"faults, {mode}: median ratio to clean outside the fault's frames, worst",
                float(np.nanmax([r[mode]["ratio_outside"] for r in faulty])), "x")
        rec.add(f"faults, {mode}: worse than GPS", sum(r[mode]["worse_than_gps"] for r in faulty), "cases", goal="0")
        rec.add(f"faults, {mode}: verdict names the fault", 100 * float(np.mean([r[mode]["named"] for r in faulty])),
                "%", goal="100 %")
    rec.finish()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
