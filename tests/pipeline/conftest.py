from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_seq(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small simulated sequence (16 frames, 320x180) with ground truth: seconds to make."""
    from fusion.sim import simulate

    root = tmp_path_factory.mktemp("tiny") / "seq"
    simulate(root, "demo", 4, n_frames=16, width=320, height=180)
    return root


@pytest.fixture(scope="session")
def longer_seq(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny sequence's world at 48 frames: a run long enough to be interrupted half way."""
    from fusion.sim import simulate

    root = tmp_path_factory.mktemp("longer") / "seq"
    simulate(root, "demo", 4, n_frames=48, width=320, height=180)
    return root
