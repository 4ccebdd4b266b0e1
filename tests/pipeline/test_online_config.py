"""Causal mode's front end: the dense matcher's prior floor is raised for the online prior only."""

from __future__ import annotations

from fusion.core.config import load_config
from fusion.pipeline import online_frontend_config


def test_online_front_end_floors_the_matchers_prior_offline_does_not() -> None:
    cfg = load_config()
    assert cfg.matcher.dense_prior_floor_m == 0.0  # offline: the smoothed prior is used as it is
    on = online_frontend_config(cfg)
    assert on.matcher.dense_prior_floor_m == cfg.online.dense_prior_floor_m == 2.0
    assert on.matcher.name == cfg.matcher.name and on.backend == cfg.backend  # nothing else changes
    # a larger floor asked of the matcher itself is kept
    big = load_config(overrides={"matcher": {"dense_prior_floor_m": 3.0}})
    assert online_frontend_config(big).matcher.dense_prior_floor_m == 3.0
    # and the config given is not modified
    assert cfg.matcher.dense_prior_floor_m == 0.0
