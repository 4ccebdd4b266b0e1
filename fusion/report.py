"""The report's tables: visual fixes against GPS (the seed report's table 4.1), frame counts (table
4.2), recall and error statistics of GPS, visual fixes and the fused estimates, fix-status counts.

Input is one :class:`FrameSeries` per sequence: per-frame arrays aligned on the frames of
frames.csv, positions in metres in the working CRS, NaN rows where a source has no position for a
frame. Definitions:

- *error* of a source at a frame: the xy distance to the reference (truth) there, metres;
- *table 4.1*: over the frames that have a visual fix (and truth and GPS), the mean and median
  error of the fixes and of GPS, and ``improvement = (gps - fix) / gps * 100`` on the mean and on
  the median. The report's *Total* row is the unweighted mean of the per-set figures, improvement
  percentages included (its published numbers reproduce so: mean of 68.28, 1.81, 87.61, 70.63 is
  57.08); :func:`metrics_json` gives that row as ``total_report_style`` and, beside it, the same
  figures pooled over all frames of all sequences (``total_pooled``);
- *recall* at 0.5/1/2/5 m: the share of ALL frames with truth where the source is within the
  threshold; a frame without a fix (or without a fused estimate) counts as not recalled.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusion.evaluate import ErrorStats, EvaluationResult, recall
from fusion.io.csvtable import atomic_write_text
from fusion.series import SOURCES, FrameSeries

THRESHOLDS_M = (0.5, 1.0, 2.0, 5.0)
_LABELS = {"gps": "GPS", "fixes": "visual fixes", "fused_offline": "fused offline", "fused_online": "fused online"}


def _q(value: float | int, unit: str) -> dict[str, object]:
    v = float(value)
    return {"value": None if math.isnan(v) else v, "unit": unit}


def interpolate_xy(t_src_s: np.ndarray, xy_src_m: np.ndarray, t_query_s: np.ndarray,
                   max_gap_s: float | None = None) -> np.ndarray:
    """Linear interpolation of a track (M,) times / (M, 2) metres at (N,) query times -> (N, 2) metres;
    NaN outside the track's time span and, with ``max_gap_s``, inside gaps longer than that."""
    ts = np.asarray(t_src_s, dtype=np.float64)
    xy = np.asarray(xy_src_m, dtype=np.float64)
    tq = np.asarray(t_query_s, dtype=np.float64)
    out = np.full((len(tq), 2), np.nan)
    if len(ts) == 0:
        return out
    inside = (tq >= ts[0]) & (tq <= ts[-1])
    for k in range(2):
        out[inside, k] = np.interp(tq[inside], ts, xy[:, k])
    if max_gap_s is not None and len(ts) > 1:
        j = np.clip(np.searchsorted(ts, tq, side="right"), 1, len(ts) - 1)
        gap = ts[j] - ts[j - 1]
        exact = np.isin(tq, ts)
        out[(gap > max_gap_s) & ~exact] = np.nan
    return out


# ---------------------------------------------------------------------------------------------
# per-sequence figures
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FixVsGps:
    """Table 4.1 for one set: errors (m) over ``n`` frames with a fix, truth and GPS; improvement (%)."""

    n: int
    fix_mean: float
    fix_median: float
    gps_mean: float
    gps_median: float

    @property
    def improvement_mean_pct(self) -> float:
        return _improvement(self.gps_mean, self.fix_mean)

    @property
    def improvement_median_pct(self) -> float:
        return _improvement(self.gps_median, self.fix_median)

    def to_json(self) -> dict[str, object]:
        return {"n_frames": self.n, "fix_mean": _q(self.fix_mean, "m"), "fix_median": _q(self.fix_median, "m"),
                "gps_mean": _q(self.gps_mean, "m"), "gps_median": _q(self.gps_median, "m"),
                "improvement_mean": _q(self.improvement_mean_pct, "%"),
                "improvement_median": _q(self.improvement_median_pct, "%")}


def _improvement(gps_err: float, fix_err: float) -> float:
    """The report's improvement: (gps_err - fix_err) / gps_err * 100 (percent)."""
    if not (gps_err > 0):
        return math.nan
    return (gps_err - fix_err) / gps_err * 100.0


