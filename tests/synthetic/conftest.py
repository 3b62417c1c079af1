"""Worlds generated once per session for the synthetic-world tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from pipeline.synthetic import generate


@pytest.fixture(scope="session")
def mini_world(world: dict[str, Any]) -> dict[str, Any]:
    """The default test world (v1.0-mini, 4 scenes, 8 keyframes, 320x180): the suite's shared `world`."""
    assert world["version"] == "v1.0-mini" and len(world["scenes"]) == 4 and world["keyframes_per_scene"] == 8
    return world


@pytest.fixture(scope="session")
def mini_nusc(mini_world: dict[str, Any]):
    from nuscenes.nuscenes import NuScenes

    return NuScenes("v1.0-mini", str(mini_world["dataroot"]), verbose=False)


@pytest.fixture(scope="session")
def mini_truth(mini_world: dict[str, Any]):
    from pipeline.synthetic.truth import load_truth

    return load_truth(Path(mini_world["truth"]).parent)


@pytest.fixture(scope="session")
def small_world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A tiny world (3 scenes x 2 keyframes, 64x36) to copy and corrupt."""
    return generate(tmp_path_factory.mktemp("synthetic_small"), scenes=3, keyframes=2, image_size=(64, 36),
                    seed=5, text=False)
