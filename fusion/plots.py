"""PNG plots of a run, rendered with matplotlib's Agg canvas (no display, no pyplot global state).

All take a :class:`fusion.series.FrameSeries` (positions in metres in the working CRS, NaN where a
source has no position) and write one PNG; each returns the path written.

- :func:`plot_errors`: error over frame index of GPS, visual fixes and fused estimates (like the
  seed report's figure 4.4);
- :func:`plot_trajectories`: the tracks over the orthophoto, cropped to the track plus a margin;
- :func:`plot_sigma`: the fused estimate's error per axis inside its 1- and 3-sigma bands;
- :func:`plot_fix_status`: where along the track the front end produced a fix, and why not.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fusion.core.raster import Orthophoto
from fusion.io.csvtable import atomic_write_bytes
from fusion.series import FrameSeries

_STYLE: dict[str, dict[str, Any]] = {
    "truth": {"color": "#000000", "label": "reference"},
    "gps": {"color": "#1f77b4", "label": "GPS"},
    "fixes": {"color": "#2ca02c", "label": "visual fixes"},
    "fused_offline": {"color": "#d62728", "label": "fused offline"},
    "fused_online": {"color": "#ff7f0e", "label": "fused online"},
}


def _save(fig: Figure, path: str | Path, dpi: int) -> Path:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    p = Path(path)
    atomic_write_bytes(p, buf.getvalue())
    return p


def plot_errors(s: FrameSeries, path: str | Path, *, dpi: int = 110) -> Path:
    """Error (m, xy distance to the reference) over frame index for each source present."""
    if s.truth_xy is None:
        raise ValueError(f"{s.name}: no reference positions, cannot plot errors")
    fig = Figure(figsize=(9, 4))
    ax = fig.add_subplot(1, 1, 1)
    idx = np.arange(len(s))
    for src in ("gps", "fused_offline", "fused_online"):
        e = s.errors(src)
        if e is not None:
            ax.plot(idx, e, "-", lw=1.2, **_STYLE[src])
    e = s.errors("fixes")
    if e is not None:
        ok = np.isfinite(e)
        ax.plot(idx[ok], e[ok], "o-", ms=3, lw=0.8, **_STYLE["fixes"])
    ax.set_xlabel("frame index")
    ax.set_ylabel("error [m]")
    ax.set_title(f"{s.name}: position error against the reference")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return _save(fig, path, dpi)


def _track_bounds(s: FrameSeries, margin_m: float) -> tuple[float, float, float, float]:
    arrs = [a for a in (s.truth_xy, s.gps_xy, s.xy("fixes"), s.fused_offline_xy, s.fused_online_xy)
            if a is not None]
    pts = np.concatenate(arrs) if arrs else np.zeros((0, 2))
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        raise ValueError(f"{s.name}: no finite position to plot")
    x0, y0 = pts.min(axis=0) - margin_m
    x1, y1 = pts.max(axis=0) + margin_m
    return float(x0), float(y0), float(x1), float(y1)


def _map_figsize(bounds: tuple[float, float, float, float]) -> tuple[float, float]:
    """A figure size (inches) whose aspect follows the map extent, 8 inches wide, 3 to 12 tall."""
    w, h = bounds[2] - bounds[0], bounds[3] - bounds[1]
    return 8.0, max(3.0, min(12.0, 8.0 * h / max(w, 1e-9) + 1.0))


def _draw_ortho(ax: object, ortho: Orthophoto, bounds: tuple[float, float, float, float],
                max_px: int = 2000) -> None:
    """The orthophoto's pixels inside ``bounds`` (map metres), placed by its georeference, taken every
    k-th pixel so that the longer side has at most ``max_px`` (a figure is about 900 px wide: the full
    crop of a long track made matplotlib hold ~650 MiB of resampling buffers for 2000 frames)."""
    g = ortho.georef
    x0, y0, x1, y1 = bounds
    uv = g.px_from_map(np.array([[x0, y0], [x1, y1], [x0, y1], [x1, y0]]))
    c0 = int(np.clip(np.floor(uv[:, 0].min()), 0, g.width))
    c1 = int(np.clip(np.ceil(uv[:, 0].max()) + 1, 0, g.width))
    r0 = int(np.clip(np.floor(uv[:, 1].min()), 0, g.height))
    r1 = int(np.clip(np.ceil(uv[:, 1].max()) + 1, 0, g.height))
    if c1 <= c0 or r1 <= r0:
        return  # the track lies outside the orthophoto
    k = max(1, -(-max(r1 - r0, c1 - c0) // max_px))
    c1, r1 = c0 + (c1 - c0) // k * k, r0 + (r1 - r0) // k * k  # whole strides, so the extent stays exact
    if c1 <= c0 or r1 <= r0:
        return
    crop = ortho.image[r0:r1:k, c0:c1:k]
    rgb = crop[:, :, ::-1] if crop.ndim == 3 else np.repeat(crop[:, :, None], 3, axis=2)
    sub = g.sub(c0, r0, c1 - c0, r1 - r0)
    bx0, by0, bx1, by1 = sub.bounds
    ax.imshow(rgb, extent=(bx0, bx1, by0, by1), origin="upper", interpolation="bilinear", zorder=0)  # type: ignore[attr-defined]


def plot_trajectories(s: FrameSeries, path: str | Path, ortho: Orthophoto | None = None, *, margin_m: float = 15.0,
                      dpi: int = 110) -> Path:
    """Reference, GPS, visual fixes and fused tracks (metres, working CRS) over the orthophoto, cropped
    to the tracks' bounds plus ``margin_m``."""
    bounds = _track_bounds(s, margin_m)
    fig = Figure(figsize=_map_figsize(bounds))
    ax = fig.add_subplot(1, 1, 1)
    if ortho is not None:
        _draw_ortho(ax, ortho, bounds)
    for src in ("truth", "gps", "fused_offline", "fused_online"):
        xy = s.truth_xy if src == "truth" else s.xy(src)
        if xy is not None:
            ax.plot(xy[:, 0], xy[:, 1], "-", lw=1.5 if src != "gps" else 1.0, zorder=2, **_STYLE[src])
    fx = s.xy("fixes")
    if fx is not None:
        ax.plot(fx[:, 0], fx[:, 1], "o", ms=4, mec="white", mew=0.5, zorder=3, **_STYLE["fixes"])
    ax.set_xlim(bounds[0], bounds[2])
    ax.set_ylim(bounds[1], bounds[3])
    ax.set_aspect("equal")
    ax.set_xlabel("easting [m]")
    ax.set_ylabel("northing [m]")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.set_title(f"{s.name}: trajectories")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return _save(fig, path, dpi)


