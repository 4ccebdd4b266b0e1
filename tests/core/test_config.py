from __future__ import annotations

from pathlib import Path

import pytest

from fusion.core.config import Config, available_presets, config_to_yaml, load_config
from fusion.core.errors import ConfigError


def test_every_preset_validates() -> None:
    names = available_presets()
    assert {"default", "demo"} <= set(names)
    for n in names:
        assert load_config(n).preset == n


def test_default_preset_states_the_defaults() -> None:
    a = load_config("default").model_dump()
    b = Config().model_dump()
    assert a == b


@pytest.mark.parametrize("over,what", [
    ({"matcher": {"nmae": "sift"}}, "'matcher.nmae': unknown key"),
    ({"ipm": {"gsd_m": "fine"}}, "ipm.gsd_m"),
    ({"ipm": {"near_m": 30.0, "far_m": 20.0}}, "far_m"),
    ({"backend": {"gps_kernel": "tukey"}}, "backend.gps_kernel"),
    ({"bogus": 1}, "'bogus': unknown key"),
])
def test_bad_config_names_the_key(over: dict, what: str) -> None:
    with pytest.raises(ConfigError, match=what.replace(".", r"\.")):
        load_config(overrides=over)


def test_yaml_file_errors(tmp_path: Path) -> None:
    p = tmp_path / "x.yaml"
    p.write_text("matcher:\n  name: [sift\n")
    with pytest.raises(ConfigError, match=r"x\.yaml:\d+: not valid YAML"):
        load_config(p)
    p.write_text("inherit: demo\nregistration:\n  min_inliers: 2\n")
    with pytest.raises(ConfigError, match="registration.min_inliers"):
        load_config(p)
    p.write_text("inherit: demo\nregistration:\n  min_inliers: 20\n")
    c = load_config(p)
    assert c.registration.min_inliers == 20 and c.seed == load_config("demo").seed


def test_resolved_config_round_trips_through_yaml(tmp_path: Path) -> None:
    c = load_config("demo", overrides={"matcher": {"ratio": 0.7}})
    p = tmp_path / "config.yaml"
    p.write_text(config_to_yaml(c))
    assert load_config(p).model_dump() == c.model_dump()


def test_unknown_preset_lists_available() -> None:
    with pytest.raises(ConfigError, match="available: .*demo"):
        load_config("no-such-preset")
