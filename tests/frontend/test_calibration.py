"""Calibration: pitch and roll of rendered frames with known truth, the sign convention, the roll gate,
the registry, and the degenerate cases (no lines, first frame, standing still)."""

from __future__ import annotations

import numpy as np
import pytest
from street_scene import SKY_BGR, Street, StreetRenderer

from frontend.calibration import (
    CALIBRATORS,
    Attitude,
    FixedCalibrator,
    FusedCalibrator,
    GroundFlowCalibrator,
    HorizonCalibrator,
    attitude_from_normal,
    cam_from_level,
    make_calibrator,
)
from fusion.core.camera import CameraMount, Intrinsics
from fusion.core.config import CalibrationConfig, load_config
from fusion.core.errors import ConfigError, InputError

HEIGHT_M = 2.0
INTR = Intrinsics.from_hfov(640, 360, 80.0)
CAM = CameraMount(INTR, HEIGHT_M)
D = np.deg2rad


def _horizon(**kw: object) -> HorizonCalibrator:
    cal = make_calibrator(CalibrationConfig(method="horizon", **kw), CAM)
    assert isinstance(cal, HorizonCalibrator)
    return cal


@pytest.fixture(scope="module")
def street_frames() -> list[tuple[float, float, np.ndarray]]:
    """(pitch_deg, roll_deg, image) of 8 frames: random poses on a street with facades and on an open road."""
    rng = np.random.default_rng(11)
    out = []
    for facade, n in ((9.0, 5), (None, 3)):
        r = StreetRenderer(Street(seed=5, facade_y_m=facade))
        for _ in range(n):
            p, ro, yaw = rng.uniform(4.0, 15.0), rng.uniform(-4.0, 4.0), rng.uniform(-15.0, 15.0)
            img = r.render(INTR, HEIGHT_M, D(p), D(ro), x_m=rng.uniform(0, 60), y_m=rng.uniform(-2, 2),
                           yaw_rad=D(yaw), supersample=1)
            out.append((p, ro, img))
    return out


def test_roll_sign_convention() -> None:
    """Roll +3 deg: the horizon's right end is lower (larger row) than its left, and the estimator says +3."""
    pitch, roll = D(8.0), D(3.0)
    img = StreetRenderer(Street(seed=1, facade_y_m=None)).render(INTR, HEIGHT_M, pitch, roll, supersample=1)
    sky = (img[:, :, 0].astype(int) - img[:, :, 2].astype(int)) > (SKY_BGR[0] - SKY_BGR[2]) / 2

    def horizon_row(u: int) -> int:
        return int(np.argmin(sky[:, u]))  # the first non-sky row from the top

    u_l, u_r = 10, INTR.width - 11
    drop_px = horizon_row(u_r) - horizon_row(u_l)
    assert drop_px > 0  # the right end is lower
    assert abs(drop_px - (u_r - u_l) * np.tan(roll)) <= 2.0
    # on a street (facades: verticals and road-parallel edges) the estimator returns +3
    street = StreetRenderer(Street(seed=1)).render(INTR, HEIGHT_M, pitch, roll, x_m=20.0, supersample=1)
    att = _horizon().estimate(street)
    assert att.ok
    assert abs(att.roll_deg - 3.0) < 0.3 and abs(att.pitch_deg - 8.0) < 0.3
    # on the open road roll rests on few crossing lines (no verticals; LSD misses the jagged far horizon):
    # measured 1.97 deg here, so only its sign is pinned
    att = _horizon().estimate(img)
    assert att.ok and att.roll_deg > 1.0 and abs(att.pitch_deg - 8.0) < 0.3


def test_horizon_accuracy_on_rendered_frames(street_frames) -> None:
    cal = _horizon()
    att = [cal.estimate(img) for _p, _r, img in street_frames]
    err = np.abs(np.array([(a.pitch_deg - p, a.roll_deg - r) for a, (p, r, _i) in zip(att, street_frames, strict=True)]))
    assert np.all(np.isfinite(err))
    assert np.median(err[:, 0]) < 0.5 and np.median(err[:, 1]) < 0.5  # the requirement (median, degrees)
    assert err.max() < 1.5


@pytest.mark.parametrize("max_width_px", [960, 400], ids=["full", "downscaled"])
def test_horizon_with_lens_distortion(max_width_px: int) -> None:
    intr = Intrinsics.from_hfov(640, 360, 80.0, distortion=(-0.05, 0.01, 0.0, 0.0, 0.0))
    img = StreetRenderer(Street(seed=1)).render(intr, HEIGHT_M, D(9.0), D(-2.5), x_m=20.0, yaw_rad=D(4.0),
                                                supersample=1)
    cal = make_calibrator(CalibrationConfig(method="horizon", max_width_px=max_width_px), CameraMount(intr, HEIGHT_M))
    att = cal.estimate(img)
    assert att.ok
    # measured: 0.28/0.10 deg full size, 0.00/0.02 downscaled (without distortion, this frame: 0.12/0.09);
    # resampling the image to the ideal pinhole before LSD did worse on the simulator's frames
    assert abs(att.pitch_deg - 9.0) < 0.4 and abs(att.roll_deg + 2.5) < 0.3


