"""An orthophoto that covers the road narrowly: a window that reaches past the tile or over its nodata is
registered on the covered part (masked correlation, placements with enough of the BEV covered), the covered
share is reported, and a frame with too little cover is refused as ``no-aerial``."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from frontend.aerial import AerialWindower, best_cover, cover_at
from frontend.ipm import Bev
from frontend.localize import FrameLocalizer, LocalizeResult
from frontend.matchers.dense import DenseMatcher, masked_ncc
from fusion.core.camera import CameraMount
from fusion.core.config import AerialConfig, MatcherConfig, load_config
from fusion.core.raster import Orthophoto
from fusion.sim.cut import cut_beside_track, cut_to_corridor, with_valid

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_scene import default_camera, make_world, render_camera  # noqa: E402


# --- the masked correlation against its definition ------------------------------------------------
def test_masked_ncc_counts_only_the_covered_template_pixels() -> None:
    rng = np.random.default_rng(1)
    wf0 = rng.normal(0, 1, (30, 40, 2)).astype(np.float32)
    cov = np.ones((30, 40), np.float32)
    cov[:, 25:] = 0.0  # the window's east part is nodata
    wf = wf0 * cov[..., None]
    f = rng.normal(0, 1, (12, 10, 2)).astype(np.float32)
    m = (rng.random((12, 10)) > 0.2).astype(np.float32)
    f *= m[..., None]
    r, share = masked_ncc(wf, f, m, cov, 1.0, "local")
    for v, u in ((3, 2), (10, 18), (5, 22)):  # fully and partly covered placements
        c = cov[v:v + 12, u:u + 10] * m
        w = wf[v:v + 12, u:u + 10]
        want = (w * f * c[..., None]).sum() / np.sqrt((w * w * c[..., None]).sum() * (f * f * c[..., None]).sum())
        assert r[v, u] == pytest.approx(want, abs=1e-4)
        assert share[v, u] == pytest.approx(c.sum() / m.sum(), abs=1e-5)
    # with everything covered the masked NCC is the plain one
    r_full, s_full = masked_ncc(wf0, f, m, np.ones_like(cov), 1.0, "local")
    plain = cv2.matchTemplate(wf0, f, cv2.TM_CCORR_NORMED, mask=m)
    assert np.allclose(r_full, plain, atol=1e-4) and np.allclose(s_full, 1.0, atol=1e-5)


def _window_bev_pair(world, cut_left_m: float | None):  # noqa: ANN001, ANN202
    """A heading-up window at a path point and a BEV cut from the whole orthophoto's window by a known
    shift; with ``cut_left_m``, the window's orthophoto is nodata beyond that distance left of the path."""
    i = 150
    xy, yaw = world.path_xy[i], float(world.path_yaw[i])
    ortho = world.ortho
    if cut_left_m is not None:
        track = world.path_xy[i - 60:i + 60]
        ortho = cut_beside_track(ortho, track, cut_left_m, side=-1)  # keep the right side and cut_left_m left
    whole = AerialWindower(AerialConfig(), world.ortho, 0.1).cut_box(xy, yaw, (-12.0, 34.0, -17.0, 17.0),
                                                                       np.deg2rad(6.0))
    win = AerialWindower(AerialConfig(), ortho, 0.1).cut_box(xy, yaw, (-12.0, 34.0, -17.0, 17.0), np.deg2rad(6.0))
    o = np.array([99.5, 219.5])
    cam = np.array(win.georef.px_from_map(xy[None])[0]) + np.array([6.4, -3.7])
    M = np.hstack([np.eye(2), (cam - o)[:, None]])  # bev px -> window px
    img = cv2.warpAffine(whole.gray, M, (200, 200), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    valid = np.zeros((200, 200), np.uint8)
    cv2.fillConvexPoly(valid, np.array([[0, 0], [199, 0], [199, 120], [120, 199], [80, 199], [0, 120]], np.int32), 1)
    img[valid == 0] = 0
    return Bev(img.astype(np.uint8), valid > 0, 0.1, (float(o[0]), float(o[1]))), win, cam, M


@pytest.mark.parametrize("norm", ["global", "local"])
@pytest.mark.parametrize("refine", ["ecc", "ncc"])
def test_dense_registers_on_the_covered_part_of_the_window(norm: str, refine: str) -> None:
    world = make_world(0, size_m=120.0)
    cfg = MatcherConfig(name="dense", dense_norm=norm, dense_refine=refine)
    bev, win_full, cam, _ = _window_bev_pair(world, None)
    full = DenseMatcher(cfg).match(bev, win_full)
    bev, win, cam, M = _window_bev_pair(world, 2.0)  # the tile ends 2 m left of the path
    share = cover_at(win, bev.valid, M)
    assert 0.3 < share < 0.8  # the BEV reaches well past the tile's edge
    a = DenseMatcher(cfg).match(bev, win)
    assert np.linalg.norm(np.array(a.camera_window_px) - cam) < 0.3  # px
    # the uncovered part lowers neither the score nor its normalisation (unmasked, the score would fall to
    # about share x the whole window's); "global" divides by the covered part's own mean energy, a little
    # higher here than the whole window's
    assert a.score == pytest.approx(full.score, abs=0.1) if norm == "local" else a.score >= 0.85 * full.score
    assert a.score > share * full.score + 0.2
    assert best_cover(win, bev.valid, bev.origin_px) >= share - 0.05


@pytest.mark.parametrize("margin", [-0.03, 0.02, 0.1])
def test_a_peak_held_back_by_the_cover_limit_is_refused(margin: float) -> None:
    """``min_cover`` just below the true placement's share: the fix is found there; just above it: the best
    allowed placement sits against the limit (2-4 m off) and is refused as no-aerial, not emitted."""
    from dataclasses import replace

    from frontend.registration import Registrar
    from fusion.core.config import RegistrationConfig

    world = make_world(0, size_m=120.0)
    bev, win, cam, M = _window_bev_pair(world, 2.0)
    win = replace(win, min_cover=cover_at(win, bev.valid, M) + margin)
    a = DenseMatcher(MatcherConfig(name="dense")).match(bev, win)
    prior = win.georef.map_from_px(cam[None])[0]
    reg = Registrar(RegistrationConfig()).register(a, bev, win, prior, np.eye(2) * 9.0)
    if margin < 0:
        assert reg.status == "ok" and np.linalg.norm(np.array(a.camera_window_px) - cam) < 0.3
    else:
        assert reg.status == "no-aerial" and a.at_cover_edge


def test_no_placement_with_enough_cover_is_no_aerial() -> None:
    """A tile only 1 m wide along the road: no placement puts half of the BEV on it (the default
    ``aerial.min_valid_fraction``); a prior 500 m away has no covered ground at all."""
    world = make_world(0, size_m=120.0)
    cfg = load_config(overrides={"matcher": {"name": "dense"}})
    xy, yaw = world.path_xy[150], float(world.path_yaw[150])
    cam = default_camera()
    ortho = cut_to_corridor(world.ortho, world.path_xy, 0.5)
    img = render_camera(world, cam, *xy, yaw, np.deg2rad(12.0), 0.0)
    loc = FrameLocalizer(cfg, CameraMount(cam.intrinsics, cam.height_m, 12.0, 0.0), ortho)
    r = loc.localize(0, 0.0, img, xy, np.eye(2) * 4.0, yaw, np.deg2rad(3.0))
    assert r.status == "no-aerial" and 0.0 < r.aerial_cover < cfg.aerial.min_valid_fraction
    far = loc.localize(0, 0.0, img, xy + [500.0, 0.0], np.eye(2), yaw, 0.05)
    assert far.status == "no-aerial" and far.aerial_cover == 0.0


# --- simulated sequences: a strip along the road, a tile that ends beside it ---------------------------
@pytest.fixture(scope="module")
def sim(tmp_path_factory):  # noqa: ANN001, ANN201
    from fusion.io.sequence import load_sequence
    from fusion.sim import load_truth, simulate

    root = tmp_path_factory.mktemp("partial") / "seq"
    simulate(root, preset="set-like-sharp", seed=SIM_SEED, n_frames=(SIM_FRAMES, SIM_FRAMES))
    seq = load_sequence(root)
    return seq, load_truth(root), seq.read_aerial()


SIM_SEED, SIM_FRAMES = 3, 40


def _localize(seq, truth, ortho: Orthophoto, rows: range | None = None  # noqa: ANN001
              ) -> list[tuple[LocalizeResult, np.ndarray]]:
    """Every frame (or ``rows``) with the GPS prior and the true attitude, as benchmarks/bench_frontend.py."""
    from fusion.core.types import gps_at
    from fusion.pipeline import heading_from_track

    cfg = load_config()
    loc = FrameLocalizer(cfg, seq.camera, ortho)
    gps = seq.gps.fixes(cfg.gps)
    out = []
    for i in rows if rows is not None else range(len(seq)):
        f, t = int(seq.frames.frame[i]), float(seq.frames.t[i])
        k = int(np.flatnonzero(truth.frame == f)[0])

        class Att:
            pitch_rad, roll_rad, status = float(truth.pitch_rad[k]), float(truth.roll_rad[k]), "ok"

        prior = gps_at(gps, t)
        if prior is None:
            continue
        yaw, syaw = heading_from_track(gps, t)
        r = loc.localize(f, t, seq.read_image(i), prior[0], prior[1], yaw, syaw, attitude=Att())
        out.append((r, np.array([truth.x[k], truth.y[k]])))
    return out


def _errors(results: list[tuple[LocalizeResult, np.ndarray]]) -> np.ndarray:
    return np.array([np.linalg.norm(r.fix.xy - xy) for r, xy in results if r.fix is not None])


@pytest.mark.slow
def test_a_strip_along_the_road_keeps_the_fixes(sim) -> None:  # noqa: ANN001
    """The orthophoto cut to 15 m either side of the reference track: at least 90 % of the whole
    orthophoto's fixes, their median error within 1.5x."""
    seq, truth, ortho = sim
    track = np.stack([seq.reference.x, seq.reference.y], axis=1)
    strip = cut_to_corridor(ortho, track, 15.0)
    assert strip.valid.mean() < 0.5  # most of the orthophoto is nodata
    e_full = _errors(_localize(seq, truth, ortho))
    res = _localize(seq, truth, strip)
    e_strip = _errors(res)
    assert len(e_full) >= 10  # enough fixes for the comparison to mean something
    assert len(e_strip) >= 0.9 * len(e_full), (len(e_strip), len(e_full))
    assert np.median(e_strip) <= 1.5 * np.median(e_full), (np.median(e_strip), np.median(e_full))
    assert np.median(e_strip) < 0.5  # m
    covers = [r.aerial_cover for r, _ in res if r.fix is not None]
    assert min(covers) >= load_config().aerial.min_valid_fraction and min(covers) < 1.0


@pytest.mark.slow
def test_a_tile_that_ends_beside_the_road_gives_fixes_with_their_cover(sim) -> None:  # noqa: ANN001
    """The issue's tile: the orthophoto ends 3 m to one side of the track (nodata beyond). Frames are
    still fixed, on the covered part, with the share below 1 in the result; errors stay small."""
    seq, truth, ortho = sim
    rows = _straightest(seq, 16)
    track = np.stack([seq.reference.x, seq.reference.y], axis=1)[rows.start:rows.stop]
    tile = cut_beside_track(ortho, track, 3.0, side=1)
    full = _localize(seq, truth, ortho, rows)
    res = _localize(seq, truth, tile, rows)
    n_full, fixed = len(_errors(full)), [r for r, _ in res if r.fix is not None]
    assert n_full >= 5
    assert len(fixed) >= 0.6 * n_full, (len(fixed), n_full)
    covers = [r.aerial_cover for r in fixed]
    # at least aerial.min_valid_fraction covered, never all; mostly about 0.7 (a frame where the road turns
    # towards the tile sees more of it)
    need = load_config().aerial.min_valid_fraction
    assert all(need <= c < 1.0 for c in covers) and np.median(covers) < 0.9, covers
    assert np.median(_errors(res)) < 0.5  # m
    for r, _ in res:  # every frame reports its share
        assert np.isfinite(r.aerial_cover) and 0.0 <= r.aerial_cover < 1.0


def _straightest(seq, n: int) -> range:  # noqa: ANN001
    """The ``n`` consecutive rows whose reference track bends least (a straight stretch of road)."""
    xy = np.stack([seq.reference.x, seq.reference.y], axis=1)
    best, start = np.inf, 0
    for s in range(0, len(xy) - n + 1):
        seg = xy[s:s + n] - xy[s:s + n].mean(axis=0)
        sv = np.linalg.svd(seg, compute_uv=False)
        if sv[1] < best:
            best, start = sv[1], s
    return range(start, start + n)


def test_with_valid_zeroes_the_nodata() -> None:
    world = make_world(0, size_m=60.0)
    keep = np.zeros(world.ortho.valid.shape, bool)
    keep[:, : keep.shape[1] // 2] = True
    cut = with_valid(world.ortho, keep)
    assert not cut.valid[:, keep.shape[1] // 2:].any() and (cut.image[~keep] == 0).all()
