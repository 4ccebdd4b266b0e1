"""Camera odometry (BEV rigid fit, monocular VO) on rendered views of a textured ground plane."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from odo_synth import Ground, arc_trajectory, default_camera, make_ground, relative, render

from frontend.odometry import ODOMETRY, FallbackOdometry, NoOdometry, make_odometry
from frontend.odometry.bev import BevOdometry
from frontend.odometry.common import OdometryFrame, OdometryResult, fail, integrate
from frontend.odometry.vo import MonoVo
from fusion.core.config import IpmConfig, OdometryConfig


@pytest.fixture(scope="module")
def ground():
    return make_ground(np.random.default_rng(7), size_m=100.0, res_m=0.05)


def _run(odo, ground, poses, pitch, roll, dt=0.25):
    cam = default_camera()
    out = []
    for k, p in enumerate(poses):
        img = render(ground, cam, *p, pitch[k], roll[k])
        r = odo.push(OdometryFrame(k, dt * k, index=k, image=img, pitch_rad=pitch[k], roll_rad=roll[k]))
        if r is not None:
            out.append(r)
    return out


def test_bev_odometry_drift_below_half_percent_with_varying_attitude(ground):
    rng = np.random.default_rng(11)
    poses = arc_trajectory(12, 2.0, 2.0, wiggle=1.5, rng=rng) + [-20.0, -10.0, 0.3]
    pitch = np.deg2rad(8.0 + rng.normal(0, 1.0, len(poses)))
    roll = np.deg2rad(rng.normal(0, 1.0, len(poses)))
    res = _run(BevOdometry(OdometryConfig(), default_camera(), IpmConfig()), ground, poses, pitch, roll)
    assert len(res) == len(poses) - 1 and all(r.ok for r in res)
    errs = []
    for k, r in enumerate(res, start=1):
        tx, ty, tyaw = relative(poses[k - 1], poses[k])
        errs.append((r.delta.dx - tx, r.delta.dy - ty, r.delta.dyaw - tyaw))
        # the covariance (fit + floor) covers the error
        sig = np.sqrt(np.diag(r.delta.cov))
        assert np.all(np.abs(errs[-1]) < 4 * sig)
        assert (r.frame_i, r.frame_j) == (k - 1, k) and r.delta.source == "bev"
    errs = np.array(errs)
    assert np.abs(errs[:, :2]).max() < 0.03  # m per 2 m step
    assert np.rad2deg(np.abs(errs[:, 2]).max()) < 0.15
    track = integrate([r.delta for r in res], *poses[0])
    dist = 2.0 * (len(poses) - 1)
    assert np.hypot(*(track[-1, :2] - poses[-1, :2])) < 0.005 * dist


def test_bev_rotation_in_place_is_about_the_ground_point(ground):
    """A pure turn on the spot: a wrong rotation centre would show up as a translation."""
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.deg2rad(6.0)], [0.0, 0.0, np.deg2rad(-4.0)]])
    pitch, roll = np.full(3, np.deg2rad(9.0)), np.zeros(3)
    res = _run(BevOdometry(OdometryConfig(), default_camera(), IpmConfig()), ground, poses, pitch, roll)
    assert [r.status for r in res] == ["ok", "ok"]
    assert np.hypot(res[0].delta.dx, res[0].delta.dy) < 0.02
    assert np.rad2deg(res[0].delta.dyaw) == pytest.approx(6.0, abs=0.1)
    assert np.rad2deg(res[1].delta.dyaw) == pytest.approx(-10.0, abs=0.1)


def test_vo_drift_below_two_percent(ground):
    rng = np.random.default_rng(5)
    poses = arc_trajectory(10, 2.0, 1.5, wiggle=1.0, rng=rng) + [-15.0, 5.0, -0.4]
    pitch = np.deg2rad(8.0 + rng.normal(0, 0.5, len(poses)))
    roll = np.deg2rad(rng.normal(0, 0.5, len(poses)))
    res = _run(MonoVo(OdometryConfig(), default_camera()), ground, poses, pitch, roll)
    assert all(r.ok for r in res) and len(res) == len(poses) - 1
    for k, r in enumerate(res, start=1):
        tx, ty, tyaw = relative(poses[k - 1], poses[k])
        assert np.hypot(r.delta.dx - tx, r.delta.dy - ty) < 0.15  # scale from the height: within 7.5 %
        assert abs(np.rad2deg(r.delta.dyaw - tyaw)) < 0.5
    track = integrate([r.delta for r in res], *poses[0])
    assert np.hypot(*(track[-1, :2] - poses[-1, :2])) < 0.02 * 2.0 * (len(poses) - 1)


def test_featureless_and_missing_images_give_reasons():
    cam = default_camera()
    flat = np.full((cam.intrinsics.height, cam.intrinsics.width, 3), 128, np.uint8)
    for odo in (BevOdometry(OdometryConfig(), cam), MonoVo(OdometryConfig(), cam)):
        assert odo.push(OdometryFrame(0, 0.0, image=flat)) is None
        r = odo.push(OdometryFrame(1, 0.1, image=flat))
        assert not r.ok and r.delta is None and r.status in ("few-features", "few-matches")
        r = odo.push(OdometryFrame(2, 0.2, image=None))
        assert r.status == "no-image" and (r.frame_i, r.frame_j) == (1, 2)


class _Failing:
    name = "stub"

    def __init__(self) -> None:
        self.prev = None

    def reset(self) -> None:
        self.prev = None

    def push(self, frame: OdometryFrame) -> OdometryResult | None:
        prev, self.prev = self.prev, frame.frame
        return None if prev is None else fail(prev, frame.frame, "few-inliers")


def test_fallback_uses_vo_where_the_primary_fails(ground):
    cam = default_camera()
    odo = FallbackOdometry(_Failing(), MonoVo(OdometryConfig(), cam))
    poses = arc_trajectory(3, 2.0, 1.0)
    res = _run(odo, ground, poses, np.full(3, np.deg2rad(8.0)), np.zeros(3))
    assert all(r.ok and r.delta.source == "vo" for r in res)
    tx, _, _ = relative(poses[0], poses[1])
    assert res[0].delta.dx == pytest.approx(tx, abs=0.15)


def test_registry_and_factory():
    cam = default_camera()
    assert set(ODOMETRY) == {"ground", "bev", "vo", "kiss-icp", "external"}
    assert isinstance(make_odometry(OdometryConfig(source="bev"), cam), BevOdometry)
    assert isinstance(make_odometry(OdometryConfig(source="vo"), cam), MonoVo)
    auto = make_odometry(OdometryConfig(source="auto"), cam, ipm_cfg=IpmConfig(), has_lidar=False)
    assert isinstance(auto, FallbackOdometry) and auto.name == "ground+vo+bev"
    none = make_odometry(OdometryConfig(source="none"), cam)
    assert isinstance(none, NoOdometry)
    assert none.push(OdometryFrame(0, 0.0)) is None and none.push(OdometryFrame(1, 1.0)).status == "disabled"
    cfg = OdometryConfig()
    object.__setattr__(cfg, "source", "warp-drive")  # bypass validation to reach the factory's own check
    with pytest.raises(ValueError, match="bev, external, ground, kiss-icp, vo"):
        make_odometry(cfg, cam)


class _Fixed:
    """A stub source whose every pair is ok with the given source name and dx."""

    def __init__(self, source: str, dx: float) -> None:
        self.name, self.source, self.dx, self.prev = source, source, dx, None

    def reset(self) -> None:
        self.prev = None

    def _res(self, i: int, j: int) -> OdometryResult:
        from frontend.odometry.common import make_delta

        return OdometryResult(i, j, "ok", make_delta(OdometryConfig(), i, j, self.dx, 0.0, 0.0, None, self.source))

    def push(self, frame: OdometryFrame) -> OdometryResult | None:
        prev, self.prev = self.prev, frame.frame
        return None if prev is None else self._res(prev, frame.frame)

    def register_pair(self, a: OdometryFrame, b: OdometryFrame) -> OdometryResult:
        return self._res(a.frame, b.frame)


def test_fallback_prefers_a_measured_step_over_a_constant_speed_guess():
    odo = FallbackOdometry(_Fixed("vo-cv", 1.0), _Fixed("bev", 2.0))
    odo.push(OdometryFrame(0, 0.0))
    r = odo.push(OdometryFrame(1, 0.5))
    assert r.delta.source == "bev" and r.delta.dx == 2.0
    odo = FallbackOdometry(_Fixed("vo", 1.0), _Fixed("bev", 2.0))
    odo.push(OdometryFrame(0, 0.0))
    assert odo.push(OdometryFrame(1, 0.5)).delta.source == "vo"


def test_fallback_chain_tries_each_secondary_in_turn():
    """ground fails, vo gives only a constant-speed step, bev measures it: bev's; without bev the
    constant-speed step is kept rather than the failure; with every source failing, the primary's reason."""
    odo = FallbackOdometry(_Failing(), _Fixed("vo-cv", 1.0), _Fixed("bev", 2.0))
    odo.push(OdometryFrame(0, 0.0))
    r = odo.push(OdometryFrame(1, 0.5))
    assert r.delta.source == "bev" and r.delta.dx == 2.0 and odo.name == "stub+vo-cv+bev"
    odo = FallbackOdometry(_Failing(), _Fixed("vo-cv", 1.0))
    odo.push(OdometryFrame(0, 0.0))
    assert odo.push(OdometryFrame(1, 0.5)).delta.source == "vo-cv"

    class _FailingPair(_Failing):
        name = "failing-pair"

        def register_pair(self, a, b):
            return fail(a.frame, b.frame, "no-scale")

    odo = FallbackOdometry(_Failing(), _FailingPair())
    odo.push(OdometryFrame(0, 0.0))
    assert odo.push(OdometryFrame(1, 0.5)).status == "few-inliers"


