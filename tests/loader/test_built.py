"""The loader over the real build of the synthetic world (the `built` fixture of tests/conftest.py):
the samples agree with the stages' own reader APIs."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.loader import ShardDataset


@pytest.fixture(scope="module")
def build(built):
    if not (built.ctx.out_path / "keyframes" / "index.json").exists():
        pytest.skip("the build has no shards stage yet")
    return built


def partitions(ctx):
    from pipeline.stages.index import scene_partitions

    return list(scene_partitions(ctx))


def test_joint_over_the_build_matches_the_stage_outputs(build):
    from pipeline.stages.poses import load_poses
    from pipeline.stages.targets import TargetsReader

    ctx = build.ctx
    tokens = pq.read_table(ctx.stage_dir("index") / "keyframes.parquet", columns=["sample_token"]).column(0).to_pylist()
    poses = {t: p for pid in partitions(ctx) for t, p in load_poses(ctx, pid).items()}
    readers = [TargetsReader(ctx, pid) for pid in partitions(ctx)]
    samples = list(ShardDataset(ctx.out, recipe="joint", split=ctx.split, shuffle=True, seed=1))
    assert Counter(s["token"] for s in samples) == Counter(t for t in tokens if t in poses)
    for s in samples[:4]:
        pose = poses[s["token"]]
        assert s["images"].shape[0] == 6 and s["images"].dtype == np.uint8
        assert [f["valid"] for f in s["frames"]] == [bool(f["valid"]) for f in pose["frames"]]
        assert np.allclose(s["lidar2img"], pose["calib"]["lidar2img"])
        for f, pf in zip(s["frames"], pose["frames"]):
            assert f["token"] == pf["token"] and np.allclose(f["can_bus"], pf["can_bus"])
            reader = next(r for r in readers if pf["lidar_sd_token"] in r.frames())
            xyz, inten, ring = reader.points(pf["lidar_sd_token"])
            assert np.array_equal(f["points"][:, :3], xyz) and np.array_equal(f["points"][:, 3], inten)
        assert s["conversation"][0]["value"].startswith("<image>\n")


def test_align_and_pretrain_over_the_build(build):
    from pipeline.stages.augment import load_masked

    ctx = build.ctx
    masked = {t: m for pid in partitions(ctx) for t, m in load_masked(ctx, pid).items()}
    align = list(ShardDataset(ctx.out, recipe="align", split=ctx.split, images=False, points=False, rays=False))
    per = Counter(s["token"] for s in align)
    assert per == Counter({t: len(m) for t, m in masked.items() if m})
    for token in per:
        cams = [s["masked_cam"] for s in align if s["token"] == token]
        assert cams == [m["masked_cam"] for m in masked[token]] and len(set(cams)) == len(cams)
    sweeps = ShardDataset(ctx.out, recipe="pretrain", split=ctx.split, rank=1, world_size=2, rays=False)
    got = list(sweeps)
    assert len(got) == sweeps.num_samples() == -(-sweeps.shardset.total // 2)
    assert got[0]["images"].shape[0] == 6 and got[0]["frames"][0]["points"].shape[1] == 5