def fix_vs_gps(gps_err_m: np.ndarray, fix_err_m: np.ndarray) -> FixVsGps:
    """Table 4.1 figures from per-frame errors (N,), metres; frames where either is NaN are left out."""
    g = np.asarray(gps_err_m, dtype=np.float64)
    f = np.asarray(fix_err_m, dtype=np.float64)
    m = np.isfinite(g) & np.isfinite(f)
    if not np.any(m):
        return FixVsGps(0, math.nan, math.nan, math.nan, math.nan)
    return FixVsGps(int(m.sum()), float(np.mean(f[m])), float(np.median(f[m])), float(np.mean(g[m])),
                    float(np.median(g[m])))


def combine_report_style(rows: list[FixVsGps]) -> dict[str, float]:
    """The seed report's Total row: the unweighted mean over sets of each per-set figure, improvement
    percentages included (not the improvement of the mean errors)."""
    use = [r for r in rows if r.n > 0]
    if not use:
        return {k: math.nan for k in ("fix_mean", "fix_median", "gps_mean", "gps_median", "improvement_mean",
                                      "improvement_median")}
    return {"fix_mean": float(np.mean([r.fix_mean for r in use])),
            "fix_median": float(np.mean([r.fix_median for r in use])),
            "gps_mean": float(np.mean([r.gps_mean for r in use])),
            "gps_median": float(np.mean([r.gps_median for r in use])),
            "improvement_mean": float(np.mean([r.improvement_mean_pct for r in use])),
            "improvement_median": float(np.mean([r.improvement_median_pct for r in use]))}


@dataclass
class SequenceMetrics:
    """Every figure of one sequence (or of several pooled)."""

    name: str
    n_frames: int
    n_with_truth: int
    n_with_fix: int
    n_localised: dict[str, int]
    table_4_1: FixVsGps
    recall: dict[str, dict[float, float]]
    errors: dict[str, ErrorStats]
    fix_status: dict[str, int]
    sources: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, object]:
        return {
            "name": self.name,
            "frames": {"total": self.n_frames, "with_truth": self.n_with_truth, "with_visual_fix": self.n_with_fix,
                       "with_visual_fix_share": _q(100.0 * self.n_with_fix / self.n_frames if self.n_frames
                                                   else math.nan, "%"),
                       "localised": dict(self.n_localised),
                       "localised_share": {k: _q(100.0 * v / self.n_frames if self.n_frames else math.nan, "%")
                                           for k, v in self.n_localised.items()}},
            "fixes_vs_gps": self.table_4_1.to_json(),
            "recall": {s: {f"{th:g}m": _q(100.0 * v, "%") for th, v in r.items()} for s, r in self.recall.items()},
            "errors": {s: e.to_json() for s, e in self.errors.items()},
            "fix_status": dict(self.fix_status),
            "sources": list(self.sources),
        }


def sequence_metrics(s: FrameSeries, thresholds: tuple[float, ...] = THRESHOLDS_M) -> SequenceMetrics:
    """All figures of one sequence (see the module docstring for the definitions)."""
    sources = [src for src in SOURCES if s.xy(src) is not None]
    truth_ok = np.zeros(len(s), bool) if s.truth_xy is None else np.all(np.isfinite(s.truth_xy), axis=1)
    has_fix = s.has_fix()
    localised = {}
    for src in ("fused_offline", "fused_online"):
        xy = s.xy(src)
        if xy is not None:
            localised[src] = int(np.all(np.isfinite(xy), axis=1).sum())
    rec: dict[str, dict[float, float]] = {}
    errs: dict[str, ErrorStats] = {}
    for src in sources:
        e = s.errors(src)
        if e is None:
            continue
        rec[src] = recall(e[truth_ok], thresholds)
        errs[src] = ErrorStats.of(e[truth_ok & np.isfinite(e)])
    g, f = s.errors("gps"), s.errors("fixes")
    t41 = fix_vs_gps(g, f) if (g is not None and f is not None) else FixVsGps(0, *(math.nan,) * 4)
    status = dict(Counter(s.fix_status)) if s.fix_status is not None else (
        {"ok": int(has_fix.sum()), "none": int((~has_fix).sum())} if s.fix_xy is not None else {})
    return SequenceMetrics(s.name, len(s), int(truth_ok.sum()), int(has_fix.sum()), localised, t41, rec, errs,
                           dict(sorted(status.items())), sources)