@pytest.mark.parametrize("arc", [True, False])
def test_vo_without_ground_scale_keeps_the_speed_and_follows_the_arc(ground, arc):
    """Pairs without ground points to scale them (here: the scale search is made to need more points
    than any pair has, after the first pair) take the last measured speed (source ``vo-cv``); a
    direction further than ``vo_cv_arc_deg`` from the arc of the measured rotation is replaced by the
    arc's: its direction is then half the yaw (a threshold of ~0 replaces every one)."""
    rng = np.random.default_rng(6)
    poses = arc_trajectory(6, 2.0, 1.5, wiggle=0.0, rng=rng)
    pitch, roll = np.full(len(poses), np.deg2rad(8.0)), np.zeros(len(poses))
    cfg = OdometryConfig(vo_cv_arc_deg=1e-6 if arc else None)
    vo = MonoVo(cfg, default_camera())
    cam = default_camera()
    res = []
    for k, p in enumerate(poses):
        if k == 2:
            vo.cfg = cfg.model_copy(update={"vo_min_ground": 10**6})  # from now on: no ground scale
        img = render(ground, cam, *p, pitch[k], roll[k])
        r = vo.push(OdometryFrame(k, 0.25 * k, index=k, image=img, pitch_rad=pitch[k], roll_rad=roll[k]))
        if r is not None:
            res.append(r)
    assert res[0].ok and res[0].delta.source == "vo"
    speed = np.hypot(res[0].delta.dx, res[0].delta.dy) / 0.25
    # the older the speed, the looser the step: a vehicle changes speed by vo_cv_accel_mps2 a second
    along = [float(np.sqrt(r.delta.cov[0, 0])) for r in res[1:]]
    assert all(b > a for a, b in zip(along, along[1:], strict=False))
    for k, r in enumerate(res[1:], start=2):
        assert r.ok and r.delta.source == "vo-cv"
        step = np.hypot(r.delta.dx, r.delta.dy)
        assert step == pytest.approx(speed * 0.25, rel=1e-3)  # the last measured speed (3-D step: ~planar)
        tx, ty, tyaw = relative(poses[k - 1], poses[k])
        assert abs(np.rad2deg(r.delta.dyaw - tyaw)) < 0.5
        if arc:
            assert np.arctan2(r.delta.dy, r.delta.dx) == pytest.approx(0.5 * r.delta.dyaw, abs=1e-9)
        # on a circular arc the true direction of travel is half the turn, so both agree with it here
        assert abs(np.rad2deg(np.arctan2(r.delta.dy, r.delta.dx) - np.arctan2(ty, tx))) < 1.0
        # the step-length sigma is vo_cv_sigma_frac of the step (plus the floor), both axes
        assert np.all(np.sqrt(np.diag(r.delta.cov)[:2]) >= cfg.vo_cv_sigma_frac * step * 0.999)