def test_horizon_with_prev_smooths_causally(street_frames) -> None:
    cal = _horizon()
    p, r, img = street_frames[0]
    prev = Attitude(D(p + 0.2), D(r - 0.3), D(0.3), D(1.0), "ok", "horizon")
    raw = cal.measure(cal.segments(img), (prev.pitch_rad, prev.roll_rad))  # this frame alone, same search
    sm = cal.estimate(img, prev=prev)
    # one Kalman step per angle: between the prediction and the measurement, more certain than either
    for a, b, c in ((prev.pitch_rad, raw.pitch_rad, sm.pitch_rad), (prev.roll_rad, raw.roll_rad, sm.roll_rad)):
        assert min(a, b) - 1e-12 <= c <= max(a, b) + 1e-12
    assert sm.sigma_pitch_rad < min(raw.sigma_pitch_rad, np.hypot(prev.sigma_pitch_rad, D(0.5)))
    assert abs(sm.pitch_deg - p) < 0.5 and abs(sm.roll_deg - r) < 0.5
    # no smoothing when disabled
    assert _horizon(smooth=False).estimate(img, prev=prev).pitch_rad == pytest.approx(raw.pitch_rad, abs=1e-12)


def test_a_stale_prev_does_not_lock_the_estimate(street_frames) -> None:
    p, r, img = street_frames[1]
    for smooth in (False, True):
        stale = Attitude(D(p + 20.0), D(r + 6.0), D(0.1), D(0.2), "ok", "horizon")
        att = _horizon(smooth=smooth).estimate(img, prev=stale)
        assert abs(att.pitch_deg - p) < 0.5 and abs(att.roll_deg - r) < 0.5


def test_roll_gate() -> None:
    img = StreetRenderer(Street(seed=2)).render(INTR, HEIGHT_M, D(10.0), D(6.0), x_m=5.0, supersample=1)
    att = _horizon(max_abs_roll_deg=4.0).estimate(img)  # the report's gate
    assert att.status == "roll-gate"
    assert abs(att.roll_deg - 6.0) < 0.5  # the angles are still reported
    assert _horizon().estimate(img).ok  # the default gate (10 deg): the IPM handles the roll
    fixed = make_calibrator(CalibrationConfig(method="fixed", pitch_deg=10.0, roll_deg=-5.0, max_abs_roll_deg=4.0), CAM)
    assert fixed.estimate(img).status == "roll-gate"
    assert make_calibrator(CalibrationConfig(method="fixed", pitch_deg=10.0, roll_deg=-3.0, max_abs_roll_deg=4.0),
                           CAM).estimate(img).ok
    assert make_calibrator(CalibrationConfig(method="fixed", pitch_deg=10.0, roll_deg=-11.0), CAM).estimate(img).status \
        == "roll-gate"


def test_no_lines() -> None:
    blank = np.full((INTR.height, INTR.width, 3), 128, np.uint8)
    att = _horizon().estimate(blank)
    assert att.status == "no-lines" and np.isnan(att.pitch_rad)
    prev = Attitude(D(10.0), D(1.0), D(0.2), D(0.5), "ok", "horizon")
    held = _horizon().estimate(blank, prev=prev)
    assert held.status == "no-lines"
    assert held.pitch_rad == prev.pitch_rad and held.sigma_pitch_rad > prev.sigma_pitch_rad


def test_bad_image_raises() -> None:
    with pytest.raises(InputError, match="image"):
        _horizon().estimate(np.zeros((INTR.height, INTR.width), np.float32))
    with pytest.raises(InputError, match="640x360"):
        _horizon().estimate(np.zeros((100, 200), np.uint8))


def test_fixed_from_mount_and_config() -> None:
    mount = CameraMount(INTR, HEIGHT_M, pitch_deg=7.0, roll_deg=1.0)
    att = make_calibrator(CalibrationConfig(method="fixed"), mount).estimate(None)
    assert (att.pitch_deg, att.roll_deg, att.status) == (pytest.approx(7.0), pytest.approx(1.0), "ok")
    att = make_calibrator(CalibrationConfig(method="fixed", pitch_deg=9.0), mount).estimate(None)
    assert att.pitch_deg == pytest.approx(9.0) and att.roll_deg == pytest.approx(1.0)
    with pytest.raises(ConfigError, match="pitch_deg"):
        make_calibrator(CalibrationConfig(method="fixed"), CAM)


