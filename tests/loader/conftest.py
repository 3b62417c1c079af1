"""Fixtures of the loader tests: one small uneven shard set written once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.loader.shardsets import write_shard_set


@pytest.fixture(scope="session")
def shard_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """7 keyframe shards with 3..11 samples (46 in all) plus index.json, in a session temp dir."""
    directory = tmp_path_factory.mktemp("shardset")
    write_shard_set(directory)
    return directory