def test_vo_refuses_a_constant_speed_older_than_its_limit(ground):
    """A speed measured longer ago than ``vo_cv_max_age_s`` is no step length: the pair is ``no-scale``."""
    poses = arc_trajectory(5, 2.0, 1.5, wiggle=0.0, rng=np.random.default_rng(6))
    cfg = OdometryConfig(vo_cv_max_age_s=0.5)
    vo, cam = MonoVo(cfg, default_camera()), default_camera()
    status = []
    for k, p in enumerate(poses):
        if k == 2:
            vo.cfg = cfg.model_copy(update={"vo_min_ground": 10**6})
        r = vo.push(OdometryFrame(k, 0.25 * k, index=k, image=render(ground, cam, *p, np.deg2rad(8.0), 0.0),
                                  pitch_rad=np.deg2rad(8.0), roll_rad=0.0))
        if r is not None:
            status.append(r.status if not r.ok else r.delta.source)
    # the speed of pair 0-1 (t = 0.25 s): pair 1-2 is 0.125 s past it, 2-3 0.375 s, 3-4 0.625 s
    assert status == ["vo", "vo-cv", "vo-cv", "no-scale"]


def test_a_fallback_source_detects_each_frame_once(ground):
    """Where the primary fails on every pair, the secondary registers pair after pair: each frame's
    features are computed once (the later frame of one pair is the earlier of the next), and the
    deltas equal those of the secondary run on its own."""
    cam = default_camera()
    poses = arc_trajectory(4, 2.0, 1.0)
    pitch, roll = np.full(4, np.deg2rad(8.0)), np.zeros(4)
    vo = MonoVo(OdometryConfig(), cam)
    calls = []
    orig = vo.features
    vo.features = lambda f: calls.append(f.frame) or orig(f)  # type: ignore[method-assign]
    res = _run(FallbackOdometry(_Failing(), vo), ground, poses, pitch, roll)
    alone = _run(MonoVo(OdometryConfig(), cam), ground, poses, pitch, roll)
    assert calls == [0, 1, 2, 3]
    assert [r.delta.dx for r in res] == [r.delta.dx for r in alone]


