"""The configuration schema: defaults live here; YAML presets in ``configs/`` only override them.

Every section forbids unknown keys, so a typo is an error that names it. Angles are degrees at
this edge (``*_deg``) and become radians in the code that reads them. Each stage is built from its
own section (``SiftMatcher(cfg.matcher)``...).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fusion.core.errors import ConfigError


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
    """Roll and pitch per frame. ``method``: ``fixed`` (sequence.yaml or the values below),
    ``horizon`` (vanishing points / horizon from line segments), ``auto`` (fixed where the sequence
    gives the angles, else geometric)."""

    method: Literal["fixed", "horizon", "ground-flow", "auto"] = "auto"
    pitch_deg: float | None = None
    roll_deg: float | None = None
    max_abs_roll_deg: float = Field(4.0, gt=0)
    smoothing_frames: int = Field(5, ge=1)


class IpmConfig(Section):
    """The metric bird's-eye view: ``gsd_m`` metres per BEV pixel, the ground region ahead of the
    camera from ``near_m`` to ``far_m`` and ``half_width_m`` to each side."""

    method: Literal["pinhole", "report"] = "pinhole"
    gsd_m: float = Field(0.10, gt=0)
    near_m: float = Field(2.0, ge=0)
    far_m: float = Field(22.0, gt=0)
    half_width_m: float = Field(10.0, gt=0)

    @model_validator(mode="after")
    def _range(self) -> IpmConfig:
        if self.far_m <= self.near_m:
            raise ValueError(f"ipm.far_m ({self.far_m}) must exceed ipm.near_m ({self.near_m})")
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
    min_valid_fraction: float = Field(0.5, ge=0, le=1)


class MatcherConfig(Section):
    """Which matcher registers the BEV against the aerial window (see frontend.matchers.MATCHERS)."""

    name: str = "sift"
    model_path: Path | None = None
    max_keypoints: int = Field(2000, gt=0)
    ratio: float = Field(0.8, gt=0, le=1)
    threads: int = Field(2, ge=1)


class RegistrationConfig(Section):
    """Robust BEV -> aerial fit and the gates that reject weak fits."""

    model: Literal["similarity", "homography"] = "similarity"
    method: Literal["magsac", "ransac"] = "magsac"
    reproj_px: float = Field(3.0, gt=0)
    min_inliers: int = Field(12, ge=3)
    min_inlier_ratio: float = Field(0.25, ge=0, le=1)
    max_scale_dev: float = Field(0.15, ge=0)
    max_prior_sigma: float = Field(4.0, gt=0)
    min_sigma_m: float = Field(0.05, gt=0)


class OdometryConfig(Section):
    """Relative motion between frames. ``source``: ``bev``, ``vo``, ``kiss-icp``, ``external``
    (a TUM/KITTI pose file at ``external_path``) or ``none``."""

    source: Literal["auto", "bev", "vo", "kiss-icp", "external", "none"] = "auto"
    external_path: Path | None = None
    voxel_size_m: float = Field(1.0, gt=0)
    max_range_m: float = Field(80.0, gt=0)
    min_range_m: float = Field(1.0, ge=0)
    sigma_frac: float = Field(0.02, gt=0)
    sigma_yaw_deg: float = Field(0.5, gt=0)


class BackendConfig(Section):
    """The factor graph: robust kernels, the GPS bias model, and the optimiser."""

    gps_bias: bool = True
    gps_bias_sigma_m: float = Field(3.0, gt=0)
    gps_bias_tau_s: float = Field(60.0, gt=0)
    gps_kernel: Literal["gaussian", "huber", "cauchy"] = "huber"
    fix_kernel: Literal["gaussian", "huber", "cauchy"] = "cauchy"
    kernel_k: float = Field(1.345, gt=0)
    no_odometry_sigma_m: float = Field(5.0, gt=0)
    no_odometry_sigma_yaw_deg: float = Field(30.0, gt=0)
    max_iterations: int = Field(100, ge=1)


class OnlineConfig(Section):
    """Causal mode: ``estimator`` isam2 (incremental smoothing) or ekf (filterpy)."""

    estimator: Literal["isam2", "ekf"] = "isam2"
    lag_s: float | None = None


class EvaluateConfig(Section):
    align: Literal["none", "se2", "se3", "sim3"] = "none"
    max_dt_s: float = Field(0.05, gt=0)


class Config(Section):
    """The whole run configuration; ``preset`` names the YAML it came from."""

    preset: str = "default"
    seed: int = 0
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


def _fmt_validation(err: ValidationError, source: str) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"]
        parts.append(f"{loc}: {msg}")
    return f"{source}: " + "; ".join(parts)


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def configs_dir() -> Path:
    return Path(__file__).resolve().parents[2] / "configs"


def available_presets() -> list[str]:
    d = configs_dir()
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


def read_yaml_mapping(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}{where}: not valid YAML ({getattr(e, 'problem', e)})") from None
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
        raise ConfigError(_fmt_validation(e, source)) from None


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