def plot_sigma(s: FrameSeries, path: str | Path, *, source: str = "fused_offline", dpi: int = 110) -> Path:
    """Per axis (x east, y north): the fused estimate's error (m, estimate - reference) inside its
    +-1 sigma and +-3 sigma bands over frame index; without a reference, the sigmas alone."""
    xy = s.xy(source)
    sig = s.fused_offline_sigma_xy if source == "fused_offline" else s.fused_online_sigma_xy
    if xy is None or sig is None:
        raise ValueError(f"{s.name}: {source} positions and sigmas are needed for a sigma plot")
    idx = np.arange(len(s))
    fig = Figure(figsize=(9, 5))
    for k, axis in enumerate(("x (east)", "y (north)")):
        ax = fig.add_subplot(2, 1, k + 1)
        ax.fill_between(idx, -3 * sig[:, k], 3 * sig[:, k], color="#d62728", alpha=0.12, lw=0, label="±3σ")
        ax.fill_between(idx, -sig[:, k], sig[:, k], color="#d62728", alpha=0.25, lw=0, label="±1σ")
        if s.truth_xy is not None:
            ax.plot(idx, xy[:, k] - s.truth_xy[:, k], "-", lw=1.0, color="#000000", label="error")
        ax.axhline(0, color="0.5", lw=0.5)
        ax.set_ylabel(f"{axis} [m]")
        ax.grid(alpha=0.3)
        if k == 0:
            ax.set_title(f"{s.name}: {source.replace('_', ' ')} error and its sigma bands")
            ax.legend(loc="upper right", fontsize=8, ncol=3)
    fig.axes[-1].set_xlabel("frame index")
    fig.tight_layout()
    return _save(fig, path, dpi)


def plot_fix_status(s: FrameSeries, path: str | Path, ortho: Orthophoto | None = None, *, margin_m: float = 15.0,
                    dpi: int = 110) -> Path:
    """Each frame at its position (reference, else fused, else GPS), coloured by its fix status."""
    if s.fix_status is None:
        raise ValueError(f"{s.name}: no fix status to plot")
    where = next((a for a in (s.truth_xy, s.fused_offline_xy, s.fused_online_xy, s.gps_xy) if a is not None), None)
    if where is None:
        raise ValueError(f"{s.name}: no positions to place the frames")
    bounds = _track_bounds(s, margin_m)
    fig = Figure(figsize=_map_figsize(bounds))
    ax = fig.add_subplot(1, 1, 1)
    if ortho is not None:
        _draw_ortho(ax, ortho, bounds)
    ax.plot(where[:, 0], where[:, 1], "-", color="0.4", lw=0.8, zorder=1)
    statuses = sorted(set(s.fix_status), key=lambda v: (v != "ok", v))
    palette = ["#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf", "#1f77b4"]
    st = np.array(s.fix_status)
    for i, name in enumerate(statuses):
        m = st == name
        color = palette[0] if name == "ok" else palette[1 + (i % (len(palette) - 1))]
        ax.plot(where[m, 0], where[m, 1], "o", ms=5 if name == "ok" else 4, color=color, mec="white", mew=0.4,
                zorder=3, label=f"{name} ({int(m.sum())})")
    ax.set_xlim(bounds[0], bounds[2])
    ax.set_ylim(bounds[1], bounds[3])
    ax.set_aspect("equal")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.set_xlabel("easting [m]")
    ax.set_ylabel("northing [m]")
    ax.set_title(f"{s.name}: visual fix status along the track")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return _save(fig, path, dpi)


def write_plots(out_dir: str | Path, s: FrameSeries, ortho: Orthophoto | None = None, *,
                dpi: int = 110) -> list[Path]:
    """Every plot the data allows, into ``out_dir`` (trajectories.png, errors.png,
    sigma_fused_offline.png / sigma_fused_online.png, fix_status.png); returns the paths written."""
    out = Path(out_dir)
    paths = [plot_trajectories(s, out / "trajectories.png", ortho, dpi=dpi)]
    if s.truth_xy is not None:
        paths.append(plot_errors(s, out / "errors.png", dpi=dpi))
    for src, sig in (("fused_offline", s.fused_offline_sigma_xy), ("fused_online", s.fused_online_sigma_xy)):
        if s.xy(src) is not None and sig is not None:
            paths.append(plot_sigma(s, out / f"sigma_{src}.png", source=src, dpi=dpi))
    if s.fix_status is not None:
        paths.append(plot_fix_status(s, out / "fix_status.png", ortho, dpi=dpi))
    return paths
