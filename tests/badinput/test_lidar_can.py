"""Bad input (issue #9): corrupted LiDAR blobs and CAN bus files, on a copy of the real keyframe.

Each case: under `quarantine` the unit is set aside with its reason and the counts add up; under
`strict` the DataError message names the file and the sample_data token (or the CAN file).
"""

from __future__ import annotations

import json
import shutil
import stat
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import DataError
from pipeline.stages.poses import load_poses
from pipeline.stages.targets import TargetsReader
from tests.inline import run_stages

SAMPLE = "ca9a282c9e77460f8360f564131a8af5"
LIDAR_SD = "9d9bf11fb0e144c8b446d54a8a00184f"


@pytest.fixture
def dataroot(real_root, tmp_path) -> Path:
    """A writable copy of the real one-keyframe dataroot (in tmp, never in the repo)."""
    root = tmp_path / "nuscenes"
    shutil.copytree(real_root / "nuscenes", root)
    for p in [root, *root.rglob("*")]:
        p.chmod(p.stat().st_mode | stat.S_IWUSR)
    return root


def lidar_file(root: Path) -> Path:
    return next((root / "samples" / "LIDAR_TOP").iterdir())


def _zero(p: Path) -> None:
    p.write_bytes(b"")


def _truncated(p: Path) -> None:
    p.write_bytes(p.read_bytes()[:-7])


def _nan(p: Path) -> None:
    a = np.fromfile(p, dtype=np.float32).reshape(-1, 5)
    a[100, 1] = np.nan
    a[200, 2] = np.inf
    a.tofile(p)


def _absurd(p: Path) -> None:
    a = np.fromfile(p, dtype=np.float32).reshape(-1, 5)
    a[5, 0] = 5.0e6
    a.tofile(p)


def _missing(p: Path) -> None:
    p.unlink()


LIDAR_CASES = [
    (_zero, "lidar file empty"),
    (_truncated, "lidar file truncated"),
    (_nan, "lidar non-finite values"),
    (_absurd, "lidar absurd coordinates"),
    (_missing, "lidar file missing"),
]


@pytest.mark.parametrize("corrupt,reason", LIDAR_CASES, ids=[c[1].replace(" ", "_") for c in LIDAR_CASES])
def test_bad_lidar_is_quarantined_and_named_under_strict(dataroot, tmp_path, corrupt, reason):
    path = lidar_file(dataroot)
    corrupt(path)
    ctx, results = run_stages(dataroot, tmp_path / "q", ["index", "targets", "poses"])
    (res, q), = results["targets"]
    assert [(r.reason, r.unit, r.record, r.table) for r in q.records] == [(reason, LIDAR_SD, LIDAR_SD, "sample_data")]
    assert res.counts["in"] == 1 and res.counts["out"] == 0 and res.counts["quarantined"] == 1
    assert res.counts["in"] == res.counts["out"] + res.counts["quarantined"]
    assert res.counts["pretrain_frames"] == 0 and res.counts["pretrain_dropped"] == 1
    reader = TargetsReader(ctx, "p0000")
    assert reader.quarantined() == {LIDAR_SD} and reader.frames() == []
    with pytest.raises(KeyError, match=reason):
        reader.points(LIDAR_SD)
    # the poses stage keeps the keyframe; the shards stage drops it through reader.quarantined()
    assert load_poses(ctx, "p0000")[SAMPLE]["frames"][0]["lidar_sd_token"] in reader.quarantined()
    with pytest.raises(DataError) as info:
        run_stages(dataroot, tmp_path / "s", ["index", "targets"], on_error="strict")
    msg = str(info.value)
    assert reason in msg and str(path) in msg and LIDAR_SD in msg


def test_max_abs_coord_is_the_threshold(dataroot, tmp_path):
    _absurd(lidar_file(dataroot))
    _, results = run_stages(dataroot, tmp_path, ["index", "targets"], {"targets": {"max_abs_coord": 1.0e7}})
    (res, q), = results["targets"]
    assert q.records == [] and res.counts["out"] == 1


def _can_path(root: Path) -> Path:
    return root / "can_bus" / "scene-0061_pose.json"


def _assert_zeros_and_flag(ctx, results) -> None:
    rec = load_poses(ctx, "p0000")[SAMPLE]
    assert not rec["can_available"]
    np.testing.assert_array_equal(rec["frames"][0]["can_bus"][7:16], 0.0)
    assert rec["frames"][0]["can_bus"][16] > 0                   # the pose part still comes from ego_pose
    (res, _), = results["poses"]
    assert res.counts["out"] == 1 and res.counts["scenes_without_can"] == 1 and res.counts["keyframes_without_can"] == 1


def test_can_missing_file(dataroot, tmp_path):
    path = _can_path(dataroot)
    path.unlink()
    ctx, results = run_stages(dataroot, tmp_path / "q", ["index", "poses"])
    _assert_zeros_and_flag(ctx, results)
    (res, q), = results["poses"]
    assert [(r.reason, r.unit) for r in q.records] == [("can_bus pose file missing", "can_bus:scene-0061")]
    assert res.counts["can_files_missing"] == 1
    with pytest.raises(DataError) as info:
        run_stages(dataroot, tmp_path / "s", ["index", "poses"], on_error="strict")
    assert "can_bus pose file missing" in str(info.value) and str(path) in str(info.value)