def pool(series: list[FrameSeries], name: str = "pooled") -> FrameSeries:
    """All frames of several sequences as one series (frame ids kept; sources absent anywhere are
    absent here, a source missing in one sequence becomes NaN rows there)."""
    def cat(attr: str) -> np.ndarray | None:
        vals = [getattr(s, attr) for s in series]
        if all(v is None for v in vals):
            return None
        return np.concatenate([v if v is not None else np.full((len(s), 2), np.nan)
                               for v, s in zip(vals, series, strict=True)])

    status = None
    if any(s.fix_status is not None for s in series):
        status = []
        for s in series:
            status += s.fix_status if s.fix_status is not None else (
                ["ok" if h else "none" for h in s.has_fix()])
    return FrameSeries(name, np.concatenate([s.frame for s in series]), np.concatenate([s.t for s in series]),
                       cat("truth_xy"), cat("gps_xy"), cat("fix_xy"), status, cat("fused_offline_xy"),
                       cat("fused_online_xy"))


# ---------------------------------------------------------------------------------------------
# JSON and markdown
# ---------------------------------------------------------------------------------------------
def metrics_json(series: list[FrameSeries] | FrameSeries, thresholds: tuple[float, ...] = THRESHOLDS_M,
                 extra: dict[str, object] | None = None) -> dict[str, object]:
    """Every figure, each with its unit: per sequence, the report-style total and the pooled total."""
    lst = [series] if isinstance(series, FrameSeries) else list(series)
    per = [sequence_metrics(s, thresholds) for s in lst]
    out: dict[str, object] = {"sequences": [m.to_json() for m in per]}
    if lst:
        rs = combine_report_style([m.table_4_1 for m in per])
        out["total_report_style"] = {
            "what": "unweighted mean over sequences of the per-sequence figures (the seed report's Total row)",
            **{k: _q(v, "%" if k.startswith("improvement") else "m") for k, v in rs.items()},
            "n_sequences": len([m for m in per if m.table_4_1.n > 0])}
        out["total_pooled"] = sequence_metrics(pool(lst, "total"), thresholds).to_json()
    if extra:
        out.update(extra)
    return out


def _f(v: float, nd: int = 2, suffix: str = "") -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}{suffix}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out + [""]


