"""The simulated world: the test bed every stage is measured on.

``simulate(out, preset, seed)`` writes a v1 sequence folder (sequence.yaml, frames.csv, images/,
gps.csv, aerial.tif, reference.csv, lidar/ for the 'lidar' preset) plus ``truth.csv`` and
``gps_truth.csv``; ``load_truth(folder)`` reads the truth back. The pieces are public so tests of
other stages can render single frames: ``World.generate(preset, rng)``, ``FrameRenderer`` /
``render_ground_frame(world, intrinsics, x, y, yaw, pitch, roll, height)``, ``render_aerial(world)``.
"""

from fusion.sim.presets import PRESETS, SimPreset, get_preset
from fusion.sim.render import Effects, FrameRenderer, aerial_georef, render_aerial, render_ground_frame
from fusion.sim.run import (
           GpsTruth,
           SimPlan,
           SimResult,
           Truth,
           load_gps_truth,
           load_truth,
           plan_sequence,
           simulate,
)
from fusion.sim.world import World

__all__ = ["PRESETS", "SimPreset", "get_preset", "World", "FrameRenderer", "Effects", "render_ground_frame",
           "render_aerial", "aerial_georef", "simulate", "SimResult", "Truth", "GpsTruth", "load_truth",
           "load_gps_truth", "SimPlan", "plan_sequence"]