def test_auto_picks_fixed_when_the_mount_is_known() -> None:
    assert isinstance(make_calibrator(CalibrationConfig(), CameraMount(INTR, HEIGHT_M, pitch_deg=5.0)),
                      FixedCalibrator)
    assert isinstance(make_calibrator(CalibrationConfig(), CAM), FusedCalibrator)


def test_unknown_calibrator_raises() -> None:
    with pytest.raises(ConfigError, match=r"calibration\.method"):
        load_config(overrides={"calibration": {"method": "geocalib"}})
    cfg = CalibrationConfig().model_copy(update={"method": "geocalib"})
    with pytest.raises(ConfigError, match="supported: " + ", ".join(sorted(CALIBRATORS))):
        make_calibrator(cfg, CAM)


@pytest.mark.parametrize("pitch_deg,roll_deg", [(0.0, 0.0), (11.0, -3.0), (-7.0, 5.0), (30.0, 12.0)])
def test_attitude_from_normal_inverts_the_mount(pitch_deg: float, roll_deg: float) -> None:
    up = np.array(cam_from_level(np.float64(D(pitch_deg)), np.float64(D(roll_deg)), (0.0, 0.0, 1.0)))
    p, r = attitude_from_normal(-up * 3.7)
    assert abs(p - D(pitch_deg)) < 1e-12 and abs(r - D(roll_deg)) < 1e-12


def test_ground_flow_on_a_moving_camera() -> None:
    r = StreetRenderer(Street(seed=2, facade_y_m=None))
    cal = make_calibrator(CalibrationConfig(method="ground-flow", smooth=False), CAM)
    assert isinstance(cal, GroundFlowCalibrator)
    rng = np.random.default_rng(3)
    errs, prev = [], None
    for k in range(4):
        p, ro, yaw = rng.uniform(7.0, 14.0), rng.uniform(-3.0, 3.0), rng.uniform(-5.0, 5.0)
        img = r.render(INTR, HEIGHT_M, D(p), D(ro), x_m=2.8 * k, y_m=0.5, yaw_rad=D(yaw), supersample=1)
        att = cal.estimate(img, prev=prev)
        if k == 0:
            assert att.status == "no-previous-frame"
            continue
        assert np.isfinite(att.pitch_rad), att.status
        errs.append((att.pitch_deg - p, att.roll_deg - ro))
        prev = att
    err = np.abs(np.array(errs))
    assert np.median(err) < 0.5 and err.max() < 1.5
    # standing still: the same view again has no baseline, the normal is not observable
    again = cal.estimate(img, prev=prev)
    assert again.status in ("no-motion", "no-ground-plane")


@pytest.mark.slow
def test_calibration_on_the_simulator(tmp_path) -> None:
    sim = pytest.importorskip("fusion.sim")
    from fusion.io.sequence import load_sequence

    errs: dict[str, list[tuple[float, float]]] = {"horizon": [], "fused": []}
    for seed in (1, 2):
        root = tmp_path / f"s{seed}"
        sim.simulate(root, "set-like-sharp", seed, n_frames=8)
        seq = load_sequence(root)
        truth = sim.load_truth(root)
        for method, out in errs.items():
            cal = make_calibrator(CalibrationConfig(method=method), seq.camera)
            prev = None
            for i in range(len(seq)):
                att = cal.estimate(seq.read_image(i), prev=prev)
                prev = att
                out.append((att.pitch_rad - truth.pitch_rad[i], att.roll_rad - truth.roll_rad[i]))
    for method, e in errs.items():
        err = np.rad2deg(np.abs(np.array(e)))
        assert np.median(err[:, 0]) < 0.5 and np.median(err[:, 1]) < 0.5, method


def test_fused_uses_both_estimators_on_a_moving_camera() -> None:
    r = StreetRenderer(Street(seed=6))
    cal = make_calibrator(CalibrationConfig(method="fused"), CAM)
    assert isinstance(cal, FusedCalibrator)
    prev = None
    for k, (p, ro) in enumerate([(10.0, 1.0), (10.4, -1.5), (9.8, 2.0)]):
        img = r.render(INTR, HEIGHT_M, D(p), D(ro), x_m=2.8 * k, y_m=-1.0, supersample=1)
        att = cal.estimate(img, prev=prev)
        assert att.ok and att.method == "fused"
        assert abs(att.pitch_deg - p) < 0.5 and abs(att.roll_deg - ro) < 0.5
        assert cal.last_parts is not None
        h, g = cal.last_parts
        assert np.isfinite(h.pitch_rad) and (k == 0 or np.isfinite(g.pitch_rad))
        prev = att


