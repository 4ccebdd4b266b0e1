"""A run's integrity report: how well each source agrees with the fused track, what was left out, and a
verdict a navigation engineer can act on.

:func:`assess` takes any estimator's output (batch, iSAM2, EKF) and the measurements it was given:

- per source (``gps``, ``odometry``, ``fixes``), the normalised residual of every measurement against the
  fused track: ``r^T S^-1 r / dof`` with ``S`` the measurement's own covariance (GPS: its bias and white
  noise; odometry: the pair's covariance as the source reported it; fixes: the fix's covariance plus the
  estimate's), its mean (``mean_nees``, about 1 or less when the source's covariances are honest) and the
  share beyond the 99 % chi-square gate;
- the findings of the screen (backend.screen: GPS fixes rejected, odometry pairs dropped) and of the batch
  solve (odometry pairs down-weighted against the visual fixes, fixes left out as outliers);
- a verdict: one line per problem, e.g. "odometry inconsistent with GPS on frames 40-62 (dropped)", or
  "fused track consistent"; "too few visual fixes: the fused track is GPS quality" where the fixes cannot
  carry it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np
from scipy.stats import chi2

from backend.kinematics import runs
from backend.screen import Finding, GpsNoise, Screen
from fusion.core.types import AbsoluteFix, Estimate, GpsFix, OdometryDelta

#: fewer visual fixes than this share of the frames (or than MIN_FIXES) cannot carry the track
MIN_FIX_SHARE = 0.05
MIN_FIXES = 3
#: a source whose share of measurements beyond the 99 % gate exceeds this is named in the verdict
MAX_BEYOND_SHARE = 0.1
#: ... when it has at least this many measurements
MIN_CHECKED = 10


@dataclass
class SourceCheck:
    """The residuals of one source against the fused track."""

    source: str
    n: int
    mean_nees: float
    beyond_99: float  # share (0..1) beyond the 99 % gate

    def to_json(self) -> dict[str, Any]:
        return {"n": self.n, "mean_nees": _num(self.mean_nees), "beyond_99_gate": {"value": _num(100 * self.beyond_99),
                                                                                  "unit": "%"}}


@dataclass
class IntegrityReport:
    """What :func:`assess` found: per-source checks, the findings, the verdict lines (first: the headline)."""

    checks: dict[str, SourceCheck] = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)
    verdict: list[str] = field(default_factory=list)
    gps_noise: GpsNoise | None = None
    n_frames: int = 0
    n_fixes: int = 0
    fix_outliers: int = 0

    def add(self, findings: list[Finding]) -> None:
        """More findings (the front end's, say: a frozen camera); the verdict is made again."""
        self.findings = sorted(self.findings + list(findings), key=lambda f: f.first_frame)
        self.verdict = _verdict(self)

    @property
    def consistent(self) -> bool:
        return self.verdict == ["fused track consistent"]

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"verdict": list(self.verdict),
                               "sources": {k: v.to_json() for k, v in self.checks.items()},
                               "findings": [{"source": f.source, "first_frame": f.first_frame, "last_frame": f.last_frame,
                                             "action": f.action, "count": f.n, "detail": f.detail}
                                            for f in self.findings]}
        if self.gps_noise is not None:
            n = self.gps_noise
            out["gps_noise_estimated"] = {"white": {"value": n.white_m, "unit": "m"},
                                          "bias": {"value": n.bias_m, "unit": "m"},
                                          "bias_time_constant": {"value": n.tau_s, "unit": "s"}}
        return out

    def markdown(self) -> str:
        md = ["## Integrity", "", *[f"- **{v}**" if k == 0 else f"- {v}" for k, v in enumerate(self.verdict)], ""]
        if self.checks:
            md += ["Residuals of each source against the fused track, normalised by the covariance the source "
                   "claimed (about 1 or less when it is honest):", "",
                   "| source | measurements | mean NEES | beyond the 99 % gate |", "| --- | --- | --- | --- |"]
            md += [f"| {c.source} | {c.n} | {c.mean_nees:.2f} | {100 * c.beyond_99:.1f} % |"
                   for c in self.checks.values()]
            md.append("")
        if self.gps_noise is not None:
            n = self.gps_noise
            md += [f"GPS noise measured on this run: white {n.white_m:.2f} m, bias {n.bias_m:.1f} m with a time "
                   f"constant of {n.tau_s:.0f} s (per axis).", ""]
        if self.findings:
            md += ["| source | frames | action | what |", "| --- | --- | --- | --- |"]
            md += [f"| {f.source} | {f.first_frame}-{f.last_frame} | {f.action} | {f.detail} |" for f in self.findings]
            md.append("")
        return "\n".join(md)


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _check(source: str, nees: list[float], dof: int) -> SourceCheck:
    if not nees:
        return SourceCheck(source, 0, math.nan, math.nan)
    a = np.asarray(nees)
    return SourceCheck(source, len(a), float(np.mean(a) / dof), float(np.mean(a > chi2.ppf(0.99, dof))))