def test_can_messages_out_of_order(dataroot, tmp_path):
    path = _can_path(dataroot)
    msgs = json.loads(path.read_text())
    msgs[3], msgs[4] = msgs[4], msgs[3]
    path.write_text(json.dumps(msgs))
    ctx, results = run_stages(dataroot, tmp_path / "q", ["index", "poses"])
    _assert_zeros_and_flag(ctx, results)
    (_, q_index), = results["index"]
    assert [(r.reason, r.unit) for r in q_index.records] == [("CAN bus messages out of order", "can_bus:scene-0061")]
    (_, q_poses), = results["poses"]
    assert q_poses.records == []                                 # reported once, by the index stage
    with pytest.raises(DataError) as info:
        run_stages(dataroot, tmp_path / "s", ["index"], on_error="strict")
    assert "out of order" in str(info.value) and str(path) in str(info.value)


def test_can_scene_with_no_messages(dataroot, tmp_path):
    _can_path(dataroot).write_text("[]")
    ctx, results = run_stages(dataroot, tmp_path, ["index", "poses"], on_error="strict")   # not an error
    _assert_zeros_and_flag(ctx, results)
    (res, q), = results["poses"]
    assert q.records == [] and res.counts["can_files_missing"] == 0


def test_scene_without_any_can_files_is_not_an_error(dataroot, tmp_path):
    _can_path(dataroot).unlink()
    (dataroot / "can_bus" / "scene-0061_meta.json").unlink()       # like the devkit's can_blacklist scenes
    ctx, results = run_stages(dataroot, tmp_path, ["index", "poses"], on_error="strict")
    _assert_zeros_and_flag(ctx, results)
    (res, q), = results["poses"]
    assert q.records == [] and res.counts["can_files_missing"] == 0


def test_no_can_bus_expansion_at_all(dataroot, tmp_path):
    shutil.rmtree(dataroot / "can_bus")
    ctx, results = run_stages(dataroot, tmp_path, ["index", "poses"], on_error="strict")   # e.g. v1.0-test
    _assert_zeros_and_flag(ctx, results)


# ---------------------------------------------------------------- corrupted copies of the synthetic world
WORLD_LIDAR = [("lidar_zero_bytes", "lidar file empty"), ("lidar_truncated", "lidar file truncated"),
               ("lidar_nan", "lidar non-finite values"), ("lidar_far", "lidar absurd coordinates"),
               ("lidar_missing", "lidar file missing")]


@pytest.mark.parametrize("name,reason", WORLD_LIDAR, ids=[n for n, _ in WORLD_LIDAR])
def test_world_bad_lidar_only_that_frame(world, tmp_path, name, reason):
    from pipeline.synthetic import corrupt

    src = Path(world["dataroot"]).parent
    copy = corrupt.copy_world(src, tmp_path / "world")
    root, _ = corrupt.dataroot(copy)
    # the first sample of mini_train's first scene
    samples = corrupt.load_table(copy, "sample")
    ctx, results = run_stages(root, tmp_path / "clean", ["index"])
    from pipeline.stages.index import keyframe_rows

    first = keyframe_rows(ctx)[0]["sample_token"]
    change = corrupt.CORRUPTIONS[name](copy, sample_index=[s["token"] for s in samples].index(first))
    ctx, results = run_stages(root, tmp_path / "q", ["index", "targets"])
    recs = [r for _, q in results["targets"] for r in q.records]
    assert [(r.reason, r.unit) for r in recs] == [(reason, change["token"])]
    assert change["file"] in (recs[0].file or "")
    total = {k: sum(r.counts[k] for r, _ in results["targets"]) for k in ("in", "out", "quarantined",
                                                                          "pretrain_dropped")}
    assert total["quarantined"] == 1 and total["in"] == total["out"] + 1
    assert total["pretrain_dropped"] >= 1                        # CAM_FRONT sweeps nearest to that LiDAR
    pid = next(p for p in {r["partition"] for r in keyframe_rows(ctx)}
               if change["token"] in TargetsReader(ctx, p).quarantined())
    reader = TargetsReader(ctx, pid)
    assert all(f["lidar_sd_token"] != change["token"] for f in reader.pretrain_frames())
    with pytest.raises(DataError) as info:
        run_stages(root, tmp_path / "s", ["index", "targets"], on_error="strict")
    assert reason in str(info.value) and change["token"] in str(info.value) and change["file"] in str(info.value)


@pytest.mark.parametrize("name", ["can_missing", "can_out_of_order", "can_empty"])
def test_world_can_corruptions_give_zeros_and_flag(world, tmp_path, name):
    from pipeline.synthetic import corrupt
    from pipeline.stages.index import scene_partitions

    copy = corrupt.copy_world(Path(world["dataroot"]).parent, tmp_path / "world")
    root, _ = corrupt.dataroot(copy)
    change = corrupt.CORRUPTIONS[name](copy, scene="scene-0061")
    ctx, results = run_stages(root, tmp_path / "q", ["index", "poses"])
    index_q = [(r.reason, r.unit) for _, q in results["index"] for r in q.records]
    assert index_q == ([("CAN bus messages out of order", "can_bus:scene-0061")] if name == "can_out_of_order" else [])
    poses = {}
    for pid in scene_partitions(ctx):
        poses.update(load_poses(ctx, pid))
    from pipeline.stages.index import keyframe_rows

    rows = keyframe_rows(ctx)
    hit = [r["sample_token"] for r in rows if r["scene_name"] == change["scene"]]
    assert hit and all(not poses[t]["can_available"] for t in hit)
    assert all(np.all(poses[t]["frames"][0]["can_bus"][7:16] == 0) for t in hit)
    no_can = {r["scene_name"] for r in rows if not poses[r["sample_token"]]["can_available"]}
    assert sum(r.counts["scenes_without_can"] for r, _ in results["poses"]) == len(no_can) >= 2