def report_markdown(series: list[FrameSeries] | FrameSeries, *, title: str = "skyfix report",
                    thresholds: tuple[float, ...] = THRESHOLDS_M, notes: list[str] | None = None,
                    extra_sections: list[str] | None = None) -> str:
    """The readable report: fixes vs GPS (table 4.1), frame counts (4.2), recall, errors over all
    frames, fix status. Figures in metres and percent, units in the headers."""
    lst = [series] if isinstance(series, FrameSeries) else list(series)
    per = [sequence_metrics(s, thresholds) for s in lst]
    tot = sequence_metrics(pool(lst, "total"), thresholds) if len(lst) > 1 else None
    md = [f"# {title}", ""]
    md += [f"{len(lst)} sequence(s), {sum(m.n_frames for m in per)} frames. Errors are xy distances to the "
           "reference in metres.", ""]

    md += ["## Visual fixes against GPS (as the seed report's table 4.1)", "",
           "Over the frames with a visual fix; improvement = (GPS error - fix error) / GPS error.", ""]
    rows = []
    for m in per:
        r = m.table_4_1
        rows.append([m.name, str(r.n), _f(r.fix_mean), _f(r.fix_median), _f(r.gps_mean), _f(r.gps_median),
                     _f(r.improvement_mean_pct, 2, " %"), _f(r.improvement_median_pct, 2, " %")])
    if len(per) > 1:
        rs = combine_report_style([m.table_4_1 for m in per])
        rows.append(["Total (mean of sets)", "", _f(rs["fix_mean"]), _f(rs["fix_median"]), _f(rs["gps_mean"]),
                     _f(rs["gps_median"]), _f(rs["improvement_mean"], 2, " %"),
                     _f(rs["improvement_median"], 2, " %")])
        if tot is not None:
            r = tot.table_4_1
            rows.append(["Total (pooled frames)", str(r.n), _f(r.fix_mean), _f(r.fix_median), _f(r.gps_mean),
                         _f(r.gps_median), _f(r.improvement_mean_pct, 2, " %"),
                         _f(r.improvement_median_pct, 2, " %")])
    md += _table(["set", "frames with fix", "fix mean [m]", "fix median [m]", "GPS mean [m]", "GPS median [m]",
                  "improvement mean", "improvement median"], rows)

    md += ["## Frame counts (as table 4.2)", ""]
    rows = []
    for m in per + ([tot] if tot is not None else []):
        share = 100.0 * m.n_with_fix / m.n_frames if m.n_frames else math.nan
        off = m.n_localised.get("fused_offline")
        on = m.n_localised.get("fused_online")
        rows.append([m.name, str(m.n_frames), f"{m.n_with_fix} ({_f(share, 1, ' %')})",
                     "–" if off is None else str(off), "–" if on is None else str(on)])
    md += _table(["set", "total frames", "frames with a visual fix", "localised (fused offline)",
                  "localised (fused online)"], rows)

    md += ["## Recall over all frames", "",
           "Share of all frames with a reference within each distance; a frame without a fix or estimate "
           "counts as missed.", ""]
    rows = []
    for m in per + ([tot] if tot is not None else []):
        for src, rec in m.recall.items():
            rows.append([m.name, _LABELS[src], *(_f(100 * rec[th], 1, " %") for th in thresholds)])
    md += _table(["set", "source", *(f"<= {th:g} m" for th in thresholds)], rows)

    md += ["## Errors over all frames with an estimate", ""]
    rows = []
    for m in per + ([tot] if tot is not None else []):
        for src, e in m.errors.items():
            rows.append([m.name, _LABELS[src], str(e.n), _f(e.mean), _f(e.median), _f(e.rmse), _f(e.p95), _f(e.max)])
    md += _table(["set", "source", "frames", "mean [m]", "median [m]", "rmse [m]", "p95 [m]", "max [m]"], rows)

    statuses = sorted({k for m in per for k in m.fix_status})
    if statuses:
        md += ["## Visual fix status", ""]
        rows = [[m.name, *(str(m.fix_status.get(k, 0)) for k in statuses)] for m in per]
        if tot is not None:
            rows.append([tot.name, *(str(tot.fix_status.get(k, 0)) for k in statuses)])
        md += _table(["set", *statuses], rows)
    for sec in extra_sections or []:
        md += [sec.rstrip(), ""]
    if notes:
        md += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(md)


def write_report(out_dir: str | Path, series: list[FrameSeries] | FrameSeries, *, title: str = "skyfix report",
                 extra_json: dict[str, object] | None = None, notes: list[str] | None = None,
                 extra_sections: list[str] | None = None) -> tuple[Path, Path]:
    """Write ``metrics.json`` and ``report.md`` into ``out_dir`` (atomically); returns both paths."""
    out = Path(out_dir)
    js = metrics_json(series, extra=extra_json)
    mpath, rpath = out / "metrics.json", out / "report.md"
    atomic_write_text(mpath, json.dumps(js, indent=2, allow_nan=False) + "\n")
    atomic_write_text(rpath, report_markdown(series, title=title, notes=notes, extra_sections=extra_sections))
    return mpath, rpath