def _track(estimates: list[Estimate]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.array([e.t for e in estimates])
    xy = np.array([[e.x, e.y] for e in estimates])
    cov = np.array([np.asarray(e.cov)[:2, :2] for e in estimates])
    return t, xy, cov


def gps_residuals(estimates: list[Estimate], gps: list[GpsFix], noise: GpsNoise | None) -> list[float]:
    """Squared normalised residual (2 dof) of each GPS fix within the frames' span against the fused track
    (linear between frames), with the GPS model's total variance (``noise``, else the fix's sigma)."""
    t, xy, cov = _track(estimates)
    out = []
    for g in gps:
        if not t[0] <= g.t <= t[-1]:
            continue
        k = int(np.clip(np.searchsorted(t, g.t) - 1, 0, len(t) - 2)) if len(t) > 1 else 0
        a = 0.0 if len(t) == 1 else (g.t - t[k]) / max(t[k + 1] - t[k], 1e-9)
        p = xy[k] if len(t) == 1 else (1 - a) * xy[k] + a * xy[k + 1]
        var = noise.bias_m**2 + noise.white_m**2 if noise is not None else g.sigma_m**2
        S = var * np.eye(2) + cov[k]
        r = np.array([g.x, g.y]) - p
        out.append(float(r @ np.linalg.solve(S, r)))
    return out


def odometry_residuals(estimates: list[Estimate], odometry: list[OdometryDelta]) -> dict[int, float]:
    """Per pair (frame_j): squared normalised residual (3 dof) of the odometry against the fused track's
    relative pose, with the pair's own covariance."""
    by = {int(e.frame): e for e in estimates}
    out = {}
    for d in odometry:
        a, b = by.get(int(d.frame_i)), by.get(int(d.frame_j))
        if a is None or b is None:
            continue
        rel = gtsam.Pose2(a.x, a.y, a.yaw).between(gtsam.Pose2(b.x, b.y, b.yaw))
        e = gtsam.Pose2.Logmap(gtsam.Pose2(d.dx, d.dy, d.dyaw).between(rel))
        out[int(d.frame_j)] = float(e @ np.linalg.solve(np.asarray(d.cov), e))
    return out


def fix_residuals(estimates: list[Estimate], fixes: list[AbsoluteFix]) -> list[float]:
    by = {int(e.frame): e for e in estimates}
    out = []
    for f in fixes:
        e = by.get(int(f.frame))
        if e is None:
            continue
        r = f.xy - e.xy
        out.append(float(r @ np.linalg.solve(np.asarray(f.cov) + np.asarray(e.cov)[:2, :2], r)))
    return out


def assess(frame_ids: np.ndarray, estimates: list[Estimate], gps: list[GpsFix], fixes: list[AbsoluteFix],
           odometry: list[OdometryDelta], *, screen: Screen | None = None,
           downweighted: dict[int, float] | None = None, fix_outliers: int = 0,
           relative: bool = True) -> IntegrityReport:
    """The integrity report of a run (module docstring). ``downweighted``: frame id -> the factor on the covariance of the
    odometry pairs (ending there) that the batch solve down-weighted against the fixes; ``fix_outliers``:
    how many fixes the solve left out; ``relative`` False: no odometry check (a causal track jumps where a
    fix or the GPS corrects it, which is no fault of the odometry)."""
    rep = IntegrityReport(n_frames=len(frame_ids), n_fixes=len(fixes), fix_outliers=fix_outliers)
    rep.gps_noise = screen.gps_noise if screen is not None else None
    if estimates:
        rep.checks["gps"] = _check("gps", gps_residuals(estimates, gps, rep.gps_noise), 2)
        if relative:
            rep.checks["odometry"] = _check("odometry", list(odometry_residuals(estimates, odometry).values()), 3)
        rep.checks["fixes"] = _check("fixes", fix_residuals(estimates, fixes), 2)
    findings = list(screen.findings) if screen is not None else []
    if downweighted:
        findings += _stretch_findings(sorted(downweighted), frame_ids, odometry, downweighted)
    rep.findings = sorted(findings, key=lambda f: f.first_frame)
    rep.verdict = _verdict(rep)
    return rep


def _stretch_findings(frames_j: list[int], frame_ids: np.ndarray, odometry: list[OdometryDelta],
                      c2: dict[int, float]) -> list[Finding]:
    """Down-weighted pairs (by the frame they end at) joined into stretches of consecutive pairs."""
    first = {int(d.frame_j): int(d.frame_i) for d in odometry}
    order = {int(f): k for k, f in enumerate(frame_ids)}
    out: list[Finding] = []
    for run in runs(sorted(order[f] for f in frames_j)):
        ids = [int(frame_ids[k]) for k in run]
        worst = max(math.sqrt(c2[j]) for j in ids)
        out.append(Finding("odometry", first.get(ids[0], ids[0]), ids[-1], "down-weighted",
                           f"{len(ids)} pair(s) contradict the visual fixes (up to {worst:.0f} sigma)", len(ids),
                           against="the visual fixes"))
    return out


def _verdict(rep: IntegrityReport) -> list[str]:
    lines = [f.text() for f in rep.findings]
    if rep.fix_outliers:
        lines.append(f"{rep.fix_outliers} visual fix(es) disagreed with the rest and were left out")
    for c in rep.checks.values():
        if c.n >= MIN_CHECKED and math.isfinite(c.beyond_99) and c.beyond_99 > MAX_BEYOND_SHARE:
            lines.append(f"{c.source} residuals beyond their covariance on {100 * c.beyond_99:.0f} % of "
                         f"{c.n} measurements (mean NEES {c.mean_nees:.1f})")
    if rep.n_fixes < max(MIN_FIXES, MIN_FIX_SHARE * rep.n_frames):
        lines.append(f"too few visual fixes ({rep.n_fixes} of {rep.n_frames} frames): the fused track is GPS quality")
    return lines or ["fused track consistent"]