def _dashed_road(period_m: float = 4.5, res_m: float = 0.04) -> Ground:
    """A road along +x: smooth grey with dashed lane lines every ``period_m`` (1 m dashes), the only
    texture that a dense alignment can hold on to, so that it aliases by whole periods."""
    size = 100.0
    n = int(round(size / res_m))
    rng = np.random.default_rng(3)
    img = np.clip(120 + 6 * cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), 30) * 30,
                  0, 255).astype(np.uint8)
    g = Ground(img, -size / 2, size / 2, res_m)
    for x in np.arange(-size / 2, size / 2, period_m):
        for y in (-1.75, 1.75):
            c0 = (int((x - g.x0) / res_m), int((g.y0 - y) / res_m))
            c1 = (int((x + 1.0 - g.x0) / res_m), c0[1])
            cv2.line(img, c0, c1, 235, max(int(0.15 / res_m), 1))
    return Ground(cv2.GaussianBlur(img, (0, 0), 1.0), g.x0, g.y0, res_m)


class _TrueStepsExcept:
    """A primary that measures every pair exactly, except the pairs ending at the frame indices
    ``fails`` (e.g. the pair across a dropped frame)."""

    name = "truth"

    def __init__(self, poses: np.ndarray, *fails: int) -> None:
        self.poses, self.fails, self.prev = poses, set(fails), None

    def reset(self) -> None:
        self.prev = None

    def push(self, frame: OdometryFrame) -> OdometryResult | None:
        from frontend.odometry.common import make_delta

        prev, self.prev = self.prev, frame
        if prev is None:
            return None
        if frame.index in self.fails:
            return fail(prev.frame, frame.frame, "few-ground-matches")
        d = relative(self.poses[prev.index], self.poses[frame.index])
        return OdometryResult(prev.frame, frame.frame, "ok", make_delta(OdometryConfig(), prev.frame, frame.frame,
                                                                        *d, None, "truth"))


