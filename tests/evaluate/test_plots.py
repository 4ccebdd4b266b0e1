"""fusion.plots: each plot renders a valid, non-blank PNG; the orthophoto lands where its georeference says."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from report_helpers import check_png, make_series, quadrant_ortho

from fusion.report import FrameSeries


def test_plots_render_valid_pngs(tmp_path: Path) -> None:
    from fusion.plots import write_plots

    s = make_series("set1", 40, 1)
    s.fused_offline_sigma_xy = np.full((40, 2), 0.3)
    # write_plots draws each of plot_trajectories, plot_errors, plot_sigma and plot_fix_status once
    paths = write_plots(tmp_path / "all", s, dpi=60)
    assert {p.name for p in paths} == {"trajectories.png", "errors.png", "sigma_fused_offline.png", "fix_status.png"}
    for p in paths:
        check_png(p)


def test_trajectory_plot_places_the_orthophoto_by_its_georeference(tmp_path: Path) -> None:
    from fusion.plots import plot_trajectories

    cx, cy = 690000.0, 5335000.0
    n = 30
    # a track crossing the orthophoto's centre from south-west to north-east
    truth = np.column_stack([cx - 30 + np.arange(n) * 2.0, cy - 30 + np.arange(n) * 2.0])
    s = FrameSeries("q", np.arange(n), np.arange(n) * 1.0, truth, truth + 1.0)
    img = check_png(plot_trajectories(s, tmp_path / "t.png", quadrant_ortho(cx, cy), margin_m=10, dpi=60))

    def centroid(bgr: tuple[int, int, int]) -> np.ndarray:
        m = np.all(np.abs(img.astype(int) - bgr) < 8, axis=2)
        assert m.sum() > 300, bgr
        return np.argwhere(m).mean(axis=0)  # (row, col)

    red, green, blue = centroid((0, 0, 255)), centroid((0, 255, 0)), centroid((255, 0, 0))
    assert red[1] < green[1] - 30  # west is left
    assert red[0] < blue[0] - 30  # north is up
    # without the orthophoto none of its colours appear
    plain = check_png(plot_trajectories(s, tmp_path / "p.png", dpi=60))
    assert np.count_nonzero(np.all(np.abs(plain.astype(int) - (0, 255, 0)) < 8, axis=2)) == 0


def test_plots_refuse_what_they_cannot_draw(tmp_path: Path) -> None:
    from fusion.plots import plot_errors, plot_sigma

    s = FrameSeries("x", [0, 1], [0.0, 1.0], gps_xy=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="no reference"):
        plot_errors(s, tmp_path / "e.png")
    with pytest.raises(ValueError, match="sigmas"):
        plot_sigma(s, tmp_path / "s.png")




def test_orthophoto_is_decimated_to_the_figure_but_keeps_its_extent() -> None:
    from fusion.plots import _draw_ortho

    cx, cy = 690000.0, 5335000.0
    ortho = quadrant_ortho(cx, cy)  # 400 x 400 px at 0.5 m
    got: dict[str, object] = {}

    class Ax:
        def imshow(self, img, extent, **kw):  # noqa: ANN001
            got["img"], got["extent"] = img, extent

    bounds = (cx - 100.0, cy - 100.0, cx + 100.0, cy + 100.0)
    _draw_ortho(Ax(), ortho, bounds, max_px=150)
    img = np.asarray(got["img"])
    assert max(img.shape[:2]) <= 150
    # every kept pixel is an original pixel: the quadrant colours are intact, not blended
    assert {tuple(p) for p in img.reshape(-1, 3)} <= {(255, 0, 0), (0, 255, 0), (0, 0, 255), (128, 128, 128)}
    x0, x1, y0, y1 = got["extent"]  # whole strides: the extent is that of the pixels drawn, to 1e-9 m
    k = -(-400 // 150)
    n = 400 // k * k
    assert abs((x1 - x0) - n * 0.5) < 1e-9 and abs((y1 - y0) - n * 0.5) < 1e-9
    assert abs(x0 - (cx - 100.0)) < 1e-9 and abs(y1 - (cy + 100.0)) < 1e-9
