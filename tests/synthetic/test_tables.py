"""The synthetic dataroot loads with the devkit; tables, timestamps and chains look like the real ones."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from nuscenes.utils.splits import create_splits_scenes

from pipeline.constants import CAMERAS, CHANNELS, LIDAR, NUSCENES_TABLES
from pipeline.synthetic import generate

SPLITS = create_splits_scenes()


def _by_channel(nusc, scene):
    """channel -> sample_data records of the scene in prev/next order (walked from the first keyframe)."""
    first = nusc.get("sample", scene["first_sample_token"])
    out = {}
    for ch in CHANNELS:
        rec = nusc.get("sample_data", first["data"][ch])
        while rec["prev"]:
            rec = nusc.get("sample_data", rec["prev"])
        chain = [rec]
        while chain[-1]["next"]:
            chain.append(nusc.get("sample_data", chain[-1]["next"]))
        out[ch] = chain
    return out


def test_mini_world_loads_and_split_lists_select_its_scenes(mini_world, mini_nusc):
    names = [s["name"] for s in mini_nusc.scene]
    assert names == mini_world["scenes"] and len(names) == 4
    assert set(names) <= set(SPLITS["mini_train"]) | set(SPLITS["mini_val"])
    assert set(names) & set(SPLITS["mini_train"]) and set(names) & set(SPLITS["mini_val"])
    assert len(mini_nusc.sample) == 32 == mini_world["keyframes"]
    assert [s["token"] for s in mini_nusc.sample] == mini_world["sample_tokens"]
    for table in NUSCENES_TABLES:
        assert (Path(mini_world["dataroot"]) / "v1.0-mini" / f"{table}.json").is_file()
    assert len(mini_nusc.sample_annotation) > 0 and len(mini_nusc.instance) > 0
    assert all(len(s["anns"]) > 0 for s in mini_nusc.sample)


def test_every_sample_has_all_channels_and_blobs_exist(mini_world, mini_nusc):
    root = Path(mini_world["dataroot"])
    for sample in mini_nusc.sample:
        assert set(sample["data"]) == set(CHANNELS)
    pattern = re.compile(r"^(samples|sweeps)/(CAM_[A-Z_]+|LIDAR_TOP)/n0\d\d-\d{4}-\d\d-\d\d-\d\d-\d\d-\d\d[+-]\d{4}__"
                         r"\2__(\d{16})\.(jpg|pcd\.bin)$")
    for sd in mini_nusc.sample_data:
        m = pattern.match(sd["filename"])
        assert m, sd["filename"]
        assert (m.group(1) == "samples") == sd["is_key_frame"]
        assert int(m.group(3)) == sd["timestamp"]
        size = (root / sd["filename"]).stat().st_size
        if sd["channel"] == LIDAR:
            assert size > 0 and size % 20 == 0 and (sd["width"], sd["height"]) == (0, 0)
        else:
            assert size > 1000 and (sd["width"], sd["height"]) == (320, 180)


def test_timestamps_rates_and_chains(mini_nusc):
    for rec in mini_nusc.sample_data + mini_nusc.sample + mini_nusc.ego_pose:
        assert type(rec["timestamp"]) is int
    for scene in mini_nusc.scene:
        samples = [mini_nusc.get("sample", scene["first_sample_token"])]
        while samples[-1]["next"]:
            samples.append(mini_nusc.get("sample", samples[-1]["next"]))
        assert samples[-1]["token"] == scene["last_sample_token"] and len(samples) == scene["nbr_samples"] == 8
        assert all(s["scene_token"] == scene["token"] for s in samples)
        ts = np.array([s["timestamp"] for s in samples])
        assert np.all(np.diff(ts) == 500_000)
        chains = _by_channel(mini_nusc, scene)
        for ch, chain in chains.items():
            t = np.array([r["timestamp"] for r in chain])
            step = np.diff(t)
            if ch == LIDAR:
                assert np.all(step == 50_000)
            else:
                assert np.all(np.abs(step - 1e6 / 12) <= 1)
            for s in samples:  # the keyframe sample_data is the nearest of its channel
                key = mini_nusc.get("sample_data", s["data"][ch])
                assert key["is_key_frame"] and key["sample_token"] == s["token"]
                assert abs(key["timestamp"] - s["timestamp"]) == np.min(np.abs(t - s["timestamp"]))
                assert abs(key["timestamp"] - s["timestamp"]) < 50_000
            assert sum(r["is_key_frame"] for r in chain) == len(samples)
        # cameras fire at their own offsets: camera, LiDAR and keyframe poses all differ
        s0 = samples[1]
        lidar_pose = mini_nusc.get("ego_pose", mini_nusc.get("sample_data", s0["data"][LIDAR])["ego_pose_token"])
        offsets = set()
        for cam in CAMERAS:
            sd = mini_nusc.get("sample_data", s0["data"][cam])
            offsets.add(sd["timestamp"] - s0["timestamp"])
            pose = mini_nusc.get("ego_pose", sd["ego_pose_token"])
            moved = np.linalg.norm(np.subtract(pose["translation"], lidar_pose["translation"]))
            assert moved > 1e-4, (scene["name"], cam)
        assert len(offsets) == 6


def test_sweeps_point_to_the_next_keyframe(mini_nusc):
    ts = {s["token"]: s["timestamp"] for s in mini_nusc.sample}
    for sd in mini_nusc.sample_data:
        t_sample = ts[sd["sample_token"]]
        if sd["channel"] == LIDAR:
            assert 0 <= t_sample - sd["timestamp"] < 500_000
        else:
            assert -50_000 < t_sample - sd["timestamp"] < 550_000


def test_annotations_match_the_truth_boxes(mini_nusc, mini_truth):
    for ann in mini_nusc.sample_annotation:
        sample = mini_nusc.get("sample", ann["sample_token"])
        inst = mini_nusc.get("instance", ann["instance_token"])
        scene = mini_truth.scene_at(sample["timestamp"]).world
        centre = np.asarray(ann["translation"])
        ids = mini_truth.box_id_at(centre[None] + [0, 0, ann["size"][2] / 2], sample["timestamp"])
        box = mini_truth.box(int(ids[0]))
        assert box in scene.boxes
        assert np.allclose(box.centre(sample["timestamp"]), centre)
        assert list(box.size) == ann["size"]
        assert mini_nusc.get("category", inst["category_token"])["name"] == box.category == ann["category_name"]
        assert ann["visibility_token"] in {"1", "2", "3", "4"}
    moving = {mini_nusc.get("attribute", a)["name"] for ann in mini_nusc.sample_annotation
              for a in ann["attribute_tokens"]}
    assert {"vehicle.moving", "vehicle.parked"} <= moving


def test_ego_paths_turn_left_right_and_stop(mini_nusc, mini_truth):
    kinds = {}
    for scene in mini_truth.scenes:
        t0, t1 = scene.t_start_us, scene.t_end_us
        _, q0 = mini_truth.ego_pose(t0)
        _, q1 = mini_truth.ego_pose(t1)
        yaw = lambda q: 2 * np.arctan2(q[3], q[0])  # noqa: E731
        dyaw = (yaw(q1) - yaw(q0) + np.pi) % (2 * np.pi) - np.pi
        p0, _ = mini_truth.ego_pose(t1 - 500_000)
        p1, _ = mini_truth.ego_pose(t1)
        kinds[scene.world.kind] = (dyaw, np.linalg.norm(p1 - p0))
    assert kinds["left"][0] > 0.3 and kinds["right"][0] < -0.3 and abs(kinds["straight"][0]) < 0.1
    assert kinds["stop"][1] < 0.01 < kinds["straight"][1]


def test_trainval_world_tables_only(tmp_path):
    from nuscenes.nuscenes import NuScenes

    res = generate(tmp_path, version="v1.0-trainval", scenes=6, keyframes=3, blobs=False, text=False)
    nusc = NuScenes("v1.0-trainval", str(res["dataroot"]), verbose=False)
    names = {s["name"] for s in nusc.scene}
    assert names <= set(SPLITS["train"]) | set(SPLITS["val"])
    assert len(names & set(SPLITS["train"])) == 3 and len(names & set(SPLITS["val"])) == 3
    assert len(nusc.sample) == 18
    assert not (Path(res["dataroot"]) / "samples").exists()
    assert all(s["num_lidar_pts"] >= 0 for s in nusc.sample_annotation)


def test_bad_arguments_are_refused(tmp_path):
    from pipeline.errors import PipelineError

    with pytest.raises(PipelineError):
        generate(tmp_path, scenes=11, text=False)
    with pytest.raises(PipelineError):
        generate(tmp_path, keyframes=0, text=False)
    with pytest.raises(PipelineError):
        generate(tmp_path, version="v2.0", text=False)


def test_test_version_world_has_no_annotations(tmp_path):
    from nuscenes.nuscenes import NuScenes

    res = generate(tmp_path, version="v1.0-test", scenes=2, keyframes=2, blobs=False, text=False)
    nusc = NuScenes("v1.0-test", str(res["dataroot"]), verbose=False)
    assert {s["name"] for s in nusc.scene} <= set(SPLITS["test"])
    assert nusc.sample_annotation == [] and nusc.instance == [] and len(nusc.sample) == 4