def _run_chain(chain, world, cam, poses, rows):  # noqa: ANN001, ANN202
    """Push the views of ``poses[rows]`` (every 0.5 s, 8 deg pitch, level) through ``chain``; the
    results by (frame_i, frame_j)."""
    res = {}
    for k in rows:
        img = render(world, cam, *poses[k], np.deg2rad(8.0), 0.0)
        r = chain.push(OdometryFrame(k, 0.5 * k, index=k, image=img, pitch_rad=np.deg2rad(8.0), roll_rad=0.0))
        if r is not None:
            res[(r.frame_i, r.frame_j)] = r
    return res


def test_dense_fallback_across_a_dropped_frame_takes_the_chain_motion_not_the_nearest_dash():
    """Dashes every 4.5 m, 2 m steps, one frame dropped (a 4 m step). The BEV source, asked only for
    the gap, predicts it from the chain's last good step; from its own (none: zero motion) ECC locked
    onto the alias at -0.5 m, with a correlation as high as the true step's (0.986)."""
    cam = default_camera()
    road = _dashed_road(4.5)
    poses = np.array([[-20.0 + 2.0 * k, 0.0, 0.0] for k in range(6)])
    keep = [0, 1, 2, 4, 5]  # frame 3 dropped
    chain = FallbackOdometry(_TrueStepsExcept(poses, 4),
                             BevOdometry(OdometryConfig(min_inliers=10_000), cam, IpmConfig()))
    gap = _run_chain(chain, road, cam, poses, keep)[(2, 4)]
    assert gap.ok and gap.delta.source == "bev-dense"
    assert abs(gap.delta.dx - 4.0) < 0.1 and abs(gap.delta.dy) < 0.1


def test_dense_fallback_with_no_step_to_predict_from_gives_no_step():
    """The first pair (a 4 m step on dashes every 4.5 m), which the primary cannot register: with no
    step of its own or of the chain, the BEV source has nothing to start ECC from; from zero motion
    it returned the alias at -0.5 m as a good step. It now fails (the features' reason), and the
    next pair, which it is asked for after the chain's first good step, is the true 4 m."""
    cam = default_camera()
    road = _dashed_road(4.5)
    poses = np.array([[-20.0 + 4.0 * k, 0.0, 0.0] for k in range(4)])

    chain = FallbackOdometry(_TrueStepsExcept(poses, 1, 3),
                             BevOdometry(OdometryConfig(min_inliers=10_000), cam, IpmConfig()))
    res = _run_chain(chain, road, cam, poses, range(4))
    assert not res[(0, 1)].ok and res[(0, 1)].delta is None
    assert res[(1, 2)].ok and res[(1, 2)].delta.source == "truth"
    third = res[(2, 3)]
    assert third.ok and third.delta.source == "bev-dense"
    assert abs(third.delta.dx - 4.0) < 0.1 and abs(third.delta.dy) < 0.1