@pytest.mark.parametrize("method", ["fused", "horizon", "ground-flow", "fixed"])
def test_prepared_ahead_gives_the_same_estimate(method: str) -> None:
    """``prepare`` (the work on the image alone, which the offline pass runs ahead in a thread) handed
    to ``estimate`` gives exactly the estimate of a calibrator that does it itself."""
    r = StreetRenderer(Street(seed=6))
    cfg = CalibrationConfig(method=method, pitch_deg=10.0 if method == "fixed" else None)
    a, b = make_calibrator(cfg, CAM), make_calibrator(cfg, CAM)
    pa = pb = None
    for k, (p, ro) in enumerate([(10.0, 1.0), (10.4, -1.5), (9.8, 2.0)]):
        img = r.render(INTR, HEIGHT_M, D(p), D(ro), x_m=2.8 * k, y_m=-1.0, supersample=1)
        pa = a.estimate(img, prev=pa)
        pb = b.estimate(img, prev=pb, prepared=b.prepare(img))
        assert (pa.pitch_rad, pa.roll_rad, pa.sigma_pitch_rad, pa.status) == \
            (pb.pitch_rad, pb.roll_rad, pb.sigma_pitch_rad, pb.status) or not np.isfinite(pa.pitch_rad)
    assert np.isfinite(pb.pitch_rad)


@pytest.mark.parametrize("flow_prior_from_horizon", [True, False])
def test_tracked_ahead_gives_the_same_estimate(flow_prior_from_horizon: bool) -> None:
    """The fused calibrator's ``track`` (horizon fit and ground features, which pass 1 runs a frame
    ahead in a thread) needs no estimate of an earlier frame: tracking every frame first and
    estimating afterwards gives exactly the estimates of a calibrator that does both per frame."""
    r = StreetRenderer(Street(seed=6))
    cfg = CalibrationConfig(method="fused", flow_prior_from_horizon=flow_prior_from_horizon)
    a, b = make_calibrator(cfg, CAM), make_calibrator(cfg, CAM)
    imgs = [r.render(INTR, HEIGHT_M, D(p), D(ro), x_m=2.8 * k, y_m=-1.0, supersample=1)
            for k, (p, ro) in enumerate([(10.0, 1.0), (10.4, -1.5), (9.8, 2.0), (10.2, 0.5)])]
    tracked = [b.track(img, b.prepare(img)) for img in imgs]  # all ahead of any estimate
    pa = pb = None
    for img, tr in zip(imgs, tracked, strict=True):
        pa = a.estimate(img, prev=pa)
        pb = b.estimate(img, prev=pb, tracked=tr)
        assert (pa.pitch_rad, pa.roll_rad, pa.sigma_pitch_rad, pa.sigma_roll_rad, pa.status) == \
            (pb.pitch_rad, pb.roll_rad, pb.sigma_pitch_rad, pb.sigma_roll_rad, pb.status)
    assert np.isfinite(pb.pitch_rad) and pa.status == "ok"


def test_an_innovation_past_the_gate_takes_the_measurement_with_a_sigma_that_covers_the_conflict() -> None:
    """The smoothing cannot tell a stale prediction from a wrong measurement: past INNOVATION_GATE it
    takes the measurement, with a sigma of at least half the innovation; below it, the Kalman step."""
    from frontend.attitude import INNOVATION_GATE, Attitude, kalman_step

    deg = np.pi / 180.0
    prev = Attitude(8.0 * deg, 0.0, 0.1 * deg, 0.1 * deg, "ok", "horizon")
    q = 0.5 * deg
    far = kalman_step(prev, Attitude(12.5 * deg, 0.0, 0.2 * deg, 0.2 * deg, "ok", "horizon"), q, q)
    assert 4.5 / np.hypot(0.1 ** 2 + 0.5 ** 2, 0.2) > INNOVATION_GATE  # the case is past the gate
    assert far.pitch_rad == pytest.approx(12.5 * deg, abs=1e-12)
    assert far.sigma_pitch_rad == pytest.approx(np.hypot(0.2, 2.25) * deg, rel=1e-9)
    assert far.roll_rad == pytest.approx(0.0, abs=1e-12)  # roll agreed: fused as usual
    near = kalman_step(prev, Attitude(8.6 * deg, 0.0, 0.2 * deg, 0.2 * deg, "ok", "horizon"), q, q)
    v0, v1 = (0.1 ** 2 + 0.5 ** 2), 0.2 ** 2
    assert np.rad2deg(near.pitch_rad) == pytest.approx(8.0 + v0 / (v0 + v1) * 0.6, abs=1e-9)
    assert np.rad2deg(near.sigma_pitch_rad) == pytest.approx(np.sqrt(v0 * v1 / (v0 + v1)), rel=1e-9)