# ---------------------------------------------------------------------------------------------
# from a run (the pipeline calls these)
# ---------------------------------------------------------------------------------------------
def _estimates_xy(frames: np.ndarray, estimates: list | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(N, 2) positions and (N, 2) sigmas of ``estimates`` (Estimate records) on ``frames``; NaN rows
    for frames without one; (None, None) when there are no estimates at all."""
    if not estimates:
        return None, None
    pos = {int(e.frame): k for k, e in enumerate(estimates)}
    xy = np.full((len(frames), 2), np.nan)
    sig = np.full((len(frames), 2), np.nan)
    for i, f in enumerate(frames):
        k = pos.get(int(f))
        if k is not None:
            e = estimates[k]
            xy[i] = (e.x, e.y)
            sig[i] = (math.sqrt(e.cov[0, 0]), math.sqrt(e.cov[1, 1]))
    return xy, sig


def series_from_run(seq: object, *, statuses: list | None = None, offline: list | None = None,
                    online: list | None = None, name: str | None = None,
                    ref_max_gap_s: float | None = None) -> FrameSeries:
    """A :class:`FrameSeries` from a loaded sequence (``fusion.io.sequence.Sequence``) and a run's
    records: ``statuses`` (``fusion.io.run.FrameStatus`` per frame), ``offline`` / ``online``
    (``Estimate`` lists). The reference and the GPS track are interpolated linearly at frame times
    (exact where times coincide); the reference is NaN in gaps longer than ``ref_max_gap_s``
    (default: 5 x its median step, at least 1 s) and outside its span."""
    frames = np.asarray(seq.frames.frame)  # type: ignore[attr-defined]
    t = np.asarray(seq.frames.t, dtype=np.float64)  # type: ignore[attr-defined]
    truth = None
    ref = seq.reference  # type: ignore[attr-defined]
    if ref is not None and len(ref.t):
        gap = ref_max_gap_s
        if gap is None:
            gap = max(1.0, 5.0 * float(np.median(np.diff(ref.t)))) if len(ref.t) > 1 else 1.0
        truth = interpolate_xy(ref.t, np.column_stack([ref.x, ref.y]), t, max_gap_s=gap)
    gps = None
    g = seq.gps  # type: ignore[attr-defined]
    if g is not None and len(g.t):
        gps = interpolate_xy(g.t, np.column_stack([g.x, g.y]), t)
    fix_xy = None
    status = None
    if statuses:
        by_frame = {int(s.frame): s for s in statuses}
        fix_xy = np.full((len(frames), 2), np.nan)
        status = []
        for i, f in enumerate(frames):
            s = by_frame.get(int(f))
            status.append("not-run" if s is None else s.status)
            if s is not None and s.fix is not None and s.status == "ok":
                fix_xy[i] = (s.fix.x, s.fix.y)
    off_xy, off_sig = _estimates_xy(frames, offline)
    on_xy, on_sig = _estimates_xy(frames, online)
    return FrameSeries(name or getattr(seq.meta, "name", "") or Path(seq.root).name,  # type: ignore[attr-defined]
                       frames, t, truth, gps, fix_xy, status, off_xy, on_xy, off_sig, on_sig)


def _headline(m: SequenceMetrics, ate_json: dict[str, object] | None) -> dict[str, object]:
    """The few figures a run summary prints (each {'value', 'unit'})."""
    out: dict[str, object] = {}
    if ate_json is not None:
        for k in ("rmse", "median", "p95"):
            out[f"ate_{k}"] = ate_json[k]
    fused = "fused_offline" if "fused_offline" in m.errors else ("fused_online" if "fused_online" in m.errors else None)
    if fused is not None:
        for th in (1.0, 2.0):
            out[f"recall_{th:g}m"] = _q(100.0 * m.recall[fused][th], "%")
    if "gps" in m.errors:
        out["gps_error_median"] = _q(m.errors["gps"].median, "m")
    if m.n_frames:
        out["frames_with_fix"] = _q(100.0 * m.n_with_fix / m.n_frames, "%")
    # a summary line formats each value as a number: leave out what is undefined
    return {k: v for k, v in out.items() if isinstance(v, dict) and v.get("value") is not None}


def _evaluate_estimates(s: FrameSeries, ests: list, seq: object, notes: list[str], label: str, *,
                        align: str = "none", max_dt_s: float = 0.05, est_path: str = "") -> EvaluationResult | None:
    """ATE / RPE of ``ests`` (Estimate records) against the series' reference (at frame times), or None
    without either; a failure (degenerate case) becomes a note instead of losing the run's outputs."""
    from fusion.evaluate import evaluate
    from fusion.io.trajectory import Trajectory, trajectory_from_estimates

    if not ests or s.truth_xy is None:
        return None
    ok = np.all(np.isfinite(s.truth_xy), axis=1)
    crs = seq.working.name  # type: ignore[attr-defined]
    ref_tr = Trajectory(s.t[ok], s.truth_xy[ok], crs=crs, source="reference.csv")
    est_tr = trajectory_from_estimates(ests, crs)
    try:
        return evaluate(est_tr, ref_tr, align=align, max_dt_s=max_dt_s, dims=2, est_path=est_path or label,
                        ref_path="reference.csv (interpolated at frame times)")
    except Exception as e:  # noqa: BLE001 - a degenerate evaluation must not lose the run's other outputs
        notes.append(f"{_LABELS.get(label, label)}: trajectory evaluation failed: {e}")
        return None


def run_notes(summary: object) -> list[str]:
    """The notes a run prints (``RunSummary.notes``, then its ``diagnostics()``): its report and
    metrics.json carry them too."""
    notes = [str(n) for n in (getattr(summary, "notes", None) or [])]
    diagnostics = getattr(summary, "diagnostics", None)
    if callable(diagnostics):
        notes += [str(n) for n in diagnostics()]
    return notes


def evaluate_run(out: str | Path, seq: object, summary: object, cfg: object) -> dict[str, object]:
    """Evaluate one run (``skyfix smooth`` / ``filter``) against the sequence's reference: write
    ``metrics.json``, ``report.md`` and the plots into ``out``; return the headline figures (each
    {'value', 'unit'}) for the run summary. ``summary`` is the pipeline's RunSummary (statuses,
    estimates, mode, notes); ``cfg`` the run's Config (``cfg.evaluate.align``, ``max_dt_s``). The
    run's notes (:func:`run_notes`) and the evaluation's own are in both files."""
    out = Path(out)
    mode = str(getattr(summary, "mode", ""))
    online = mode.startswith("filter") or "online" in mode
    ests = list(getattr(summary, "estimates", []) or [])
    s = series_from_run(seq, statuses=list(getattr(summary, "statuses", []) or []),
                        offline=None if online else ests, online=ests if online else None)
    notes = run_notes(summary)
    ate_json = None
    evaluation: dict[str, object] | None = None
    ev_cfg = getattr(cfg, "evaluate", None)
    res = _evaluate_estimates(s, ests, seq, notes, "fused_online" if online else "fused_offline",
                              align=str(getattr(ev_cfg, "align", "none")),
                              max_dt_s=float(getattr(ev_cfg, "max_dt_s", 0.05)), est_path=str(out / "trajectory.csv"))
    if res is not None:
        evaluation = res.to_json()
        ate_json = res.ate.to_json()
    if s.truth_xy is not None:
        notes.append("the reference is interpolated linearly at frame times")
    m = sequence_metrics(s)
    extra: dict[str, object] = {"run": {"mode": mode, "folder": str(out)}}
    if evaluation is not None:
        extra["evaluation"] = evaluation
    head = _headline(m, ate_json)
    extra["headline"] = head
    found, sections = _run_findings(summary)
    extra.update(found)
    if res is not None:
        sections.append("## Trajectory error (ATE / RPE)\n\n```\n" + res.to_text() + "\n```")
    _plots_for(out, s, seq, notes)
    extra["notes"] = notes
    write_report(out, s, title=f"skyfix {mode}: {s.name}", extra_json=extra, notes=notes, extra_sections=sections)
    return head


def _run_findings(summary: object) -> tuple[dict[str, object], list[str]]:
    """What the run found beyond its errors, for both reports: metrics.json entries (``integrity``,
    ``camera_height``) and the report's markdown sections."""
    js: dict[str, object] = {}
    sections: list[str] = []
    integrity = getattr(summary, "integrity", None)
    if integrity is not None:
        js["integrity"] = integrity.to_json()
        sections.append(integrity.markdown())
    height = getattr(summary, "camera_height", None)
    if height:
        js["camera_height"] = height
    return js, sections


def write_integrity_report(out: str | Path, summary: object, *, title: str) -> tuple[Path, Path]:
    """``metrics.json`` and ``report.md`` of a run without a reference: what it did and its integrity
    report (``summary.integrity``, backend.integrity) and the run's notes (:func:`run_notes`), written
    atomically; returns both paths."""
    out = Path(out)
    notes = run_notes(summary)
    js: dict[str, object] = {"run": {"mode": str(getattr(summary, "mode", "")), "folder": str(out),
                                     "frames": int(getattr(summary, "n_frames", 0))}, "notes": notes}
    md = [f"# {title}", "", "No reference: the figures below are the measurements' agreement with each other.", ""]
    found, sections = _run_findings(summary)
    js.update(found)
    md += sections
    if notes:
        md += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    mpath, rpath = out / "metrics.json", out / "report.md"
    atomic_write_text(mpath, json.dumps(js, indent=2, allow_nan=False) + "\n")
    atomic_write_text(rpath, "\n".join(md).rstrip() + "\n")
    return mpath, rpath


def _plots_for(out: Path, s: FrameSeries, seq: object, notes: list[str]) -> list[Path]:
    from fusion.plots import write_plots

    ortho = None
    try:
        if getattr(seq, "aerial_path", None) is not None:
            ortho = seq.read_aerial()  # type: ignore[attr-defined]
    except Exception as e:  # noqa: BLE001 - plots without the orthophoto are still worth having
        notes.append(f"orthophoto not drawn: {e}")
    try:
        return write_plots(out, s, ortho)
    except ValueError as e:  # e.g. no finite position at all: the tables are still written
        notes.append(f"plots not drawn: {e}")
        return []


@dataclass
class DemoReport:
    """What :func:`write_demo_report` wrote: ``path`` (report.md), the printed ``table_text``, ``metrics``."""

    path: Path
    table_text: str
    metrics: dict[str, object]


def demo_table_text(s: FrameSeries, thresholds: tuple[float, ...] = THRESHOLDS_M) -> str:
    """A plain-text table for a terminal: per source, frames with a position, error mean / median /
    p95 (m) and recall; then the report's comparison of fixes and GPS."""
    m = sequence_metrics(s, thresholds)
    head = (f"{'source':<15}{'frames':>9}{'mean m':>9}{'median m':>10}{'p95 m':>8}"
            + "".join(f"{'<=' + format(th, 'g') + ' m':>9}" for th in thresholds))
    lines = [head, "-" * len(head)]
    for src in SOURCES:
        if src not in m.errors:
            continue
        e = m.errors[src]
        r = m.recall[src]
        lines.append(f"{_LABELS[src]:<15}{f'{e.n}/{m.n_with_truth}':>9}{_f(e.mean):>9}{_f(e.median):>10}"
                     f"{_f(e.p95):>8}" + "".join(f"{_f(100 * r[th], 1, '%'):>9}" for th in thresholds))
    t = m.table_4_1
    if t.n:
        lines.append("")
        lines.append(f"on the {t.n} frames with a visual fix: fixes mean {_f(t.fix_mean)} m / median "
                     f"{_f(t.fix_median)} m, GPS {_f(t.gps_mean)} m / {_f(t.gps_median)} m; improvement "
                     f"{_f(t.improvement_mean_pct, 1)} % (mean), {_f(t.improvement_median_pct, 1)} % (median)")
    loc = max(m.n_localised.values()) if m.n_localised else 0
    lines.append(f"frames with a visual fix: {m.n_with_fix}/{m.n_frames} "
                 f"({_f(100.0 * m.n_with_fix / max(m.n_frames, 1), 1)} %); localised by fusion: {loc}/{m.n_frames} "
                 f"({_f(100.0 * loc / max(m.n_frames, 1), 1)} %)")
    return "\n".join(lines)


def write_demo_report(out: str | Path, seq_dir: str | Path, offline: object, online: object) -> DemoReport:
    """The demo's report folder: metrics.json, report.md and plots in ``out`` comparing GPS, the
    visual fixes (from the offline run), the offline smoother and the online filter on the sequence
    ``seq_dir``. ``offline`` / ``online``: the pipeline's RunSummary objects (either may be None)."""
    from fusion.io.sequence import load_sequence

    out = Path(out)
    seq = load_sequence(seq_dir)
    statuses = list(getattr(offline, "statuses", []) or []) or list(getattr(online, "statuses", []) or [])
    s = series_from_run(seq, statuses=statuses, offline=list(getattr(offline, "estimates", []) or []) or None,
                        online=list(getattr(online, "estimates", []) or []) or None)
    notes = ["the reference is interpolated linearly at frame times"] if s.truth_xy is not None else []
    text = demo_table_text(s)
    sections = ["## Summary\n\n```\n" + text + "\n```"]
    evaluation: dict[str, object] = {}
    for label, run in (("fused_offline", offline), ("fused_online", online)):
        ev = _evaluate_estimates(s, list(getattr(run, "estimates", []) or []), seq, notes, label)
        if ev is not None:
            evaluation[label] = ev.to_json()
            sections.append(f"## Trajectory error, {_LABELS[label]}\n\n```\n{ev.to_text()}\n```")
    _plots_for(out, s, seq, notes)
    mpath, rpath = write_report(out, s, title=f"skyfix demo: {s.name}", notes=notes, extra_sections=sections,
                                extra_json={"evaluation": evaluation} if evaluation else None)
    return DemoReport(rpath, text, json.loads(mpath.read_text()))