def test_vo_on_a_reduced_image_keeps_full_resolution_geometry(ground):
    """A 1280x720 camera whose VO features are found at 640 px (``vo_max_width_px``): the keypoints
    are mapped back to the camera's pixels, so the steps are as accurate as VO's own bounds say."""
    from fusion.core.camera import CameraMount, Intrinsics

    cam = CameraMount(Intrinsics.from_hfov(1280, 720, 90.0), 1.6)
    rng = np.random.default_rng(5)
    poses = arc_trajectory(6, 2.0, 1.5, wiggle=1.0, rng=rng) + [-15.0, 5.0, -0.4]
    pitch, roll = np.full(len(poses), np.deg2rad(8.0)), np.zeros(len(poses))
    vo = MonoVo(OdometryConfig(vo_max_width_px=640), cam)
    res = []
    for k, p in enumerate(poses):
        img = render(ground, cam, *p, pitch[k], roll[k])
        r = vo.push(OdometryFrame(k, 0.25 * k, index=k, image=img, pitch_rad=pitch[k], roll_rad=roll[k]))
        if r is not None:
            res.append(r)
    assert all(r.ok and r.delta.source == "vo" for r in res) and len(res) == len(poses) - 1
    for k, r in enumerate(res, start=1):
        tx, ty, tyaw = relative(poses[k - 1], poses[k])
        assert np.hypot(r.delta.dx - tx, r.delta.dy - ty) < 0.15
        assert abs(np.rad2deg(r.delta.dyaw - tyaw)) < 0.5


def test_vo_constant_speed_guess_takes_the_chain_speed(ground):
    """VO that cannot scale a pair (no ground points: ``vo_min_ground`` out of reach) guesses the step
    from the last speed; as a fallback it had never scaled a pair of its own and failed. The chain's
    steps (2 m every 0.5 s) give it the speed: the guessed step is 2 m."""
    cam = default_camera()
    poses = np.array([[-20.0 + 2.0 * k, 3.0, 0.0] for k in range(5)])
    chain = FallbackOdometry(_TrueStepsExcept(poses, 4), MonoVo(OdometryConfig(vo_min_ground=10**6), cam))
    gap = _run_chain(chain, ground, cam, poses, range(5))[(3, 4)]
    assert gap.ok and gap.delta.source == "vo-cv"
    assert abs(np.hypot(gap.delta.dx, gap.delta.dy) - 2.0) < 0.05 and abs(gap.delta.dy) < 0.1


def test_each_source_has_its_sigmas_scaled_by_its_calibration():
    """``odometry.sigma_scale``: a named source's covariance is D C D with D its (dx, dy, dyaw) factors, the
    correlations kept; a source not named keeps the fit's covariance plus the floor."""
    from frontend.odometry.common import make_delta

    fit = np.array([[0.04, 0.01, 0.002], [0.01, 0.09, 0.001], [0.002, 0.001, 0.0004]])
    plain = OdometryConfig(sigma_scale={})
    cfg = OdometryConfig(sigma_scale={"vo": (2.0, 0.5, 3.0)})
    base = make_delta(plain, 0, 1, 4.0, 0.1, 0.02, fit, "vo").cov
    scaled = make_delta(cfg, 0, 1, 4.0, 0.1, 0.02, fit, "vo").cov
    D = np.diag([2.0, 0.5, 3.0])
    np.testing.assert_allclose(scaled, D @ base @ D, rtol=1e-12)
    np.testing.assert_array_equal(make_delta(cfg, 0, 1, 4.0, 0.1, 0.02, fit, "ground").cov, base)
    with pytest.raises(ValueError, match="sigma_scale.vo"):
        OdometryConfig(sigma_scale={"vo": (1.0, 0.0, 1.0)})


