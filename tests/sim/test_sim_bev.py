"""IPM of a rendered frame recovers the ground: the metric bird's-eye view built with the true pose
registers against the orthophoto (another rendition: other texture, light, cars) at zero offset."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from frontend.ipm import PinholeIpm
from fusion.core.camera import Intrinsics
from fusion.core.config import IpmConfig
from fusion.sim import PRESETS, Effects, FrameRenderer, World, render_aerial


@pytest.mark.parametrize("seed", [0, 1])
def test_bev_of_a_frame_registers_on_the_orthophoto_at_zero_offset(seed: int) -> None:
    world = World.generate(PRESETS["demo"], np.random.default_rng(seed))
    # stand 9 m before a stop line: stop line, zebra or junction markings ahead
    s = world.stop_s[0] - 9.0
    xy_l = world.drive.at(s)[0]
    yaw = float(world.drive.heading(s)[0])
    x, y = world.to_map(xy_l[None])[0]
    intr = Intrinsics.from_hfov(640, 360, 90.0)
    pitch, roll, h = np.deg2rad(11.0), np.deg2rad(2.0), 2.0
    img = FrameRenderer(world, intr, cars=[]).render(x, y, yaw, pitch, roll, h, Effects(),
                                                      np.random.default_rng(0))
    cfg = IpmConfig(gsd_m=0.05, near_m=3.0, far_m=15.0, half_width_m=6.0)
    bev = PinholeIpm(cfg, intr, h).project(img, pitch, roll)
    # the orthophoto resampled on the same BEV grid, with a 1.5 m search margin on every side
    ortho = render_aerial(world, 0.05, bounds_map=(x - 25, y - 25, x + 25, y + 25))
    m_px = 30
    hh, ww = bev.image.shape[:2]
    uu, vv = np.meshgrid(np.arange(-m_px, ww + m_px, dtype=np.float64), np.arange(-m_px, hh + m_px, dtype=np.float64))
    g = bev.ground_from_px(np.stack([uu.ravel(), vv.ravel()], 1))
    c, s_ = np.cos(yaw), np.sin(yaw)
    pm = np.stack([x + c * g[:, 0] - s_ * g[:, 1], y + s_ * g[:, 0] + c * g[:, 1]], 1)
    uv = ortho.georef.px_from_map(pm).astype(np.float32)
    aer = cv2.remap(ortho.image, uv[:, 0].reshape(uu.shape), uv[:, 1].reshape(uu.shape), cv2.INTER_LINEAR)
    # high-passed grey levels: the renditions differ in light and shadows, not in where markings are
    a = cv2.cvtColor(aer, cv2.COLOR_BGR2GRAY).astype(np.float32)
    b = cv2.cvtColor(bev.image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    a -= cv2.GaussianBlur(a, (0, 0), 8.0)
    b -= cv2.GaussianBlur(b, (0, 0), 8.0)
    # the template: the BEV's fully valid middle band (the near corners see nothing)
    rows = np.nonzero(bev.valid.all(1))[0]
    assert len(rows) > 60
    tpl = b[rows[0]:rows[-1] + 1]
    score = cv2.matchTemplate(a[rows[0]:rows[-1] + 1 + 2 * m_px], tpl, cv2.TM_CCOEFF_NORMED)
    dv, du = np.unravel_index(int(np.argmax(score)), score.shape)
    off_m = np.hypot(du - m_px, dv - m_px) * cfg.gsd_m
    print(f"seed {seed}: peak NCC {score.max():.2f} at offset {off_m:.2f} m")
    assert score.max() > 0.3
    assert off_m <= 0.1  # two BEV pixels
