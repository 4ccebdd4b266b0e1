"""The pipeline: the only code (with evaluate and the CLI) that wires the front end and the back end.

Offline (``smooth_sequence``):
  1. stream the frames once: calibration (roll, pitch) and odometry between consecutive frames;
  2. smooth GPS + odometry with the factor graph: a prior position, covariance and heading for
     every frame that is far better than raw GPS (the heading from the odometry, not the GPS track);
  3. stream the frames again: the visual front end registers each BEV against the aerial window
     cut around that prior, giving fixes with covariances (or the reason why not);
  4. smooth GPS + odometry + fixes: an estimate for every frame.
Online (``filter_sequence``): one causal pass; each frame's prior comes from the online
estimator's prediction, its fix enters the estimator before the frame's estimate is read.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from fusion import frames
from fusion.cache import StepCache, cache_key
from fusion.camera_height import OnlineHeight, height_report, measured_height, with_camera_height
from fusion.core.config import Config, config_to_yaml, load_config
from fusion.core.types import AbsoluteFix, Estimate, GpsFix, OdometryDelta
from fusion.frames import WARNED, read_frame, warn_once
from fusion.io.csvtable import atomic_write_text
from fusion.io.manifest import check_not_foreign, make_folder, start_run
from fusion.io.run import FrameStatus, write_fixes_csv, write_odometry_csv
from fusion.io.sequence import Sequence, load_sequence
from fusion.passes import localize_pass, pass_motion, resume_note, status_from_json, status_to_json
from fusion.plausible import check_track_on_orthophoto
from fusion.progress import progress_bar
from fusion.repeats import REPEATED, frozen_camera_findings, standstill_delta
from fusion.summary import RunSummary


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def resolve_config(preset: str | Path | None, overrides: dict[str, Any] | None) -> Config:
    return load_config(preset or "default", overrides)


def prepare_out(out: Path, cfg: Config) -> None:
    """The run folder and its config.yaml, without a manifest (``skyfix fuse``); the pipeline's
    commands use :func:`fusion.io.manifest.start_run`."""
    out = Path(out)
    make_folder(out)
    check_not_foreign(out)
    atomic_write_text(out / "config.yaml", config_to_yaml(cfg))


def heading_from_track(gps: list[GpsFix], t: float, span_s: float = 2.0) -> tuple[float, float]:
    """Heading (rad, CCW from east) of the GPS track around ``t`` and a sigma (rad); the sigma is
    large where the track moves little compared with its noise."""
    if len(gps) < 2:
        return 0.0, math.pi
    ts = np.array([g.t for g in gps])
    a = gps[int(np.clip(np.searchsorted(ts, t - span_s), 0, len(gps) - 1))]
    b = gps[int(np.clip(np.searchsorted(ts, t + span_s), 0, len(gps) - 1))]
    d = b.xy - a.xy
    dist = float(np.hypot(*d))
    if dist < 1e-6:
        return 0.0, math.pi
    # the cross-track error of the difference of two fixes, over the distance between them, plus 10 deg
    sigma = min(math.pi, math.atan2(math.hypot(a.sigma_m, b.sigma_m), dist) + math.radians(10))
    return math.atan2(d[1], d[0]), sigma


# ---------------------------------------------------------------------------------------------
# front end pieces (built lazily: heavy imports stay out of the CLI's start-up)
# ---------------------------------------------------------------------------------------------
class _FrontEnd:
    """Calibration, odometry and the visual localizer for one sequence."""

    def __init__(self, seq: Sequence, cfg: Config, *, debug_images: bool = False, localizer: Any = None) -> None:
        from frontend.calibration import make_calibrator
        from frontend.odometry import make_odometry

        self.seq = seq
        self.cfg = cfg
        self.calibrator = make_calibrator(cfg.calibration, seq.camera)
        self.odometry = make_odometry(cfg.odometry, seq.camera, ipm_cfg=cfg.ipm,
                                      lidar=seq.meta.lidar, has_lidar=seq.frames.lidar is not None,
                                      calibration=cfg.calibration)
        note = str(getattr(self.odometry, "note", "") or "")
        if note:  # an external pose file's frame, told from its motion
            warn_once(seq, note)
        # the ground-flow calibrator's features of each frame and their fit, which the ground odometry reuses
        self._flow: Any = getattr(self.calibrator, "flow", self.calibrator)
        if not hasattr(self._flow, "last_keypoints"):
            self._flow = None
        from frontend.localize import FrameLocalizer

        # ``localizer``: one made for this sequence at another height, whose orthophoto and its features are kept
        self.localizer = (localizer.with_height(seq.camera.height_m) if localizer is not None
                          else FrameLocalizer(cfg, seq.camera, seq.read_aerial(), debug_images=debug_images))
        self._prev_att: Any = None  # the last attitude with finite angles: the calibrator's temporal prior
        self._sigma_floor = float(np.deg2rad(cfg.calibration.attitude_sigma_floor_deg))  # for the odometry
        self.camera_height: dict[str, Any] | None = None  # what fusion.camera_height found
        from frontend.repeat import RepeatDetector

        self.repeat = RepeatDetector()  # frames that repeat the previous one: neither odometry nor a fix
        self._last_pushed: int | None = None  # the frame the odometry source holds
        self.timings_ms: dict[str, float] = {}  # of the last motion() call

    def read(self, i: int) -> tuple[np.ndarray | None, np.ndarray | None, str, Any]:
        """Row ``i``'s image, scan and read status (:func:`fusion.frames.read_frame`) and the calibrator's work on the
        image alone (``prepare``): nothing in it depends on another frame, so pass 1 runs it a few rows
        ahead in a thread (:func:`fusion.frames.prefetched`)."""
        img, scan, st = read_frame(self.seq, i)
        return img, scan, st, (self.calibrator.prepare(img) if img is not None else None)

    def track(self, row: tuple[np.ndarray | None, np.ndarray | None, str, Any]) -> tuple[Any, ...]:
        """:meth:`read`'s row with the calibrator's ``track`` of its image appended (None where the
        calibrator has no such stage or there is no image): the part of the attitude that depends on
        the previous frames only through the calibrator's own track. Rows must come in order; pass 1
        runs this a row ahead of :meth:`motion`, in its own thread."""
        img, _, _, prepared = row
        tracked = None
        if img is not None and hasattr(self.calibrator, "track"):
            tracked = self.calibrator.track(img, prepared)
        return (*row, tracked)

    def detect(self, row: tuple[Any, ...]) -> tuple[Any, ...]:
        """:meth:`track`'s row with the calibrator's ground features added (``detect_ground``): they
        depend on that row alone, so pass 1 runs this in a thread of its own, after :meth:`track`."""
        img, tracked = row[0], row[-1]
        if img is None or tracked is None or not hasattr(self.calibrator, "detect_ground"):
            return row
        return (*row[:-1], self.calibrator.detect_ground(img, tracked))

    def odometry_frame(self, i: int, image: np.ndarray | None, scan: np.ndarray | None, att: Any,
                       ground: Any = None, pair: Any = None) -> Any:
        """Row ``i``'s input to the odometry, with its attitude where known: the angles, and their sigmas
        floored at ``calibration.attitude_sigma_floor_deg`` (the smoothing keeps the calibrator's own)."""
        from frontend.attitude import floored_sigmas
        from frontend.odometry import OdometryFrame

        known = bool(np.isfinite(att.pitch_rad))
        return OdometryFrame(
            frame=int(self.seq.frames.frame[i]), t=float(self.seq.frames.t[i]), index=i, image=image, scan=scan,
            pitch_rad=att.pitch_rad if known else None, roll_rad=att.roll_rad if known else None,
            attitude_sigma_rad=floored_sigmas(att, self._sigma_floor) if known else None, ground=ground,
            ground_pair=pair)

    def motion(self, i: int, image: np.ndarray | None, scan: np.ndarray | None, status: str,
               prepared: Any = None, tracked: Any = None) -> tuple[Any, Any]:
        """Row ``i``'s attitude (NaN angles with ``status`` where there is no image) and the odometry
        from the previous frame pushed to the source (an OdometryResult, or None for the first).
        Rows come in order: each attitude is estimated with the last good one as its prior.
        ``prepared``, ``tracked``: the calibrator's ``prepare`` and ``track`` of ``image``, if computed
        ahead (:meth:`read`, :meth:`track`)."""
        from frontend.attitude import Attitude
        from frontend.odometry import OdometryResult

        t0 = time.perf_counter()
        ground = pair = None
        f = int(self.seq.frames.frame[i])
        if image is not None and self.repeat.repeats(image):
            # nothing new to see: not pushed, so the source's next pair spans the repeated frames
            self.timings_ms = {"calibration": 0.0, "odometry": 0.0}
            nan = float("nan")
            prev = self._last_pushed
            return (Attitude(nan, nan, nan, nan, REPEATED, "none"),
                    None if prev is None else OdometryResult(prev, f, REPEATED))
        if image is not None:
            kw = {"tracked": tracked} if tracked is not None else {}
            att = self.calibrator.estimate(image, prev=self._prev_att, prepared=prepared, **kw)
            if self._flow is not None:  # this frame's, taken so that they cannot serve another
                ground, self._flow.last_keypoints = self._flow.last_keypoints, None
                pair, self._flow.last_pair = self._flow.last_pair, None
        else:
            att = Attitude(float("nan"), float("nan"), float("nan"), float("nan"), status, "none")
        known = bool(np.isfinite(att.pitch_rad))
        if known:
            self._prev_att = att
        t1 = time.perf_counter()
        self._last_pushed = f
        res = self.odometry.push(self.odometry_frame(i, image, scan, att, ground, pair))
        self.timings_ms = {"calibration": 1e3 * (t1 - t0), "odometry": 1e3 * (time.perf_counter() - t1)}
        return att, res


# ---------------------------------------------------------------------------------------------
# the commands
# ---------------------------------------------------------------------------------------------
def _backend_smooth(seq: Sequence, gps: list[GpsFix], fixes: list[AbsoluteFix], deltas: list[OdometryDelta],
                    cfg: Config) -> list[Estimate]:
    return backend_solve(seq.frames.frame, seq.frames.t, gps, fixes, deltas, cfg)[0]


def backend_solve(frame_ids: np.ndarray, frame_t: np.ndarray, gps: list[GpsFix], fixes: list[AbsoluteFix],
                   deltas: list[OdometryDelta], cfg: Config) -> tuple[list[Estimate], Any]:
    """Batch smoothing and its integrity report (backend.integrity)."""
    from backend import BatchSmoother

    s = BatchSmoother(cfg.backend)
    s.build(frame_ids, frame_t, gps, fixes, deltas)
    est = s.optimize()
    return est, s.integrity(est, gps, fixes, deltas)


def localize_sequence(seq_path: Path, out: Path, *, preset: str | Path | None = None,
                      overrides: dict[str, Any] | None = None, debug_images: bool = False,
                      progress: bool = True) -> RunSummary:
    """Front end only: fixes.csv and odometry.csv (and config.yaml) in ``out``."""
    cfg = resolve_config(preset, overrides)
    return _run_offline(load_sequence(seq_path), cfg, Path(out), smooth_final=False, debug_images=debug_images,
                        progress=progress)


def smooth_sequence(seq_path: Path, out: Path, *, preset: str | Path | None = None,
                    overrides: dict[str, Any] | None = None, progress: bool = True,
                    debug_images: bool = False) -> RunSummary:
    """Offline: the whole pipeline with batch smoothing; writes the run folder."""
    cfg = resolve_config(preset, overrides)
    return _run_offline(load_sequence(seq_path), cfg, Path(out), smooth_final=True, debug_images=debug_images,
                        progress=progress)


def _run_offline(seq: Sequence, cfg: Config, out: Path, *, smooth_final: bool, debug_images: bool,
                 progress: bool) -> RunSummary:
    notes = check_track_on_orthophoto(seq)  # plausibility before any work or output
    run = start_run(out, cfg, seq, command=("smooth" if smooth_final else "localize")
                    + (" --debug-images" if debug_images else ""))
    WARNED.pop(str(seq.root), None)  # an interrupted run in this process may have left its warnings
    gps = seq.gps.fixes(cfg.gps)
    cache = StepCache(out / ".cache" / f"frontend-{cache_key(seq.root, cfg, 'offline')}.jsonl")
    try:
        fe, attitudes, deltas, frozen, statuses, timings = _front_end_passes(seq, cfg, out, gps, cache,
                                                                             debug_images, progress)
        write_fixes_csv(out / "fixes.csv", statuses)
        write_odometry_csv(out / "odometry.csv", deltas)
        summary = RunSummary(out, "smooth" if smooth_final else "localize", len(seq), statuses, deltas,
                             timings_s=timings, notes=run.notes + notes
                             + list(WARNED.pop(str(seq.root), []))[:5], camera_height=fe.camera_height)
        if smooth_final:
            _final_smoothing(seq, fe, cfg, out, gps, summary, attitudes, frozen, cache)
    finally:
        cache.close()
    summary.resumed_steps = cache.hits
    if cache.hits:
        summary.notes.append(resume_note(cache))
    if smooth_final:
        write_run_outputs(out, seq, summary, cfg)
    run.finish(resumed_steps=cache.hits, resumed_saved_s=round(cache.saved_s, 3))
    return summary


#: the most times the front end runs again at a measured camera height
HEIGHT_PASSES = 2


def _front_end_passes(seq: Sequence, cfg: Config, out: Path, gps: list[GpsFix], cache: StepCache,
                      debug_images: bool, progress: bool) -> tuple[Any, ...]:
    """The front end's passes (:func:`_front_end_once`), made again at the camera height the fixes measure
    where it differs from sequence.yaml's (fusion.camera_height): the front end, its attitudes, the deltas,
    the frozen-camera findings, the frames' statuses and the passes' timings."""
    fe, attitudes, deltas, frozen, statuses, timings = _front_end_once(seq, cfg, out, gps, cache, debug_images,
                                                                       progress, "")
    given, used = seq.camera.height_m, list[float]()
    est = measured_height(cfg, seq, statuses)
    t0 = time.perf_counter()
    # again at the measured height while it differs from the one used: at a wrong height the fixes are fewer
    # and the calibration's gates in metres move, so the pass at the new height may move it a little more
    while est is not None and est.significant(cfg.calibration.height_min_change) and len(used) < HEIGHT_PASSES:
        used.append(est.estimated_m)
        seq = with_camera_height(seq, est.estimated_m)
        fe, attitudes, deltas, frozen, statuses, _t = _front_end_once(seq, cfg, out, gps, cache, debug_images,
                                                                     progress, f"-h{len(used)}", fe.localizer)
        est = measured_height(cfg, seq, statuses)
    if used:
        timings["height_passes_s"] = time.perf_counter() - t0
        fe.camera_height, note = height_report(given, used, est)
        warn_once(seq, note)
    elif est is not None:
        fe.camera_height = est.as_dict(applied=False)
    return fe, attitudes, deltas, frozen, statuses, timings


def _front_end_once(seq: Sequence, cfg: Config, out: Path, gps: list[GpsFix], cache: StepCache,
                    debug_images: bool, progress: bool, suffix: str, localizer: Any = None) -> tuple[Any, ...]:
    """Pass 1 (attitude, odometry), the priors and pass 3 (visual fixes), cached under kinds ending in
    ``suffix``; ``localizer``: the previous pass's, for another height (:class:`_FrontEnd`)."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    fe = _FrontEnd(seq, cfg, debug_images=debug_images, localizer=localizer)
    attitudes, deltas = pass_motion(seq, fe, cache, progress=progress, kind="mot" + suffix)
    zero, frozen = frozen_camera_findings(seq, attitudes, gps, deltas)
    deltas = sorted(deltas + zero, key=lambda d: (d.frame_j, d.frame_i))
    timings["calibration+odometry_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # the windows are cut around GPS + odometry weighed by the receiver's accuracy, not the GPS model the
    # run measures (backend.gps_noise_from_run): with that, the priors' sigmas shrank to the GPS's white
    # noise and sim set-like seed 11's fixes fell from 0.16 to 0.25 m (offline median)
    prior_cfg = cfg.model_copy(update={"backend": cfg.backend.model_copy(update={"gps_noise_from_run": False})})
    priors = _backend_smooth(seq, gps, [], deltas, prior_cfg) if (gps or deltas) else None
    timings["prior_smoothing_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    debug_dir = out / "debug" if debug_images else None
    statuses = localize_pass(seq, fe, attitudes, priors, cache, progress=progress, debug_dir=debug_dir,
                             kind="fix" + suffix)
    timings["visual_fixes_s"] = time.perf_counter() - t0
    return fe, attitudes, deltas, frozen, statuses, timings


def _final_smoothing(seq: Sequence, fe: _FrontEnd, cfg: Config, out: Path, gps: list[GpsFix], summary: RunSummary,
                     attitudes: list[Any], frozen: Any, cache: StepCache) -> None:
    """The batch smoothing of GPS, odometry and fixes into ``summary``, with the re-check of the
    fixes the fused track contradicts (fixes.csv written again where it changed any)."""
    timings, statuses, deltas = summary.timings_s, summary.statuses, summary.odometry
    t0 = time.perf_counter()
    fixes = [s.fix for s in statuses if s.fix is not None]
    summary.estimates, summary.integrity = backend_solve(seq.frames.frame, seq.frames.t, gps, fixes, deltas, cfg)
    summary.integrity.add(frozen)
    timings["smoothing_s"] = time.perf_counter() - t0
    if cfg.registration.recheck_inconsistent and fixes:
        t0 = time.perf_counter()
        n_changed = _recheck_inconsistent(seq, fe, cfg, attitudes, statuses, summary.estimates, cache)
        if n_changed:
            fixes = [s.fix for s in statuses if s.fix is not None]
            summary.estimates, summary.integrity = backend_solve(seq.frames.frame, seq.frames.t, gps, fixes,
                                                                  deltas, cfg)
            summary.integrity.add(frozen)
            summary.notes.append(f"{n_changed} fixes inconsistent with the fused track were re-registered "
                                 "around it (or dropped)")
            write_fixes_csv(out / "fixes.csv", statuses)
        timings["recheck_s"] = time.perf_counter() - t0


def predict_prior(prev: Estimate | None, delta: OdometryDelta | None, gps: list[GpsFix], gi: int, t: float,
                  dt_s: float) -> Estimate | None:
    """A causal prior for frame time ``t``: the previous estimate moved by the odometry (its
    covariance propagated, plus a random-walk term over ``dt_s``); without odometry the previous
    estimate with a velocity-sized inflation; without a previous estimate the last GPS fix
    (``gps[gi - 1]``, time <= t). Frame -1: a prediction, not a frame's estimate."""
    if prev is None:
        if gi == 0:
            return None
        g = gps[gi - 1]
        s = g.sigma_m + 1.5 * max(0.0, t - g.t)
        return Estimate(-1, t, g.x, g.y, 0.0, np.diag([s * s, s * s, math.pi**2]))
    c, sn = math.cos(prev.yaw), math.sin(prev.yaw)
    P = np.asarray(prev.cov)
    if delta is None:
        q = (3.0 * dt_s) ** 2
        return Estimate(-1, t, prev.x, prev.y, prev.yaw, P + np.diag([q, q, math.radians(20) ** 2]))
    dx, dy = delta.dx, delta.dy
    x = prev.x + c * dx - sn * dy
    y = prev.y + sn * dx + c * dy
    J = np.array([[1.0, 0.0, -sn * dx - c * dy], [0.0, 1.0, c * dx - sn * dy], [0.0, 0.0, 1.0]])
    R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    cov = J @ P @ J.T + R @ np.asarray(delta.cov) @ R.T
    return Estimate(-1, t, x, y, float(prev.yaw + delta.dyaw), 0.5 * (cov + cov.T))


def make_online_estimator(cfg: Config) -> Any:
    """The causal estimator the config names (``online.estimator``: isam2 or ekf)."""
    from backend import EkfFilter, OnlineSmoother
    from backend.guard import GpsGuard

    inner = {"isam2": OnlineSmoother, "ekf": EkfFilter}[cfg.online.estimator](cfg.backend, cfg.online)
    return GpsGuard(inner, cfg.backend)


#: chi-square 2 dof, 99.9 %: a fix this far from the fused estimate (Mahalanobis, both covariances) is
#: more likely a wrong mode (dashes alias every ~9 m along a road) than noise
_CHI2_2_999 = 13.82


_CHI2_2_99 = 9.21
_AGREE_DRIFT_M = 0.3  # odometry drift allowed between two rejected fixes of one relocalization window


def _agree(rejected: list[tuple[int, AbsoluteFix, np.ndarray]]) -> bool:
    """Whether rejected fixes' offsets from their priors agree pairwise (chi-square 2 dof, 99 %, with
    both fixes' covariances and ``_AGREE_DRIFT_M`` of odometry drift between them): the same error of
    the estimate, not scattered wrong matches."""
    for a in range(len(rejected)):
        for b in range(a + 1, len(rejected)):
            _i, fa, da = rejected[a]
            _j, fb, db = rejected[b]
            r = da - db
            S = np.asarray(fa.cov) + np.asarray(fb.cov) + _AGREE_DRIFT_M**2 * np.eye(2)
            if float(r @ np.linalg.solve(S, r)) > _CHI2_2_99:
                return False
    return True


def _inconsistent(fix: AbsoluteFix, est: Estimate) -> bool:
    r = fix.xy - est.xy
    S = np.asarray(fix.cov) + np.asarray(est.cov)[:2, :2]
    return float(r @ np.linalg.solve(S, r)) > _CHI2_2_999


def _recheck_inconsistent(seq: Sequence, fe: _FrontEnd, cfg: Config, attitudes: list[Any],
                          statuses: list[FrameStatus], estimates: list[Estimate], cache: StepCache | None = None
                          ) -> int:
    """Offline only: a fix that the fused track (all the other fixes, GPS and odometry) contradicts
    is registered again with the fused estimate as its prior (covariance widened by
    ``registration.recheck_prior_sigma_m``). A re-registration that agrees with the track replaces
    the fix; one that does not is dropped (status ``inconsistent``). Frames without a fix are not
    re-tried, so this can correct or remove fixes but never creates one where the front end found
    none. Returns the number of fixes changed. ``statuses`` is updated in place. ``cache``: the run's
    StepCache, whose ``recheck`` entries (each with the prior it was registered around) are reused."""
    by_frame = {int(e.frame): e for e in estimates}
    changed = 0
    widen = cfg.registration.recheck_prior_sigma_m ** 2
    for k, st in enumerate(statuses):
        e = by_frame.get(int(st.frame))
        if st.fix is None or e is None or not _inconsistent(st.fix, e):
            continue
        cov = np.array(e.cov, dtype=np.float64)
        cov[:2, :2] += widen * np.eye(2)
        prior = Estimate(e.frame, e.t, e.x, e.y, e.yaw, cov)
        c = cache.get("recheck", int(st.frame)) if cache is not None else None
        if c is not None and c.get("prior") == [e.x, e.y]:
            new = status_from_json(int(st.frame), c)
        else:
            t0 = time.perf_counter()
            new = frames.localize_one(seq, fe, k, attitudes[k], prior, None)[0]
            if cache is not None:
                cache.put("recheck", int(st.frame), {**status_to_json(new), "prior": [e.x, e.y]},
                          1e3 * (time.perf_counter() - t0))
        if new.fix is not None and not _inconsistent(new.fix, e):
            statuses[k] = new
        else:
            statuses[k] = FrameStatus(st.frame, st.t, "inconsistent", None, st.aerial_cover)
        changed += 1
    return changed


def online_frontend_config(cfg: Config) -> Config:
    """The front end's config in causal mode: the dense matcher's prior floor raised to
    ``online.dense_prior_floor_m`` (the causal prior can be off by more than it claims)."""
    floor = max(cfg.matcher.dense_prior_floor_m, cfg.online.dense_prior_floor_m)
    return cfg.model_copy(update={"matcher": cfg.matcher.model_copy(update={"dense_prior_floor_m": floor})})


def filter_sequence(seq_path: Path, out: Path, *, preset: str | Path | None = None,
                    overrides: dict[str, Any] | None = None, progress: bool = True) -> RunSummary:
    """Online: one causal pass; each frame's estimate uses only what arrived up to its time.

    Per frame: GPS fixes up to its time enter the estimator; calibration and odometry run; the
    prior (the previous estimate moved by the odometry) cuts the aerial window; a visual fix, if
    any, enters; the frame's estimate is read. Latency is the wall time of all of that."""

    cfg = resolve_config(preset, overrides)
    seq = load_sequence(seq_path)
    seen = check_track_on_orthophoto(seq)
    out = Path(out)
    run = start_run(out, cfg, seq, command="filter")
    run.notes.extend(seen)
    gps = seq.gps.fixes(cfg.gps)
    fe = _FrontEnd(seq, online_frontend_config(cfg))
    est = make_online_estimator(cfg)
    gi = 0
    statuses: list[FrameStatus] = []
    deltas: list[OdometryDelta] = []
    estimates: list[Estimate] = []
    latency = np.zeros(len(seq))
    prev_est: Estimate | None = None
    rejected: list[tuple[int, AbsoluteFix, np.ndarray]] = []  # far-from-prior candidates: row, fix, offset
    n_reloc = 0
    attitudes: list[Any] = []
    ref_row = 0  # the last row that did not repeat its predecessor
    height = OnlineHeight(cfg, seq.camera.height_m)
    with progress_bar("online", len(seq), enabled=None if progress else False) as advance:
        for i in range(len(seq)):
            f, t = int(seq.frames.frame[i]), float(seq.frames.t[i])
            img, scan, st = read_frame(seq, i)
            t_start = time.perf_counter()
            while gi < len(gps) and gps[gi].t <= t:
                est.add_gps(gps[gi])
                gi += 1
            att, res = fe.motion(i, img, scan, st)
            delta = height.delta(res.delta if (res is not None and res.ok) else None)
            attitudes.append(att)
            if att.status == REPEATED and i > 0:  # zero motion at a standstill (causal GPS), else none
                delta = standstill_delta(seq, gps[:gi], ref_row, i, int(seq.frames.frame[i - 1]))
            else:
                ref_row = i
            if delta is not None:
                deltas.append(delta)
            dt = t - float(seq.frames.t[i - 1]) if i else 0.0
            prior = predict_prior(prev_est, delta, gps, gi, t, dt)
            fs, cand = frames.localize_one(seq, fe, i, att, prior, None, image=img)
            if fs.fix is not None:
                est.add_fix(fs.fix)
                rejected.clear()
                height.observe(f, fs.fix, fe)
            e = est.add_frame(f, t, delta)
            if cand is not None and prior is not None and hasattr(est, "relocalize"):
                rejected = [(k, c, d) for k, c, d in rejected if i - k <= cfg.online.relocalize_window] + \
                    [(i, cand, cand.xy - prior.xy)]
                if 0 < cfg.online.relocalize_after <= len(rejected) and _agree(rejected):
                    # the gate rejected several fixes in a row that agree with each other: the estimate,
                    # not they, is the likelier to be off (an aliased lock-in); the history is solved again
                    n_reloc += est.relocalize([c for _k, c, _d in rejected]) > 0
                    rejected = []
                    e = est.estimate(f)
            latency[i] = time.perf_counter() - t_start
            prev_est = e
            statuses.append(fs)
            estimates.append(e)
            advance(1)
    notes = [f"re-solved the history {n_reloc} time(s) on agreeing rejected fixes"] if n_reloc else []
    return _finish_online(seq, cfg, out, run, gps, statuses, deltas, estimates, attitudes, latency, height, notes)


def _finish_online(seq: Sequence, cfg: Config, out: Path, run: Any, gps: list[GpsFix], statuses: list[FrameStatus],
                   deltas: list[OdometryDelta], estimates: list[Estimate], attitudes: list[Any], latency: np.ndarray,
                   height: OnlineHeight, notes: list[str]) -> RunSummary:
    """The online run's files, summary and integrity report."""
    write_fixes_csv(out / "fixes.csv", statuses)
    write_odometry_csv(out / "odometry.csv", deltas)
    h_json, h_note = height.result()
    summary = RunSummary(out, f"filter ({cfg.online.estimator})", len(seq), statuses, deltas, estimates,
                         latency_s=latency, notes=run.notes + list(WARNED.pop(str(seq.root), []))[:5] + notes
                         + ([h_note] if h_note else []), camera_height=h_json)
    summary.integrity = causal_integrity(seq.frames.frame, seq.frames.t, estimates, gps,
                                      [s.fix for s in statuses if s.fix is not None], deltas, cfg)
    _zero, frozen = frozen_camera_findings(seq, attitudes, gps, deltas)
    summary.integrity.add(frozen)
    write_run_outputs(out, seq, summary, cfg)
    atomic_write_text(out / "latency.csv", "frame,latency_ms\n" + "".join(
        f"{int(f)},{1e3 * v:.4f}\n" for f, v in zip(seq.frames.frame, latency, strict=True)))
    run.finish()
    return summary


def causal_integrity(frame_ids: np.ndarray, frame_t: np.ndarray, estimates: list[Estimate], gps: list[GpsFix],
                  fixes: list[AbsoluteFix], deltas: list[OdometryDelta], cfg: Config) -> Any:
    """The integrity report of a causal run's estimates (the screen run over its inputs afterwards)."""
    from backend.batch import integrity_of

    return integrity_of(frame_ids, frame_t, estimates, gps, fixes, deltas, cfg.backend)


def write_run_outputs(out: Path, seq: Any, summary: RunSummary, cfg: Config) -> None:
    """A run's trajectory files and, with a reference, metrics.json, report.md and the plots (else the
    integrity report), the run's notes in both. ``seq``: the loaded :class:`Sequence`, or anything with
    its ``root``, ``meta.name``, ``frames``, ``gps``, ``working``, ``reference`` and ``aerial_path``
    (``skyfix fuse`` builds one from its files)."""
    from fusion.io.trajectory import write_run_trajectory

    write_run_trajectory(out, summary.estimates, seq.working)
    if seq.reference is not None:
        from fusion.report import evaluate_run

        summary.metrics = evaluate_run(out, seq, summary, cfg)
    elif summary.integrity is not None:
        from fusion.report import write_integrity_report

        write_integrity_report(out, summary, title=f"skyfix {summary.mode}: {seq.meta.name or seq.root.name}")
