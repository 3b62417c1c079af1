"""Shared fixtures: the real data (second tier), a synthetic world (first tier), one dask cluster, a build."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

REAL = Path(__file__).resolve().parents[2] / "shared" / "real"


@pytest.fixture(scope="session")
def real_root() -> Path:
    """../shared/real (the real nuScenes keyframe, DriveLM, NuScenes-QA); skipped with a reason if absent."""
    if not (REAL / "nuscenes" / "v1.0-mini").is_dir():
        pytest.skip(f"real data not available at {REAL} (see shared/real/PROVENANCE.md)")
    return REAL


@pytest.fixture(scope="session")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A small synthetic v1.0-mini world: 4 scenes x 8 keyframes, 320x180 images, the four text sources."""
    try:
        from pipeline.synthetic import generate
    except ImportError as err:
        pytest.skip(f"synthetic world generator not available: {err}")
    out = tmp_path_factory.mktemp("world")
    return generate(out, version="v1.0-mini", scenes=4, keyframes=8, seed=0)


@pytest.fixture(scope="session")
def client():
    """One embedded LocalCluster (2 single-threaded worker processes) shared by the tests."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.WARNING)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def run_build(world: dict, out: Path, client, overrides: dict | None = None, stages=None, split: str = "mini_train"):
    """Build `world` into `out` with the default config (plus overrides) on `client`."""
    from pipeline.build import build
    from pipeline.configs import BuildConfig

    config = BuildConfig().merged({"run": {"progress": False}, **(overrides or {})})
    return build(config, split=split, nuscenes=world["dataroot"], version=world["version"], text=world["text"],
                 out=out, stages=stages, client=client)


@pytest.fixture(scope="session")
def built(world: dict, client, tmp_path_factory: pytest.TempPathFactory):
    """The full build (every available stage) of `world`, split mini_train. Returns the BuildResult."""
    out = tmp_path_factory.mktemp("build")
    return run_build(world, out, client)
