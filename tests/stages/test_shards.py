"""Stage `shards` end to end: both sets, verify, accounting, scene mixing, byte reproducibility
(two builds, 1 vs 2 dask workers), reruns, and the real keyframe's calibration and ray targets."""

from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import read_quarantine
from pipeline.shards.format import decode_sample
from pipeline.shards.verify import iter_samples, verify
from pipeline.stages.index import keyframe_rows
from tests.conftest import run_build

REAL_SAMPLE = "ca9a282c9e77460f8360f564131a8af5"
SMALL = {"shards": {"max_samples_per_shard": 5}}


def _index(split_dir: Path, set_name: str) -> dict:
    return json.loads((split_dir / set_name / "index.json").read_text())


def _samples(split_dir: Path, set_name: str) -> dict[str, dict]:
    out = {}
    for entry in _index(split_dir, set_name)["shardlist"]:
        for key, members in iter_samples(split_dir / set_name / entry["url"]):
            out[key] = {"shard": entry["url"], **decode_sample(members)}
    return out


def _quarantined(split_dir: Path) -> list:
    return read_quarantine(sorted((split_dir / "shards" / "_quarantine").glob("*.jsonl")))


@pytest.fixture(scope="module")
def small_builds(world, client, tmp_path_factory):
    """The world built twice with 5 samples per shard: on the 2-worker cluster and on a 1-worker one."""
    from distributed import Client, LocalCluster

    a = run_build(world, tmp_path_factory.mktemp("shards_a"), client, SMALL)
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0",
                           silence_logs=logging.WARNING)
    with Client(cluster) as one:
        b = run_build(world, tmp_path_factory.mktemp("shards_b"), one, SMALL)
    cluster.close()
    return a, b


def test_default_build_verifies_and_accounts(built):
    split_dir = built.ctx.out_path
    report = verify(split_dir)
    assert report.ok, [str(p) for p in report.problems]
    assert len(report.set_dirs) == 2
    rows = keyframe_rows(built.ctx)
    kf = _index(split_dir, "keyframes")
    quarantined = {q.unit for q in _quarantined(split_dir)}
    assert kf["planned"] == len(rows) == kf["nsamples"] + kf["quarantined"]
    written = set(_samples(split_dir, "keyframes"))
    assert written == {r["sample_token"] for r in rows} - quarantined
    assert _index(split_dir, "sweeps")["nsamples"] > kf["nsamples"]          # 12 Hz frames outnumber keyframes
    shards = next(s for s in built.summaries if s.stage == "shards")
    assert shards.counts["keyframes_in"] == shards.counts["keyframes_out"] + shards.counts["keyframes_quarantined"]


def test_keyframe_sample_matches_upstream_outputs(built):
    from pipeline.stages.poses import load_poses
    from pipeline.stages.targets import TargetsReader
    from pipeline.stages.text import load_text

    ctx = built.ctx
    row = keyframe_rows(ctx)[3]
    sample = _samples(ctx.out_path, "keyframes")[row["sample_token"]]
    pose = load_poses(ctx, row["partition"])[row["sample_token"]]
    for name in ("lidar2img", "lidar2cam", "cam_intrinsic", "lidar2ego", "ego2global"):
        np.testing.assert_array_equal(sample["calib"][name], pose["calib"][name])
    reader = TargetsReader(ctx, row["partition"])
    for slot, frame in enumerate(pose["frames"]):
        src = pose["frames"][frame["src"]]["lidar_sd_token"]
        got = sample["lidar"]["xyz"][sample["lidar"]["offsets"][sample["lidar"]["frame_of_slot"][slot]]:
                                     sample["lidar"]["offsets"][sample["lidar"]["frame_of_slot"][slot] + 1]]
        np.testing.assert_array_equal(got, reader.points(src)[0])
    np.testing.assert_array_equal(sample["ego"]["lidar0_from_lidark"],
                                  np.stack([f["lidar0_from_lidark"] for f in pose["frames"]]))
    texts = load_text(ctx, row["partition"]).get(row["sample_token"], [])
    assert [r["answer"] for r in sample["text"]["records"]] == [t.answer for t in texts]
    cam_front = ctx.nuscenes + "/" + row["cams"][0]["path"]
    assert sample["images"]["CAM_FRONT"] == Path(cam_front).read_bytes()     # original bytes by default
    assert sample["meta"]["image_size"][0] == [row["cams"][0]["width"], row["cams"][0]["height"]]


def test_shards_mix_scenes_and_respect_count(small_builds):
    a, _ = small_builds
    samples = _samples(a.ctx.out_path, "keyframes")
    by_shard: dict[str, set] = {}
    for s in samples.values():
        by_shard.setdefault(s["shard"], set()).add(s["meta"]["scene_name"])
    counts = Counter(s["shard"] for s in samples.values())
    assert max(counts.values()) <= 5 and len(counts) >= len(samples) // 5
    assert any(len(scenes) > 1 for scenes in by_shard.values())


def test_builds_are_byte_identical_across_runs_and_worker_counts(small_builds):
    a, b = small_builds
    for set_name in ("keyframes", "sweeps"):
        ia, ib = _index(a.ctx.out_path, set_name), _index(b.ctx.out_path, set_name)
        assert ia["shardlist"] == ib["shardlist"] and len(ia["shardlist"]) > 1
        assert ia["config_hash"] == ib["config_hash"]


