"""Front-end registration benchmark: fix rate, fix error and ms per frame per stage, for each matcher.

Runs the per-frame localizer (``frontend.localize.FrameLocalizer``) on simulated sequences (the
``set-like`` preset of ``fusion.sim`` by default, several seeds) with the prior taken from the noisy GPS
track alone (``fusion.core.types.gps_at``: position interpolated at the frame time with the GPS sigma;
heading from the track): a harder prior than the pipeline's, which smooths GPS with odometry first, and the true pitch/roll (``--attitude calibrated`` uses the calibrator).
Errors are the distance from the fix to the true camera ground point (truth.csv), metres.

As a baseline in the same run: plain SIFT matching of the whole report-style aerial window (no
prior-sized crop: the aerial rotated by the multiple of 90 deg nearest the heading).

    .venv/bin/python benchmarks/bench_frontend.py --seeds 0 1 2 --matchers dense sift xfeat
    .venv/bin/python benchmarks/bench_frontend.py --seq /tmp/seq_a /tmp/seq_b   # existing folders
    .venv/bin/python benchmarks/bench_frontend.py --quick   # one short sequence

The calibration and the odometry that every matcher shares are timed once with the default config, on
consecutive frames as the pipeline runs them (with ``--stride`` n: the first 1/n of each sequence);
"end to end" adds them to each matcher's localizer and the image decode: the cost of a frame on one
core. The ``[pipeline]`` rows time ``skyfix localize`` itself (default config, every frame), whose
passes overlap that work on the machine's cores (a read-ahead thread in pass 1, ``localize_threads``
localizers in pass 3).

Prints figures with units; wall-clock times depend on the machine (2 shared CPU cores here).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fusion.core.config import load_config
from fusion.core.types import gps_at
from fusion.io.sequence import load_sequence
from fusion.pipeline import heading_from_track

DEFAULT_MATCHERS = ["dense", "sift", "orb", "xfeat", "sift-whole"]
XFEAT = Path(__file__).resolve().parents[2] / "shared" / "data" / "xfeat_onnx" / "xfeat_mnn_480x640.onnx"


def _sequences(args: argparse.Namespace) -> list[Path]:
    if args.seq:
        return [Path(p) for p in args.seq]
    from fusion.sim import simulate

    out = []
    for s in args.seeds:
        p = Path(args.cache) / f"{args.preset}-{s}"  # the naming of bench_accuracy's cache: shared sims
        if not (p / "truth.csv").exists():
            print(f"simulating {args.preset} seed {s} -> {p}")
            simulate(p, preset=args.preset, seed=s, **({"n_frames": args.frames} if args.frames else {}))
        out.append(p)
    return out


def _overrides(name: str, extra: dict) -> dict:
    m: dict = {"name": name}
    if name == "xfeat":
        m["model_path"] = str(XFEAT)
    if name == "sift-whole":
        m = {"name": "sift"}
    ov = {"matcher": m}
    if name == "sift-whole":
        ov["aerial"] = {"policy": "report"}
    for k, v in extra.items():
        ov.setdefault(k, {}).update(v)
    return ov


def run(seqs: list[Path], matcher: str, *, attitude: str = "truth", stride: int = 1, extra: dict | None = None,
        verbose: bool = False) -> dict:
    from frontend.localize import FrameLocalizer
    from fusion.sim import load_truth

    cfg = load_config(overrides=_overrides(matcher, extra or {}))
    errs, statuses, stage_ms, total_ms, decode_ms = [], {}, {}, [], []
    nees = []
    n = 0
    for root in seqs:
        seq = load_sequence(root)
        truth = load_truth(root)
        gps = seq.gps.fixes(cfg.gps)
        t0 = time.perf_counter()
        loc = FrameLocalizer(cfg, seq.camera, seq.read_aerial())
        setup_ms = (time.perf_counter() - t0) * 1e3
        cal = None
        if attitude == "calibrated":
            from frontend.calibration import make_calibrator

            cal = make_calibrator(cfg.calibration, seq.camera)
        prev = None
        for i in range(0, len(seq), stride):
            f, t = int(seq.frames.frame[i]), float(seq.frames.t[i])
            k = int(np.flatnonzero(truth.frame == f)[0])
            td = time.perf_counter()
            img = seq.read_image(i)
            decode_ms.append((time.perf_counter() - td) * 1e3)
            if cal is not None:
                att = cal.estimate(img, prev=prev)
                prev = att
            else:
                class _Att:  # the true attitude
                    pitch_rad, roll_rad, status = float(truth.pitch_rad[k]), float(truth.roll_rad[k]), "ok"

                att = _Att()
            prior = gps_at(gps, t)
            if prior is None:
                continue
            yaw, syaw = heading_from_track(gps, t)
            r = loc.localize(f, t, img, prior[0], prior[1], yaw, syaw, attitude=att)
            n += 1
            statuses[r.status] = statuses.get(r.status, 0) + 1
            for s, v in r.timings_ms.items():
                stage_ms.setdefault(s, []).append(v)
            total_ms.append(r.timings_ms.get("total", np.nan))
            txy = np.array([truth.x[k], truth.y[k]])
            if r.fix is not None:
                e = r.fix.xy - txy
                errs.append(float(np.linalg.norm(e)))
                nees.append(float(e @ np.linalg.solve(r.fix.cov, e)))
            if verbose:
                msg = f"{root.name} frame {f}: {r.status}"
                if r.fix is not None:
                    msg += f" err {errs[-1]:.2f} m sigma {np.sqrt(np.linalg.eigvalsh(r.fix.cov)).round(2)} m"
                elif r.registration is not None:
                    reg = r.registration
                    if reg.xy_m is not None:
                        msg += f" (would be {np.linalg.norm(reg.xy_m - txy):.2f} m)"
                    msg += f" {reg.detail}"
                print(msg)
        if verbose:
            print(f"{root.name}: localizer set-up {setup_ms:.0f} ms")
    e = np.array(errs)
    return {"matcher": matcher, "frames": n, "fixes": len(e), "fix_rate": len(e) / max(n, 1),
            "median_m": float(np.median(e)) if len(e) else float("nan"),
            "p95_m": float(np.percentile(e, 95)) if len(e) else float("nan"),
            "over3m": float((e > 3).mean()) if len(e) else float("nan"),
            "nees_median": float(np.median(nees)) if nees else float("nan"),
            "statuses": statuses, "stage_ms": {s: float(np.median(v)) for s, v in stage_ms.items()},
            "ms_per_frame": float(np.mean(total_ms)) if total_ms else float("nan"),
            "decode_ms": float(np.mean(decode_ms)) if decode_ms else float("nan")}


def motion_costs(seqs: list[Path], stride: int = 1) -> dict[str, float]:
    """The per-frame costs every matcher shares, with the default config: the pipeline's own
    calibration + odometry step (``fusion.pipeline._FrontEnd.motion``), ms per frame. On consecutive
    frames, as the pipeline runs it (the odometry registers each frame with the previous one): with
    ``stride`` n, the first 1/n of each sequence, as many frames as the strided localizer sees."""
    from fusion.pipeline import _FrontEnd

    cfg = load_config()
    cal_ms, odo_ms = [], []
    for root in seqs:
        seq = load_sequence(root)
        fe = _FrontEnd(seq, cfg)
        for i in range(max(len(seq) // stride, 2)):
            fe.motion(i, seq.read_image(i), None, "ok")
            cal_ms.append(fe.timings_ms["calibration"])
            odo_ms.append(fe.timings_ms["odometry"])
    return {"calibration": float(np.mean(cal_ms)), "odometry": float(np.mean(odo_ms)),
            "calibration_method": cfg.calibration.method, "odometry_source": cfg.odometry.source}  # type: ignore[dict-item]


def pipeline_throughput(seqs: list[Path]) -> dict[str, float]:
    """The offline front end as ``skyfix localize`` runs it (pass 1 with its read-ahead thread, the
    prior smoothing, pass 3 in ``localize_threads`` threads), default config, every frame: frames per
    second of wall time over the three steps, and over the whole command (with its set-up: reading
    the orthophoto, building the localizer, writing the outputs)."""
    import shutil
    import tempfile

    from fusion.pipeline import localize_sequence

    frames, steps_s, wall_s = 0, 0.0, 0.0
    for root in seqs:
        out = Path(tempfile.mkdtemp(prefix="bench_frontend_run_"))
        t0 = time.perf_counter()
        r = localize_sequence(root, out, progress=False)
        wall_s += time.perf_counter() - t0
        frames += r.n_frames
        steps_s += sum(r.timings_s.get(k, 0.0) for k in ("calibration+odometry_s", "prior_smoothing_s",
                                                          "visual_fixes_s"))
        shutil.rmtree(out, ignore_errors=True)
    return {"frames": frames, "steps_fps": frames / max(steps_s, 1e-9), "wall_fps": frames / max(wall_s, 1e-9),
            "threads": load_config().localize_threads}


def main() -> None:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from benchmarks._common import QUICK_FRAMES, Recorder, quick_sequence

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seq", nargs="*", help="existing sequence folders with truth.csv (else simulate)")
    ap.add_argument("--preset", default="set-like")
    ap.add_argument("--seeds", nargs="*", type=int, default=None)
    ap.add_argument("--frames", type=int, default=None, help="simulate sequences of this many frames")
    ap.add_argument("--cache", default="/tmp/skyfix-bench-frontend")
    ap.add_argument("--matchers", nargs="*", default=DEFAULT_MATCHERS)
    ap.add_argument("--attitude", choices=["truth", "calibrated"], default="truth")
    ap.add_argument("--stride", type=int, default=1, help="use every n-th frame")
    ap.add_argument("--quick", action="store_true",
                    help=f"the shared quick sequence (seed 11, {QUICK_FRAMES} frames), every matcher")
    ap.add_argument("--no-pipeline", action="store_true", help="skip timing `skyfix localize` itself")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args()
    if args.quick:
        if not args.seq:  # the short sequence every quick benchmark shares
            args.seq = [str(quick_sequence())]
    args.seeds = args.seeds if args.seeds is not None else [0, 1, 2]
    if args.frames is not None and not args.seq:
        args.cache = f"{args.cache}-{args.frames}f"
    seqs = _sequences(args)
    rec = Recorder("frontend")
    shared = motion_costs(seqs, args.stride)
    rec.add(f"calibration ({shared['calibration_method']}), per frame", shared["calibration"], "ms")
    rec.add(f"odometry ({shared['odometry_source']}), per frame", shared["odometry"], "ms")
    rows = {}
    for m in args.matchers:
        if m == "xfeat" and not XFEAT.exists():
            print(f"xfeat: skipped, {XFEAT} not found")
            continue
        res = run(seqs, m, attitude=args.attitude, stride=args.stride, verbose=args.verbose)
        rows[m] = res
        st = ", ".join(f"{k} {v}" for k, v in sorted(res["statuses"].items(), key=lambda kv: -kv[1]))
        tag = f"[{m}]"
        rec.add(f"{tag} frames", res["frames"], "frames", sequences=len(seqs), attitude=args.attitude)
        rec.add(f"{tag} fix rate", 100 * res["fix_rate"], "%", fixes=res["fixes"])
        rec.add(f"{tag} fix error median", res["median_m"], "m")
        rec.add(f"{tag} fix error p95", res["p95_m"], "m")
        rec.add(f"{tag} fixes > 3 m", 100 * res["over3m"], "%")
        rec.add(f"{tag} fix NEES median (1.39 for a consistent 2-D covariance)", res["nees_median"], "")
        for k, v in res["stage_ms"].items():
            if k != "total":
                rec.add(f"{tag} stage {k}, median", v, "ms")
        rec.add(f"{tag} localizer, per frame", res["ms_per_frame"], "ms", statuses=st)
        rec.add(f"{tag} image decode, per frame", res["decode_ms"], "ms")
        e2e = res["ms_per_frame"] + res["decode_ms"] + shared["calibration"] + shared["odometry"]
        rec.add(f"{tag} end to end (decode + calibration + odometry + localizer)", 1e3 / e2e, "frames/s",
                goal=">= 10 frames/s" if m in ("dense", "sift") else "")
    if "dense" in args.matchers and not args.no_pipeline and not args.quick:  # (19 frames would time its set-up)
        p = pipeline_throughput(seqs)
        rec.add("[pipeline] skyfix localize, default config: pass 1 + prior smoothing + pass 3", p["steps_fps"],
                "frames/s", goal=">= 10 frames/s", frames=p["frames"], localize_threads=p["threads"])
        rec.add("[pipeline] skyfix localize, the whole command (with set-up and outputs)", p["wall_fps"], "frames/s")
    base = rows.get("sift-whole")
    if base is not None:  # the baseline of the same run: the report's whole-window SIFT
        for m, res in rows.items():
            if m == "sift-whole":
                continue
            rec.add(f"{m} vs whole-window SIFT: fix rate difference", 100 * (res["fix_rate"] - base["fix_rate"]),
                    "percentage points")
            rec.add(f"{m} vs whole-window SIFT: localizer time ratio", res["ms_per_frame"] / base["ms_per_frame"], "x")
    rec.finish()


if __name__ == "__main__":
    main()
