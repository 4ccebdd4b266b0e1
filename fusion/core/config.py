"""The configuration schema: defaults live here; YAML presets in ``configs/`` only override them.

Every section forbids unknown keys, so a typo is an error that names it. Angles are degrees at
this edge (``*_deg``) and become radians in the code that reads them. Each stage is built from its
own section (``SiftMatcher(cfg.matcher)``...).
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fusion.core.errors import ConfigError
from fusion.core.messages import pydantic_message
from fusion.core.yamlload import load_yaml, yaml_problem


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class GpsConfig(Section):
    """How GNSS fixes are weighed. ``sigma_m`` is used where a fix has no ``sigma_h`` or
    ``use_reported_sigma`` is false; reported sigmas are clipped to [min_sigma_m, max_sigma_m]."""

    sigma_m: float = Field(3.0, gt=0)
    use_reported_sigma: bool = True
    min_sigma_m: float = Field(1.0, gt=0)
    max_sigma_m: float = Field(30.0, gt=0)


class CalibrationConfig(Section):
    """Roll and pitch per frame (frontend/calibration.py). ``method``: ``fixed`` (the values below,
    else sequence.yaml's camera.pitch_deg/roll_deg), ``horizon`` (a Manhattan-world fit of the
    vanishing points of line segments: road-parallel, road-transverse and vertical lines; the ground's
    vanishing line is the horizon), ``ground-flow`` (the ground plane's normal from its homography
    between consecutive frames: SIFT matches below the horizon, ``flow_ransac_px`` MAGSAC threshold,
    at least ``flow_min_inliers``, a baseline of at least ``flow_min_baseline`` camera heights,
    ``flow_bootstrap`` resamples for the uncertainty; with ``flow_bev`` the features are matched on
    ``flow_bev_*`` metric BEVs of the frames for the prior attitude), ``fused`` (both on every frame, averaged where they
    agree within 3 sigma + ``fuse_slack_deg``; with ``flow_prior_from_horizon`` the ground-flow BEV is
    drawn for this frame's horizon fit rather than the previous frame's estimate: the same features
    then serve the ``ground`` odometry, whose yaw error on sim set-like seed 11 fell from 0.30 to
    0.17 deg rms with it, and pitch p95 on seeds 11-13 was 0.31 deg against 0.37; the fused
    calibrator searches the horizon around the horizon's own last fit, so that pass 1 runs both
    a frame ahead of the fusion, in a thread), ``auto`` (fixed where the config or the sequence gives
    the pitch, else fused). Frames with |roll| > ``max_abs_roll_deg`` get status ``roll-gate``.

    Horizon search: pitch in [``min_pitch_deg``, ``max_pitch_deg``], |roll| <= ``max_search_roll_deg``;
    segments shorter than ``min_segment_frac`` of the image diagonal are ignored, images wider than
    ``max_width_px`` are downscaled first (for the line segments, to at most ``lines_max_width_px``:
    the detector's cost grows with the pixels); a segment supports a vanishing point when its direction is
    within ``inlier_deg``; up to ``road_directions`` horizontal direction pairs (roads, junctions,
    buildings at other angles) share the horizon with the vertical; with the previous frame's estimate
    the search narrows to +-``prior_window_deg`` of pitch (1.5 times that of roll) around it; when that
    fit fails or keeps fewer than ``stale_inlier_ratio`` of the previous frame's inliers, the full
    search runs too (a stale prior must not lock the search).

    Temporal smoothing (``smooth``) is a causal scalar Kalman step per angle against the previous
    frame's estimate, with the per-frame process noise ``pitch_process_deg`` and ``roll_process_deg``
    (pitch drifts slowly, roll jitters). ``min_sigma_deg`` floors each measurement's sigmas inside the
    smoothing; ``attitude_sigma_floor_deg`` floors the sigmas the odometry takes (VO's scale, the ground
    odometry's plane): a frame's attitude is rarely better than 0.2 deg, whatever the fit's covariance
    says, but the same floor inside the smoothing or on the visual fix's covariance cost the online mode
    (docs/tuning.md, "Honest attitude sigmas for the odometry"). ``inlier_deg`` 0.5 was chosen on sim set-like seeds 1-6 (1.0 and 1.5 gave
    larger errors; seeds 4-6 are the hold-out of bench_calibration). A fit with fewer than
    ``min_vertical_segments`` vertical inliers has its sigmas multiplied by up to
    1 + ``few_verticals_inflation`` (linearly, x3 at none)."""

    method: Literal["fixed", "horizon", "ground-flow", "fused", "auto"] = "auto"
    pitch_deg: float | None = None
    roll_deg: float | None = None
    fixed_sigma_deg: float = Field(0.5, gt=0)
    # the report gated at 4 deg because its IPM ignored roll; the pinhole IPM here projects with the
    # frame's roll, so the gate only guards the calibration's search range (+-15 deg). Whole pipeline,
    # set-like seeds 11-13 (478 frames): 4 -> 10 deg, fixes 58.6 -> 67.8 %, fix error median 0.21 m
    # and p95 0.97 m either way, 0 % over 3 m
    max_abs_roll_deg: float = Field(10.0, gt=0)
    # the camera's height from the registrations' scale against the orthophoto (fusion/camera_height.py): each
    # fix's BEV scale is measured; a pooled height off sequence.yaml's by more than height_min_change (relative)
    # and 3 of its sigmas replaces it (offline: the front end runs again). 10 % off put the fixes 1-1.5 m ahead
    # of or behind the camera; at the true height the estimate is within 1.3 % (docs/tuning.md)
    estimate_height: bool = True
    height_min_change: float = Field(0.025, ge=0)
    min_pitch_deg: float = Field(-20.0, ge=-60, le=60)
    max_pitch_deg: float = Field(40.0, ge=-60, le=80)
    max_search_roll_deg: float = Field(15.0, gt=0, le=45)
    max_width_px: int = Field(960, ge=64)
    # line segments at 640 px: LSD 40 -> 21 ms CPU per frame; with flow_bev_far_m 13 (instead of 16:
    # the far rows are stretched, 0.1-0.27 m per image pixel, and few features come from there) the
    # calibrator's CPU per frame on sim set-like 11-13 was 174-187 -> 139 ms, pitch p95 0.30 -> 0.32 deg,
    # roll p95 0.27 -> 0.24, offline p95 0.61 -> 0.57 m (hold-out 14+15: 1.04 -> 1.14 m)
    lines_max_width_px: int = Field(640, ge=64)
    min_segment_frac: float = Field(0.03, gt=0, lt=1)
    inlier_deg: float = Field(0.5, gt=0, le=10)
    min_segments: int = Field(8, ge=3)
    min_sigma_deg: float = Field(0.1, gt=0)
    attitude_sigma_floor_deg: float = Field(0.2, ge=0)
    road_directions: int = Field(2, ge=1, le=4)
    prior_window_deg: float = Field(6.0, gt=0)
    stale_inlier_ratio: float = Field(0.75, ge=0, le=1)
    smooth: bool = True
    pitch_process_deg: float = Field(0.5, gt=0)
    roll_process_deg: float = Field(2.0, gt=0)
    # 1000 strongest: sim set-like 11-13 calibrator CPU 142 -> 127 ms/frame (the ratio matching is
    # quadratic in it), pitch p95 0.32 -> 0.31 deg, roll 0.24 -> 0.24
    flow_features: int = Field(1000, ge=50)
    # SIFT's doubled octave described on the image's own resolution (frontend/sift_features.py): sim
    # set-like 11-13 calibrator CPU 150 -> 132 ms/frame, pitch p95 0.309 -> 0.316 deg
    flow_base_descriptors: bool = True
    flow_ransac_px: float = Field(3.0, gt=0)
    flow_min_inliers: int = Field(20, ge=8)
    flow_bootstrap: int = Field(16, ge=0)
    flow_min_baseline: float = Field(0.3, gt=0)
    flow_bev: bool = True
    flow_bev_gsd_m: float = Field(0.04, gt=0)
    flow_bev_near_m: float = Field(2.5, ge=0)
    flow_bev_far_m: float = Field(13.0, gt=0)
    flow_bev_half_width_m: float = Field(7.0, gt=0)
    flow_prior_from_horizon: bool = True
    fuse_slack_deg: float = Field(0.3, ge=0)
    min_vertical_segments: int = Field(10, ge=0)
    few_verticals_inflation: float = Field(2.0, ge=0)

    @model_validator(mode="after")
    def _pitch_range(self) -> CalibrationConfig:
        if self.max_pitch_deg <= self.min_pitch_deg:
            raise ValueError(f"calibration.max_pitch_deg ({self.max_pitch_deg}) must exceed "
                             f"calibration.min_pitch_deg ({self.min_pitch_deg})")
        return self


class IpmConfig(Section):
    """The metric bird's-eye view: ``gsd_m`` metres per BEV pixel, the ground region ahead of the
    camera from ``near_m`` to ``far_m`` and ``half_width_m`` to each side."""

    method: Literal["pinhole", "report"] = "pinhole"
    gsd_m: float = Field(0.10, gt=0)
    near_m: float = Field(2.0, ge=0)
    far_m: float = Field(22.0, gt=0)
    half_width_m: float = Field(10.0, gt=0)
    # the visual localizer's BEV reaches further than the odometry's: a deeper view sees more than one
    # dash period (9 m) and more non-repeating structure (measured on set-like: fewer aliased fixes)
    localize_far_m: float | None = Field(30.0, gt=0)
    # ... and no further than where one image row covers this many BEV cells along the view (the camera's own
    # sampling: (d^2 + h^2) / (f_y h) metres per row at distance d); None: localize_far_m alone. Off by
    # default: 7 helped the car regimes and cost set-like a little on sharp simulated frames (docs/tuning.md)
    localize_max_footprint: float | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _range(self) -> IpmConfig:
        if self.far_m <= self.near_m:
            raise ValueError(f"ipm.far_m ({self.far_m}) must exceed ipm.near_m ({self.near_m})")
        if self.localize_far_m is not None and self.localize_far_m <= self.near_m:
            raise ValueError(f"ipm.localize_far_m ({self.localize_far_m}) must exceed ipm.near_m ({self.near_m})")
        return self


class AerialConfig(Section):
    """The aerial window around the prior. ``policy``: ``prior`` (continuous heading, size from the
    prior's uncertainty) or ``report`` (rotate by the nearest multiple of 90 deg, three windows
    ahead of the GPS point, as the report did)."""

    policy: Literal["prior", "report"] = "prior"
    sigma_k: float = Field(3.0, gt=0)
    min_margin_m: float = Field(5.0, ge=0)
    max_margin_m: float = Field(40.0, gt=0)
    max_heading_search_deg: float = Field(30.0, ge=0, le=90)
    # least share of the BEV's ground on covered orthophoto (not nodata, not past its edge) at a searched
    # placement, else no-aerial. Fixes on tiles ending 3 m beside the road / a 15-m strip / a cut 3 m right
    # of the road (set-like, docs/tuning.md): 0.5 gave 65 / 159 / 164, 0.25 gives 94 / 169 / 169
    min_valid_fraction: float = Field(0.25, ge=0, le=1)


class MatcherConfig(Section):
    """Which matcher registers the BEV against the aerial window (see frontend.matchers.MATCHERS)."""

    # dense by measurement (bench_frontend, set-like seeds 0-2): fix rate 51 % vs 0.5 % (sift), 0 % (xfeat)
    name: str = "dense"
    model_path: Path | None = None
    max_keypoints: int = Field(2000, gt=0)
    ratio: float = Field(0.8, gt=0, le=1)
    threads: int = Field(2, ge=1)
    cache_aerial_features: bool = True  # keypoints of the whole orthophoto computed once
    sift_contrast: float = Field(0.02, gt=0)
    # dense: masked NCC of doubled-angle gradient images, rotation search, coarse to fine
    dense_coarse_factor: int = Field(4, ge=1, le=8)
    dense_coarse_step_deg: float = Field(2.0, gt=0)
    dense_fine_step_deg: float = Field(0.5, gt=0)
    dense_noise_k: float = Field(2.0, gt=0)  # edge-strength softness, in median gradient magnitudes
    dense_exclusion_m: float = Field(1.5, gt=0)  # radius around the peak excluded for the second peak
    dense_spread_tau: float = Field(0.03, gt=0)  # NCC drop that weighs a secondary peak by 1/e
    dense_cov_scale: float = Field(1.0, gt=0)  # multiplies the curvature covariance
    # NCC denominator: the window's energy under the BEV (local) or its mean energy (global: aerial-only
    # clutter such as parked cars does not lower the score of the true position)
    dense_norm: Literal["local", "global"] = "global"
    dense_kappa: float = Field(50.0, gt=0)  # log-likelihood per unit of NCC (set-like: 100+ overconfident)
    dense_use_prior: bool = True  # the prior (position, heading) chooses among near-equal modes
    # added (as sigma, per axis) to the prior's position covariance where it weighs modes: the prior can
    # be off by more than it says (odometry through a gap), and must not pick an aliased dash for it
    dense_prior_floor_m: float = Field(0.0, ge=0)
    dense_refine: Literal["ecc", "ncc"] = "ecc"  # sub-pixel refinement after the coarse search
    dense_ecc_iters: int = Field(50, ge=1)


class RegistrationConfig(Section):
    """Robust BEV -> aerial fit and the gates that reject weak fits."""

    model: Literal["similarity", "homography"] = "similarity"
    method: Literal["magsac", "ransac"] = "magsac"
    reproj_px: float = Field(3.0, gt=0)
    min_inliers: int = Field(12, ge=3)
    min_inlier_ratio: float = Field(0.25, ge=0, le=1)
    max_scale_dev: float = Field(0.15, ge=0)
    max_prior_sigma: float = Field(4.0, gt=0)
    min_sigma_m: float = Field(0.10, gt=0)  # set-like: median fix error 0.13 m (Rayleigh sigma ~0.11 m)
    min_matches: int = Field(8, ge=2)
    max_iters: int = Field(5000, ge=10)
    confidence: float = Field(0.999, gt=0, lt=1)
    # dense matcher gates
    min_score: float = Field(0.25, ge=-1, le=1)  # peak NCC
    min_peak_ratio: float = Field(1.0, ge=1)  # best peak / best peak elsewhere
    max_alias_prob: float = Field(0.1, ge=0, le=1)  # posterior mass of the other modes (dense)
    max_fix_sigma_m: float = Field(2.0, gt=0)  # a fix less certain than this is not worth emitting
    # offline: a fix the fused track contradicts (chi-square 99.9 %) is registered again around the fused
    # estimate, its covariance widened by this sigma; kept if it then agrees, else dropped
    recheck_inconsistent: bool = True
    recheck_prior_sigma_m: float = Field(0.5, gt=0)


class OdometryConfig(Section):
    """Relative motion between frames (frontend.odometry.ODOMETRY). ``source``: ``ground`` (homography
    of the road's features between consecutive frames, metric from the camera height), ``bev`` (rigid
    fit of consecutive metric BEVs), ``vo`` (monocular essential matrix, scale from the camera height),
    ``kiss-icp`` (LiDAR), ``external`` (a TUM/KITTI pose file at ``external_path``), ``auto``
    (kiss-icp where the sequence has LiDAR, else ``camera_primary`` with the other camera sources as
    per-pair fallbacks) or ``none``.

    Covariance floor of every source, added to the fit's own covariance: sigma of dx, dy is
    ``max(min_sigma_m, sigma_frac * step_m)``; sigma of dyaw is ``sigma_yaw_deg``, plus
    ``sigma_yaw_deg_per_m * step_m``; each source's covariance is then scaled by its ``sigma_scale``
    factors (measured per source on the simulator's regimes). Floor defaults from the per-pair RMS
    errors measured on the simulator (benchmarks/bench_odometry.py): vo 0.06 m / 0.05 deg and bev 0.1 m / 0.12 deg on 2.6 m steps
    (set-like), camera about 0.035 m / 0.12 deg on 0.26 m steps (dense), kiss-icp 0.01 m / 0.01 deg
    on 0.5 m steps (lidar: the floor is conservative there).
    """

    source: Literal["auto", "ground", "bev", "vo", "kiss-icp", "external", "none"] = "auto"
    external_path: Path | None = None
    voxel_size_m: float = Field(1.0, gt=0)
    max_range_m: float = Field(80.0, gt=0)
    min_range_m: float = Field(1.0, ge=0)
    sigma_frac: float = Field(0.03, gt=0)
    sigma_yaw_deg: float = Field(0.1, gt=0)
    # --- shared by all sources ---
    min_sigma_m: float = Field(0.03, gt=0)
    sigma_yaw_deg_per_m: float = Field(0.02, ge=0)
    # per source: factors on the sigma of (dx along the motion, dy across it, dyaw), so that the pairs'
    # errors normalised by their sigmas have an rms near 1 on every simulator regime (docs/tuning.md,
    # "Odometry sigmas per source"); a source not named keeps its own covariance
    sigma_scale: dict[str, tuple[float, float, float]] = Field(default_factory=lambda: {
        "ground": (0.7, 0.7, 1.0), "vo": (2.4, 1.0, 1.0), "vo-cv": (1.0, 1.0, 3.0), "bev-dense": (2.0, 1.0, 1.2),
        "bev": (3.0, 7.0, 6.0)})
    max_speed_mps: float = Field(70.0, gt=0)
    # --- camera odometry (bev, vo) ---
    features: Literal["sift", "orb"] = "sift"
    max_features: int = Field(1500, gt=0)
    ratio: float = Field(0.8, gt=0, le=1)
    min_inliers: int = Field(15, ge=4)
    bev_ransac_m: float = Field(0.15, gt=0)
    bev_max_scale_dev: float = Field(0.05, ge=0)
    bev_dense_refine: bool = True
    bev_dense_fallback: bool = True
    bev_min_ecc: float = Field(0.6, ge=-1, le=1)
    bev_refine_min_ecc: float = Field(0.93, ge=-1, le=1)
    # the dense fallback aligns only the ground within this distance of the path (None: the whole BEV)
    bev_max_lateral_m: float | None = Field(5.0, gt=0)
    vo_ransac_px: float = Field(1.0, gt=0)
    vo_max_ground_m: float = Field(30.0, gt=0)
    vo_min_ground: int = Field(4, ge=3)
    # VO finds its features on the image reduced to at most this width (a fallback source, but SIFT on
    # a 1080p frame took 4x the time of 960 px, ~0.4 s); keypoints are mapped back to the camera's pixels
    vo_max_width_px: int = Field(960, ge=64)
    vo_cv_scale: bool = True
    # constant-speed step length: errors measured on set-like seeds 11-13 (26 pairs): median 6 % of
    # the step; with 0.3 the pairs' normalised errors had rms 0.33 along and 0.61 across the motion
    vo_cv_sigma_frac: float = Field(0.15, gt=0)
    # the speed's own uncertainty grows by this much a second since it was measured (a car that brakes
    # behind a run of unscaled pairs; 10 m/s to a stop in 4 s on car-canyon seed 3 took the online track
    # 15 m off), and a speed older than vo_cv_max_age_s gives no step at all
    vo_cv_accel_mps2: float = Field(1.0, ge=0)
    vo_cv_max_age_s: float = Field(8.0, gt=0)
    # constant-speed steps whose direction is further than this from the arc of the measured rotation
    # take the arc's (None: never). Always taking the arc cut the lateral error tail (set-like seeds
    # 11-13, 18 pairs: p90 0.60 -> 0.25 m) but raised the drift where the camera's heading is not the
    # direction of travel (a head, a crabbing vehicle): sim seed 2, 1.12 -> 1.40 %
    vo_cv_arc_deg: float | None = Field(10.0, gt=0)
    vo_cv_sigma_yaw_deg: float = Field(2.0, gt=0)
    # VO scale only from points this close to the path (m, left/right): the near road surface; points
    # farther out (parked cars, poles, facades) biased the scale by up to 26 % on the simulator
    vo_max_lateral_m: float | None = Field(5.0, gt=0)
    # auto: the other camera sources register the pairs the primary cannot (in the order ground, vo, bev)
    vo_fallback: bool = True
    camera_primary: Literal["ground", "vo", "bev"] = "ground"
    # ground: a homography whose inliers are fewer than this share of its matches is not trusted
    ground_min_inlier_ratio: float = Field(0.25, ge=0, le=1)
    ground_bootstrap: int = Field(16, ge=0)
    # ground: the step from the homography's own decomposition (which estimates the plane too), from PnP
    # on the plane the frame's attitude gives (plane), or whichever of the two has the smaller position
    # covariance (auto); the attitude's sigma where the calibrator gives none (degrees; VO's scale too)
    ground_solver: Literal["auto", "homography", "plane"] = "auto"
    ground_attitude_sigma_deg: float = Field(0.3, gt=0)
    # --- kiss-icp ---
    deskew: bool = False
    threads: int = Field(2, ge=1)
    max_icp_iterations: int = Field(500, ge=1)
    min_points: int = Field(200, ge=10)
    lidar_ground_clearance_m: float | None = Field(0.3, ge=0)
    # --- external trajectories ---
    external_format: Literal["auto", "tum", "kitti"] = "auto"
    # the frame the pose file's poses are in; auto: told from the motion (KITTI files: camera unless it says body)
    external_frame: Literal["auto", "body", "camera"] = "auto"
    # a given frame that the motion confidently contradicts is replaced by the motion's, with a note; strict:
    # use it as given
    external_frame_strict: bool = False
    external_scale: float = Field(1.0, gt=0)
    external_max_gap_s: float = Field(0.5, gt=0)

    @model_validator(mode="after")
    def _ranges(self) -> OdometryConfig:
        if self.max_range_m <= self.min_range_m:
            raise ValueError(f"odometry.max_range_m ({self.max_range_m}) must exceed odometry.min_range_m "
                             f"({self.min_range_m})")
        if self.source == "external" and self.external_path is None:
            raise ValueError("odometry.source 'external' needs odometry.external_path")
        for src, f in self.sigma_scale.items():
            if not all(math.isfinite(v) and v > 0 for v in f):
                raise ValueError(f"odometry.sigma_scale.{src} must be three positive factors (dx, dy, dyaw), got {list(f)}")
        return self


class BackendConfig(Section):
    """The factor graph: robust kernels, the GPS bias model, and the optimiser.

    GPS: ``gps_bias`` adds a first-order Gauss-Markov bias (per-axis sigma ``gps_bias_sigma_m``, time
    constant ``gps_bias_tau_s``), one bias state per ``gps_bias_step_s`` of GPS time. The white part of a
    fix's noise is ``gps_white_sigma_m`` when set, else ``max(sqrt(sigma^2 - bias_sigma^2), 0.3 sigma)``
    from the fix's own ``sigma_m``. A fix within ``gps_time_tol_s`` of a frame is applied to that frame;
    any other fix to a node at its own time, tied to the nearer neighbouring frame by the odometry.
    Visual fixes: the batch solve runs Huber first (convex), then ``fix_kernel`` only when most fixes
    disagree with that solution, then refits with the
    fixes whose Mahalanobis residual is below ``fix_gate_sigma`` (Gaussian) when ``refit_inliers``; an
    inlier needs another inlier within ``fix_support_s`` (0: no such rule), since wrong fixes disagree
    with each other while good ones agree along the odometry. Fix errors are correlated in time,
    ``rho(lag) = fix_error_corr * exp(-lag / fix_error_corr_tau_s)``, so a run of fixes is worth what
    its correlated errors allow, not n independent fixes: batch, the marginals come from the graph with
    each fix's covariance scaled by ``1 + sum of rho`` over all the other fixes (the variance of the mean
    of correlated errors; at 10 Hz that is many neighbours) while the solution keeps each fix's own
    covariance; online, where iSAM2 and the EKF cannot keep the two apart, each fix enters with its
    covariance scaled by the AR(1) factor (1 + rho) / (1 - rho) to the previous fix.
    Frame pairs without odometry move as the GPS's velocity says (``gps_motion_prior``,
    backend.motion_prior), or where the GPS cannot say get a zero-motion prior of ``no_odometry_sigma_m`` /
    ``no_odometry_sigma_yaw_deg``; the first frame a weak heading prior of ``heading_prior_sigma_deg``.
    """

    gps_bias: bool = True
    gps_bias_sigma_m: float = Field(3.0, gt=0)
    gps_bias_tau_s: float = Field(60.0, gt=0)
    gps_bias_step_s: float = Field(5.0, gt=0)
    gps_white_sigma_m: float | None = Field(None, gt=0)
    gps_time_tol_s: float = Field(0.005, ge=0)
    gps_kernel: Literal["gaussian", "huber", "cauchy"] = "huber"
    fix_kernel: Literal["gaussian", "huber", "cauchy"] = "cauchy"
    kernel_k: float = Field(1.345, gt=0)
    refit_inliers: bool = True
    fix_gate_sigma: float = Field(3.5, gt=0)
    fix_support_s: float = Field(15.0, ge=0)
    # errors of visual fixes close in time are correlated (the same calibration error, the same patch of
    # orthophoto): set-like seeds 11 (two lengths), 0.36 at lags under 1.5 s, 0.21 at 1.5-3 s, 0.1 at 3-6 s
    fix_error_corr: float = Field(0.5, ge=0, lt=1)
    fix_error_corr_tau_s: float = Field(2.5, gt=0)
    no_odometry_sigma_m: float = Field(5.0, gt=0)
    # batch: the sigma (m/s^2) of consecutive frames' change of velocity (backend.graph.AccelSpec, Huber),
    # on frames between two visual fixes at most accel_fix_window_s apart, or None for none. A vehicle
    # cannot speed up and brake by metres within a second, which a wrong odometry pair between two fixes
    # otherwise asks of it. 2 lowers the cars' p95 on seeds 31-33 from 2.00 to 1.55 m and from 1.83 to
    # 1.52 m, but its Python factor makes a 5000-frame solve 25x slower, so it is off (docs/tuning.md)
    accel_sigma_mps2: float | None = Field(None, gt=0)
    accel_fix_window_s: float = Field(5.0, gt=0)
    # a pair without odometry moves as the GPS's velocity says (backend.motion_prior), not by zero
    gps_motion_prior: bool = True
    no_odometry_sigma_yaw_deg: float = Field(30.0, gt=0)
    heading_prior_sigma_deg: float = Field(180.0, gt=0)
    max_iterations: int = Field(100, ge=1)
    # GPS fixes and odometry pairs the others contradict are left out before the solve (backend.screen)
    integrity: bool = True
    integrity_alpha: float = Field(1e-3, gt=0, lt=0.5)
    # with integrity: the GPS's white noise and bias time constant as the run measures them (the bias level
    # from the receiver's reported accuracy, at least gps_bias_sigma_m), unless gps_white_sigma_m is set
    gps_noise_from_run: bool = True


class OnlineConfig(Section):
    """Causal mode: ``estimator`` isam2 (incremental smoothing) or ekf (filterpy).

    ``lag_s``: None keeps the whole history in iSAM2; a number uses gtsam's IncrementalFixedLagSmoother
    with that lag (bounded cost per frame). A visual fix whose Mahalanobis innovation against the current
    estimate exceeds ``fix_gate_sigma`` is rejected; accepted ones enter with a Huber kernel. The EKF
    rejects GPS fixes beyond ``gps_gate_sigma`` and down-weights them (Huber) beyond ``backend.kernel_k``.
    A causal estimate that took a wrong pair of fixes then refuses the right ones that follow (the
    registration's far-from-prior gate): with iSAM2, ``relocalize_after`` such refusals within
    ``relocalize_window`` frames whose offsets agree enter, and the history is solved again with the
    batch smoother's robust kernels (``make demo``: online median 1.81 -> 0.48 m; set-like seed 14 0.45 ->
    0.31 m, seeds 11-13 and 15 within 0.02 m). The EKF keeps no history to solve again and does not do this.
    """

    estimator: Literal["isam2", "ekf"] = "isam2"
    lag_s: float | None = Field(None, gt=0)
    relinearize_threshold: float = Field(0.05, gt=0)
    fix_gate_sigma: float = Field(4.0, gt=0)
    gps_gate_sigma: float = Field(6.0, gt=0)
    # the dense matcher's prior floor (matcher.dense_prior_floor_m) in causal mode, where the prior is the
    # last estimate moved by the odometry and claimed 0.9 m where it was 4 m off after a gap, so that the
    # aliased dash next to it won (set-like seeds 11-13, online: median 0.19 -> 0.16 m, p95 3.9 -> 3.2 m;
    # offline, whose prior is the smoothed GPS + odometry, lost fixes with it and keeps the matcher's 0)
    dense_prior_floor_m: float = Field(2.0, ge=0)
    # iSAM2: after this many far-from-prior fixes within relocalize_window frames (no fix accepted
    # between them) whose offsets from their priors agree, they enter and the history is solved again
    # (OnlineSmoother.relocalize); 0 never
    relocalize_after: int = Field(3, ge=0)
    relocalize_window: int = Field(6, ge=1)


class EvaluateConfig(Section):
    align: Literal["none", "se2", "se3", "sim3"] = "none"
    max_dt_s: float = Field(0.05, gt=0)


class Config(Section):
    """The whole run configuration; ``preset`` names the YAML it came from."""

    preset: str = "default"
    seed: int = 0
    #: threads of the offline visual-fix pass, whose frames are independent once their priors are known
    #: (each thread its own localizer on the shared aerial features); 1: one, beside the calling thread
    localize_threads: int = Field(2, ge=1, le=64)
    gps: GpsConfig = GpsConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    ipm: IpmConfig = IpmConfig()
    aerial: AerialConfig = AerialConfig()
    matcher: MatcherConfig = MatcherConfig()
    registration: RegistrationConfig = RegistrationConfig()
    odometry: OdometryConfig = OdometryConfig()
    backend: BackendConfig = BackendConfig()
    online: OnlineConfig = OnlineConfig()
    evaluate: EvaluateConfig = EvaluateConfig()


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def configs_dir() -> Path:
    """The presets' folder: ``fusion/presets`` inside an installed wheel, else the source tree's ``configs/``
    (a checkout, an editable install)."""
    packaged = Path(str(resources.files("fusion"))) / "presets"
    if packaged.is_dir():
        return packaged
    return Path(__file__).resolve().parents[2] / "configs"


def available_presets() -> list[str]:
    d = configs_dir()
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


def read_yaml_mapping(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: cannot read (not UTF-8 text, byte {e.start})") from None
    try:
        data = load_yaml(text)
    except yaml.YAMLError as e:
        problem, line = yaml_problem(e)
        where = f":{line}" if line is not None else ""
        raise ConfigError(f"{path}{where}: not valid YAML ({problem})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config sections, got {type(data).__name__}")
    return data


def load_config(preset: str | Path | None = None, overrides: dict[str, Any] | None = None) -> Config:
    """Defaults <- preset YAML (a name in ``configs/`` or a path) <- ``overrides``; validated.

    Presets may say ``inherit: other-preset``. Raises :class:`ConfigError` naming the key."""
    data: dict[str, Any] = {}
    source = "defaults"
    name = "default"
    if preset is not None:
        p = Path(preset)
        if p.suffix in (".yaml", ".yml") or p.exists():
            path = p
            name = p.stem
        else:
            path = configs_dir() / f"{preset}.yaml"
            name = str(preset)
            if not path.exists():
                raise ConfigError(f"unknown preset {preset!r}; available: {', '.join(available_presets())}")
        data = _load_chain(path, set())
        source = str(path)
    data.setdefault("preset", name)
    if overrides:
        data = deep_merge(data, overrides)
        source += " + overrides"
    try:
        return Config.model_validate(data)
    except ValidationError as e:
        raise ConfigError(f"{source}: {pydantic_message(e)}") from None


def _load_chain(path: Path, seen: set[Path]) -> dict[str, Any]:
    path = path.resolve()
    if path in seen:
        raise ConfigError(f"{path}: 'inherit' loops back to itself")
    seen.add(path)
    data = read_yaml_mapping(path)
    parent = data.pop("inherit", None)
    if parent is None:
        return data
    ppath = Path(parent) if str(parent).endswith((".yaml", ".yml")) else configs_dir() / f"{parent}.yaml"
    if not ppath.is_absolute():
        ppath = (path.parent / ppath) if str(parent).endswith((".yaml", ".yml")) else ppath
    if not ppath.exists():
        raise ConfigError(f"{path}: 'inherit': no preset {parent!r}")
    return deep_merge(_load_chain(ppath, seen), data)


def config_to_yaml(cfg: Config) -> str:
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
