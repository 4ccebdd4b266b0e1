"""Calibration benchmark: pitch/roll accuracy and speed of each calibrator, and the cost of the two IPMs.

On simulated ``set-like`` sequences (fusion.sim; 960x540, 90 deg hfov, k1 = -0.02, a helmet camera at
2 m: pitch 8-15 deg drifting, roll jittering past 4 deg) every calibrator runs causally, frame by frame,
each frame given the previous result as ``prev``. Figures per method, over all frames of all seeds:

- ``pitch``/``roll`` error: median and 95th percentile of |estimate - truth| (deg), over the frames with
  an estimate (a failed frame holds the previous estimate when smoothing, else has none);
- ``ok``: frames with status ok / frames; ``gate agreement``: frames where the roll gate's verdict
  (status roll-gate) equals the truth's (|roll| > max_abs_roll_deg);
- ``ms/frame``: wall-clock per ``estimate`` call (this machine, 2 shared cores: other jobs may run), and
  the process CPU time per call (less sensitive to other jobs; all threads summed).

Then the IPM (960x540 -> the default 200x200 BEV at 0.10 m): ms to build the remap tables and ms to
warp, for ``pinhole`` and ``report``. Run:
``.venv/bin/python benchmarks/bench_calibration.py [--quick] [--seeds 1 2 3] [--frames 40] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._common import Recorder, simulated  # noqa: E402
from frontend.calibration import make_calibrator  # noqa: E402
from frontend.ipm_report import make_ipm  # noqa: E402
from fusion.core.config import CalibrationConfig, IpmConfig  # noqa: E402


def run_method(roots: list[Path], method: str) -> dict[str, object]:
    from fusion.io.sequence import load_sequence
    from fusion.sim import load_truth

    cfg = CalibrationConfig(method=method)  # type: ignore[arg-type]
    err, ms, cpu, statuses, gate_ok, n = [], [], [], {}, 0, 0
    for root in roots:
        seq = load_sequence(root)
        truth = load_truth(root)
        cal = make_calibrator(cfg, seq.camera)
        prev = None
        for i in range(len(seq)):
            img = seq.read_image(i)
            t0, c0 = time.perf_counter(), time.process_time()
            att = cal.estimate(img, prev=prev)
            ms.append(1000.0 * (time.perf_counter() - t0))
            cpu.append(1000.0 * (time.process_time() - c0))
            prev = att
            statuses[att.status] = statuses.get(att.status, 0) + 1
            err.append((att.pitch_deg - np.rad2deg(truth.pitch_rad[i]), att.roll_deg - np.rad2deg(truth.roll_rad[i])))
            gated_truth = abs(np.rad2deg(truth.roll_rad[i])) > cfg.max_abs_roll_deg
            gate_ok += int((att.status == "roll-gate") == gated_truth)
            n += 1
    e = np.abs(np.array(err))
    f = np.isfinite(e[:, 0])
    ef = e[f]
    return {"frames": n, "with_estimate": int(f.sum()), "ok": statuses.get("ok", 0), "statuses": statuses,
            "pitch_med": float(np.median(ef[:, 0])), "pitch_p95": float(np.percentile(ef[:, 0], 95)),
            "roll_med": float(np.median(ef[:, 1])), "roll_p95": float(np.percentile(ef[:, 1], 95)),
            "gate_agree": gate_ok / n, "ms_med": float(np.median(ms)), "ms_p95": float(np.percentile(ms, 95)),
            "cpu_ms_med": float(np.median(cpu))}


def bench_ipm(root: Path, rec: Recorder) -> None:
    from fusion.io.sequence import load_sequence

    seq = load_sequence(root)
    img = seq.read_image(0)
    cam = seq.camera
    for method in ("pinhole", "report"):
        ipm = make_ipm(IpmConfig(method=method), cam.intrinsics, cam.height_m)  # type: ignore[arg-type]
        t_maps, t_warp = [], []
        for k in range(5):
            pitch = np.deg2rad(10.0 + 0.1 * k)  # a new pitch each time: no cache hits
            t0 = time.perf_counter()
            ipm.maps(pitch, 0.01)
            t1 = time.perf_counter()
            ipm.project(img, pitch, 0.01)
            t2 = time.perf_counter()
            t_maps.append(1000.0 * (t1 - t0))
            t_warp.append(1000.0 * (t2 - t1))  # maps cached by then: the warp alone
        rec.add(f"ipm_{method}_maps", float(np.median(t_maps)), "ms", image=f"{img.shape[1]}x{img.shape[0]}",
                bev=f"{ipm.width}x{ipm.height}")
        rec.add(f"ipm_{method}_warp", float(np.median(t_warp)), "ms")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one seed, 15 frames, horizon only")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--frames", type=int, default=40, help="frames per simulated sequence")
    ap.add_argument("--methods", nargs="+", default=["horizon", "ground-flow", "fused"])
    ap.add_argument("--out", type=Path, default=None, help="keep (and reuse) the simulated sequences here")
    args = ap.parse_args(argv)
    seeds = args.seeds[:1] if args.quick else args.seeds
    n_frames = 15 if args.quick else args.frames
    methods = ["horizon"] if args.quick else args.methods
    work = args.out or Path(tempfile.mkdtemp(prefix="bench_calibration_"))
    roots = []
    for seed in seeds:
        roots.append(simulated(work / f"set-like-{seed}-{n_frames}", "set-like", seed, n_frames))
    rec = Recorder("calibration")
    where = f"set-like seeds {' '.join(map(str, seeds))}, {n_frames} frames each"
    for m in methods:
        r = run_method(roots, m)
        print(f"{m}: {r['frames']} frames, {r['with_estimate']} with an estimate, statuses {r['statuses']}")
        rec.add(f"{m}_pitch_err_median", r["pitch_med"], "deg", data=where, goal="< 0.5 deg")
        rec.add(f"{m}_pitch_err_p95", r["pitch_p95"], "deg")
        rec.add(f"{m}_roll_err_median", r["roll_med"], "deg", goal="< 0.5 deg")
        rec.add(f"{m}_roll_err_p95", r["roll_p95"], "deg")
        rec.add(f"{m}_ok_frames", 100.0 * r["ok"] / r["frames"], "%")  # type: ignore[operator]
        rec.add(f"{m}_roll_gate_agreement", 100.0 * r["gate_agree"], "%")  # type: ignore[operator]
        rec.add(f"{m}_ms_per_frame_median", r["ms_med"], "ms")
        rec.add(f"{m}_ms_per_frame_p95", r["ms_p95"], "ms")
        rec.add(f"{m}_cpu_ms_per_frame_median", r["cpu_ms_med"], "ms", note="process CPU time, all threads")
    bench_ipm(roots[0], rec)
    rec.finish()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
