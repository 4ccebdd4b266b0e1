"""The ground plane seen from two consecutive frames: features, their homography, its decomposition.

Shared by the ground-flow calibrator (frontend/calibration.py: the plane's normal gives pitch and roll)
and the ``ground`` odometry source (frontend/odometry/ground.py: the same decomposition's rotation and
translation, metric through the camera height). The features of a frame are computed once and can be
handed from the calibrator to the odometry (``OdometryFrame.ground``).

Ground points seen in frames k and k+1 satisfy x_{k+1} ~ K (R + t n^T / d) K^-1 x_k, with n the plane's
unit normal in camera k (pointing towards the ground), d the camera's height above it and
X_{k+1} = R X_k + t. SIFT features are found on the metric BEV of each frame for a prior attitude
(consecutive BEVs differ by little more than a rigid motion, where perspective views differ by scale and
foreshortening) and mapped back to the image through the same tables: their image positions are exact
whatever the prior's error, which only affects the matching. The homography is fitted with MAGSAC
(buildings, cars and the sky are outliers) and decomposed (cv2's four solutions); the one whose normal is
nearest the prior normal and whose scene is in front of the camera is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from frontend.ipm import PinholeIpm
from frontend.sift_features import detect_and_compute
from fusion.core.camera import CameraMount
from fusion.core.config import CalibrationConfig, IpmConfig


@dataclass(frozen=True)
class GroundKeypoints:
    """One frame's ground features: undistorted normalised image positions (N, 2) and SIFT
    descriptors (N, 128) float32."""

    xy: np.ndarray
    des: np.ndarray

    def __len__(self) -> int:
        return len(self.xy)


@dataclass(frozen=True)
class GroundFit:
    """The ground homography between two frames and the decomposition kept: ``R`` (3x3), ``t`` (3,)
    in units of the first camera's height above the plane, ``n`` (3,) the plane's normal in the first
    camera; ``a``, ``b`` the inlier positions (normalised) in the first and second frame; ``matches``
    the ratio-test matches it was fitted to; ``f`` the pixel scale of the MAGSAC threshold."""

    R: np.ndarray
    t: np.ndarray
    n: np.ndarray
    a: np.ndarray
    b: np.ndarray
    matches: int
    f: float

    @property
    def inliers(self) -> int:
        return len(self.a)


class GroundFeatures:
    """SIFT on the metric BEV of a frame (``flow_bev``, the default) or below the predicted horizon of
    the image, with the ``flow_*`` settings of :class:`~fusion.core.config.CalibrationConfig`. The
    image is first reduced to at most ``max_width_px`` wide."""

    def __init__(self, cfg: CalibrationConfig, camera: CameraMount) -> None:
        self.cfg = cfg
        intr = camera.intrinsics
        self.full_size = (intr.width, intr.height)
        self.scale = min(1.0, cfg.max_width_px / intr.width)
        self.intr = intr.scaled(self.scale) if self.scale < 1.0 else intr
        self.sift = cv2.SIFT.create(nfeatures=cfg.flow_features, contrastThreshold=0.01)
        self.bev: PinholeIpm | None = None
        if cfg.flow_bev:
            self.bev = PinholeIpm(IpmConfig(gsd_m=cfg.flow_bev_gsd_m, near_m=cfg.flow_bev_near_m,
                                            far_m=cfg.flow_bev_far_m, half_width_m=cfg.flow_bev_half_width_m),
                                  self.intr, camera.height_m)
        self._kernel = np.ones((5, 5), np.uint8)

    def prepare(self, gray: np.ndarray) -> np.ndarray:
        """The camera-size uint8 gray image reduced to the analysed size."""
        if self.scale < 1.0:
            return cv2.resize(gray, (self.intr.width, self.intr.height), interpolation=cv2.INTER_AREA)
        return gray

    def detect(self, gray: np.ndarray, pitch_rad: float, roll_rad: float) -> GroundKeypoints:
        """Ground features of an already :meth:`prepare`-d gray image, for the prior attitude."""
        intr = self.intr
        if self.bev is not None:
            mu, mv, valid = self.bev.maps(pitch_rad, roll_rad)
            bev = cv2.remap(gray, mu, mv, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            mask = cv2.erode(valid.astype(np.uint8) * 255, self._kernel)
            kp, des = detect_and_compute(self.sift, bev, mask, base_descriptors=self.cfg.flow_base_descriptors)
            if des is None or len(kp) == 0:
                return GroundKeypoints(np.zeros((0, 2)), np.zeros((0, 128), np.float32))
            uv_b = np.array([k.pt for k in kp], dtype=np.float64)
            # BEV pixel -> image pixel by the same tables (bilinear lookup keeps it exact to the warp)
            u = cv2.remap(mu, uv_b[:, 0:1].astype(np.float32), uv_b[:, 1:2].astype(np.float32), cv2.INTER_LINEAR)
            v = cv2.remap(mv, uv_b[:, 0:1].astype(np.float32), uv_b[:, 1:2].astype(np.float32), cv2.INTER_LINEAR)
            uv = np.concatenate([u, v], axis=1).astype(np.float64)
            ok = np.all(uv >= 0, axis=1)
            return GroundKeypoints(intr.rays(uv[ok])[:, :2], des[ok])
        mask = np.zeros(gray.shape, np.uint8)
        # the horizon row at the image centre for the prior pitch, with a margin of search-range degrees
        margin = np.deg2rad(3.0) + abs(roll_rad) * intr.width / 2 / intr.fy
        v_h = intr.cy - intr.fy * np.tan(pitch_rad - margin)
        v0 = int(np.clip(v_h + 0.05 * intr.height + abs(np.tan(roll_rad)) * intr.width / 2, 0, intr.height - 8))
        mask[v0:, :] = 255
        kp, des = detect_and_compute(self.sift, gray, mask, base_descriptors=self.cfg.flow_base_descriptors)
        if des is None or len(kp) == 0:
            return GroundKeypoints(np.zeros((0, 2)), np.zeros((0, 128), np.float32))
        uv = np.array([k.pt for k in kp], dtype=np.float64)
        return GroundKeypoints(intr.rays(uv)[:, :2], des)

    def pair(self, k0: GroundKeypoints, k1: GroundKeypoints, min_inliers: int, n_boot: int,
             rng: np.random.Generator) -> GroundPair | str:
        """The ground homography from frame 0's features to frame 1's (ratio-test matches, MAGSAC) with
        the decompositions of it and of ``n_boot`` bootstrap resamples of its inliers (drawn from
        ``rng``), for every consumer of the two frames to pick from (:meth:`GroundPair.for_prior`); or
        ``few-ground-matches`` (fewer than ``min_inliers`` features, matches or inliers)."""
        if len(k0) < min_inliers or len(k1) < min_inliers:
            return "few-ground-matches"
        knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(k0.des, k1.des, k=2)
        good = [m[0] for m in knn if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
        if len(good) < min_inliers:
            return "few-ground-matches"
        a = k0.xy[[m.queryIdx for m in good]]
        b = k1.xy[[m.trainIdx for m in good]]
        # homography of undistorted points in pixel units (K = diag(f, f, 1)): the threshold is in pixels
        f = float(self.intr.fy)
        cv2.setRNGSeed(0)  # MAGSAC's sampling: the same pair gives the same fit, whoever asks
        Hp, inl = cv2.findHomography(a * f, b * f, cv2.USAC_MAGSAC, self.cfg.flow_ransac_px, maxIters=5000,
                                     confidence=0.999)
        if Hp is None or inl is None or int(inl.sum()) < min_inliers:
            return "few-ground-matches"
        inl = inl.ravel().astype(bool)
        a_in, b_in = a[inl], b[inl]
        boot = []
        for _ in range(n_boot):
            idx = rng.integers(0, len(a_in), len(a_in))
            Hb, _m = cv2.findHomography(a_in[idx] * f, b_in[idx] * f, 0)
            if Hb is not None:
                boot.append(decompose(Hb, f, a_in[idx]))
        return GroundPair(k0, k1, a_in, b_in, len(good), f, decompose(Hp, f, a_in), boot)


@dataclass(frozen=True)
class GroundPair:
    """The ground homography of two frames' features (``k0`` -> ``k1``), fitted and decomposed once:
    the inliers ``a``, ``b`` (normalised, first and second frame) of the ``matches`` ratio-test matches,
    ``f`` the pixel scale of the MAGSAC threshold; ``main`` the homography's decompositions (R, t, n)
    with the scene in front, ``boot`` the same for each bootstrap resample of the inliers. Each consumer
    (the ground calibrator fits, the ground odometry reuses) picks with its own prior normal
    (:meth:`for_prior`)."""

    k0: GroundKeypoints
    k1: GroundKeypoints
    a: np.ndarray
    b: np.ndarray
    matches: int
    f: float
    main: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
    boot: list[list[tuple[np.ndarray, np.ndarray, np.ndarray]]]

    @property
    def inliers(self) -> int:
        return len(self.a)

    def for_prior(self, n_prior: np.ndarray, n_boot: int | None = None
                  ) -> tuple[GroundFit | None, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
        """The decomposition nearest ``n_prior`` (the normal towards the ground in camera 0) as a fit (None:
        none within 25 deg, ``no-ground-plane``), and those of the first ``n_boot`` (None: all) bootstrap
        resamples that have one."""
        sol = select(self.main, n_prior)
        fit = None if sol is None else GroundFit(*sol, self.a, self.b, self.matches, self.f)
        draws = [s for c in self.boot[:n_boot] if (s := select(c, n_prior)) is not None]
        return fit, draws


def decompose(Hp: np.ndarray, f: float, xy0: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """cv2's decompositions (R, t, n) of a ground homography ``Hp`` between two frames (pixel units of
    K = diag(f, f, 1)) that have the points ``xy0`` (N, 2, normalised, first frame) in front: the plane
    n . X = d > 0."""
    _n, Rs, ts, ns = cv2.decomposeHomographyMat(Hp, np.diag([f, f, 1.0]))
    pts = np.concatenate([xy0, np.ones((len(xy0), 1))], axis=1)
    out = []
    for R_, t_, n_ in zip(Rs, ts, ns, strict=True):
        n_ = n_.ravel()
        if 2 * np.count_nonzero(pts @ n_ > 0) > len(pts):  # most points in front (a median test, cheaper)
            out.append((R_, t_.ravel(), n_))
    return out


def select(cands: list[tuple[np.ndarray, np.ndarray, np.ndarray]], n_prior: np.ndarray,
           max_angle_deg: float = 25.0) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The decomposition whose normal (first camera, towards the ground) is nearest ``n_prior``; None
    when none is within ``max_angle_deg``."""
    best, best_cos = None, np.cos(np.deg2rad(max_angle_deg))
    npr = np.asarray(n_prior, dtype=np.float64)
    npr = npr / np.linalg.norm(npr)
    for R_, t_, n_ in cands:
        c = float(npr @ n_ / np.linalg.norm(n_))
        if c > best_cos:
            best, best_cos = (R_, t_, n_), c
    return best