def test_rerun_reuses_and_new_seed_reassigns_without_stale_shards(world, client, small_builds, tmp_path):
    a, _ = small_builds
    before = _index(a.ctx.out_path, "keyframes")
    again = run_build(world, a.ctx.out_path.parent, client, SMALL)
    assert next(s for s in again.summaries if s.stage == "shards").skipped
    assert _index(a.ctx.out_path, "keyframes") == before
    reseeded = run_build(world, a.ctx.out_path.parent, client,
                         {"shards": {"max_samples_per_shard": 5, "assignment_seed": 1, "sets": ["keyframes"]}})
    after = _index(reseeded.ctx.out_path, "keyframes")
    assert after["assignment_seed"] == 1 and after["shardlist"] != before["shardlist"]
    assert set(_samples(a.ctx.out_path, "keyframes")) == set(_samples(reseeded.ctx.out_path, "keyframes"))
    assert not (a.ctx.out_path / "sweeps" / "index.json").exists()
    assert list((a.ctx.out_path / "sweeps").glob("*.tar")) == []
    assert verify(a.ctx.out_path).ok


def test_reencoded_images_scale_intrinsics(world, client, small_builds, tmp_path):
    a, _ = small_builds
    base = _samples(a.ctx.out_path, "keyframes")
    r = run_build(world, tmp_path, client, {"shards": {"image_size": [160, 90], "sets": ["keyframes"]}})
    assert verify(r.ctx.out_path).ok
    for key, s in list(_samples(r.ctx.out_path, "keyframes").items())[:2]:
        assert s["meta"]["image_size"] == [[160, 90]] * 6
        K0, K = base[key]["calib"]["cam_intrinsic"], s["calib"]["cam_intrinsic"]
        src_w = base[key]["meta"]["image_size"][0][0]
        np.testing.assert_allclose(K[:, 0, 0], K0[:, 0, 0] * 160 / src_w)
        pad = np.tile(np.eye(4), (6, 1, 1))
        pad[:, :3, :3] = K
        np.testing.assert_allclose(s["calib"]["lidar2img"], pad @ s["calib"]["lidar2cam"])


@pytest.fixture(scope="module")
def real_built(real_root, client, tmp_path_factory):
    from pipeline.build import build
    from pipeline.configs import BuildConfig

    return build(BuildConfig().merged({"run": {"progress": False}}), split="mini_train",
                 nuscenes=real_root / "nuscenes", version="v1.0-mini", text=None,
                 out=tmp_path_factory.mktemp("shards_real"), client=client)


def test_real_keyframe_carries_geometry_stage_calibration_and_rays(real_root, real_built):
    from pipeline.stages.poses import load_poses
    from pipeline.stages.targets import TargetsReader

    ctx = real_built.ctx
    assert verify(ctx.out_path).ok
    sample = _samples(ctx.out_path, "keyframes")[REAL_SAMPLE]
    pid = keyframe_rows(ctx)[0]["partition"]
    pose = load_poses(ctx, pid)[REAL_SAMPLE]
    for name in ("lidar2img", "lidar2cam", "cam2img", "cam_intrinsic", "lidar2ego", "ego2global"):
        np.testing.assert_array_equal(sample["calib"][name], pose["calib"][name])
    lidar = sample["lidar"]
    assert lidar["frame_of_slot"].tolist() == [0, 0, 0, 0] and lidar["offsets"].tolist() == [0, 23738]
    np.testing.assert_array_equal(lidar["xyz"], TargetsReader(ctx, pid).points(pose["frames"][0]["lidar_sd_token"])[0])
    assert sample["meta"]["frame_valid"] == [True, False, False, False]
    ref = json.loads((real_root / "mmdet3d_calib_scene-0061_kf0.json").read_text())
    for i, cam in enumerate(sample["meta"]["cams"]):
        np.testing.assert_allclose(sample["calib"]["lidar2img"][i], ref["cams"][cam]["lidar2img"], atol=1e-3)
    for i, cam in enumerate(sample["meta"]["cams"]):
        assert sample["images"][cam] == (real_root / "nuscenes" / keyframe_rows(ctx)[0]["cams"][i]["path"]).read_bytes()


def test_sweep_sample_matches_pretrain_frame(built):
    from pipeline.stages.targets import TargetsReader

    ctx = built.ctx
    samples = _samples(ctx.out_path, "sweeps")
    pid = keyframe_rows(ctx)[0]["partition"]
    frames = TargetsReader(ctx, pid).pretrain_frames()
    frame = next(f for f in frames if f["key"] in samples)
    s = samples[frame["key"]]
    assert s["meta"]["set"] == "sweeps" and s["meta"]["lidar_sd_token"] == frame["lidar_sd_token"]
    np.testing.assert_array_equal(s["calib"]["lidar2img"], frame["lidar2img"])
    np.testing.assert_array_equal(s["lidar"]["xyz"], TargetsReader(ctx, pid).points(frame["lidar_sd_token"])[0])
    assert s["lidar"]["frame_of_slot"].tolist() == [0]
    assert s["images"]["CAM_FRONT"] == (Path(ctx.nuscenes) / frame["cams"][0]["path"]).read_bytes()


def test_mixed_shards_bound_partitions_per_shard_and_cover_every_sample():
    from pipeline.configs import ShardsConfig
    from pipeline.stages.shards import mixed_shards

    plan = [(f"tok{p:02d}{i:03d}", f"p{p:04d}", 1000) for p in range(20) for i in range(30)]
    config = ShardsConfig(max_samples_per_shard=16, mix_partitions=4)
    shards = mixed_shards(plan, config)
    pid_of = {t: pid for t, pid, _ in plan}
    flat = [t for s in shards for t in s]
    assert sorted(flat) == sorted(t for t, _, _ in plan)
    assert all(len({pid_of[t] for t in s}) <= 4 for s in shards)
    assert max(len({pid_of[t] for t in s}) for s in shards) > 1
    assert mixed_shards(plan, config) == shards
    assert mixed_shards(plan, config.replace(assignment_seed=1)) != shards