def test_vo_a_wrong_pitch_in_one_frame_widens_the_scale_sigma_to_cover_it(ground):
    """Frame i's ground ranges come from its pitch: 1.5 deg too high shortens them, and the scale with
    them (13 % here). Frame j's ground points, with its right pitch, disagree, and the pair's
    step-length sigma covers the error; with both pitches right it stays as tight as before."""
    cam = default_camera()
    poses = arc_trajectory(2, 2.0, 1.0)
    true_pitch = np.deg2rad(8.0)
    imgs = [render(ground, cam, *p, true_pitch, 0.0) for p in poses]
    sig = (np.deg2rad(0.2), np.deg2rad(0.2))
    tx, ty, _ = relative(poses[0], poses[1])

    def pair(pitch_i: float) -> tuple[float, float]:
        vo = MonoVo(OdometryConfig(), cam)
        a = OdometryFrame(0, 0.0, index=0, image=imgs[0], pitch_rad=pitch_i, roll_rad=0.0, attitude_sigma_rad=sig)
        b = OdometryFrame(1, 0.25, index=1, image=imgs[1], pitch_rad=true_pitch, roll_rad=0.0, attitude_sigma_rad=sig)
        r = vo.register_pair(a, b)
        assert r.ok and r.delta.source == "vo"
        u = np.array([tx, ty]) / np.hypot(tx, ty)
        err = float(u @ np.array([r.delta.dx - tx, r.delta.dy - ty]))
        return err, float(np.sqrt(u @ np.asarray(r.delta.cov)[:2, :2] @ u))

    err_ok, sig_ok = pair(true_pitch)
    err_bad, sig_bad = pair(true_pitch + np.deg2rad(1.5))
    assert abs(err_ok) < 2.0 * sig_ok
    assert abs(err_bad) > abs(err_ok) + 0.05  # the wrong pitch does move the step (m, of 2 m)
    assert abs(err_bad) < 2.0 * sig_bad and sig_bad > 2.0 * sig_ok


def test_vo_takes_an_attitude_without_sigmas_as_uncertain_as_the_ground_source_does(ground):
    """Angles without sigmas (a mount's from sequence.yaml) are ``ground_attitude_sigma_deg`` uncertain
    in VO's scale as in the ground source's plane: the step's covariance is the one given those sigmas,
    and wider than with an exact attitude."""
    cam = default_camera()
    poses = arc_trajectory(2, 2.0, 1.0)
    pitch = np.deg2rad(8.0)
    imgs = [render(ground, cam, *p, pitch, 0.0) for p in poses]
    cfg = OdometryConfig()

    def cov(sig):
        vo = MonoVo(cfg, cam)
        a, b = (OdometryFrame(k, 0.25 * k, index=k, image=imgs[k], pitch_rad=pitch, roll_rad=0.0,
                              attitude_sigma_rad=sig) for k in range(2))
        r = vo.register_pair(a, b)
        assert r.ok and r.delta.source == "vo"
        return np.asarray(r.delta.cov)

    fallback = np.deg2rad(cfg.ground_attitude_sigma_deg)
    np.testing.assert_allclose(cov(None), cov((fallback, fallback)), rtol=1e-12, atol=0)
    assert cov(None)[0, 0] > cov((0.0, 0.0))[0, 0]


def test_vo_cv_carries_the_uncertainty_of_the_speed_it_was_scaled_to(ground):
    """A constant-speed step is as uncertain as the speed it repeats: after a step given with a 25 %
    sigma its sigma is at least that, after an exact one it is vo_cv_sigma_frac."""
    from fusion.core.types import OdometryDelta

    cam = default_camera()
    poses = arc_trajectory(2, 2.0, 1.0)
    imgs = [render(ground, cam, *p, np.deg2rad(8.0), 0.0) for p in poses]
    cfg = OdometryConfig(vo_min_ground=10**6)  # no ground scale: every pair is vo-cv
    rel = []
    for sd in (1e-6, 0.5):
        vo = MonoVo(cfg, cam)
        vo.note_motion(OdometryDelta(0, 1, 2.0, 0.0, 0.0, np.diag([sd**2, 1e-4, 1e-6]), "ground"), 0.25, 0.0)
        frames = [OdometryFrame(k, 0.25 * k, index=k, image=imgs[k], pitch_rad=np.deg2rad(8.0), roll_rad=0.0)
                  for k in range(2)]
        r = vo.register_pair(*frames)
        assert r.ok and r.delta.source == "vo-cv"
        rel.append(float(np.sqrt(r.delta.cov[0, 0])) / np.hypot(r.delta.dx, r.delta.dy))
    # the speed is 0.125 s old at the pair's middle; the OdometryConfig floor adds sigma_frac
    expected = np.linalg.norm([cfg.vo_cv_sigma_frac, cfg.vo_cv_accel_mps2 * 0.125 / 8.0, cfg.sigma_frac])
    assert rel[0] == pytest.approx(expected, rel=0.02)
    assert rel[1] >= 0.25
