"""CAN bus expansion at 50 Hz consistent with the ego poses; truth bookkeeping."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pyquaternion import Quaternion


def test_can_bus_is_50hz_and_follows_the_ego_trajectory(mini_world, mini_nusc, mini_truth):
    from nuscenes.can_bus.can_bus_api import NuScenesCanBus

    can = NuScenesCanBus(dataroot=str(mini_world["dataroot"]))
    assert len(mini_truth.no_can_scenes) == 1
    after_first = 0
    for scene in mini_nusc.scene:
        path = Path(mini_world["dataroot"]) / "can_bus" / f"{scene['name']}_pose.json"
        if scene["name"] in mini_truth.no_can_scenes:
            assert not path.exists() and not path.with_name(f"{scene['name']}_meta.json").exists()
            continue
        msgs = can.get_messages(scene["name"], "pose")
        meta = can.get_messages(scene["name"], "meta")
        assert meta["pose"]["message_count"] == len(msgs)
        utime = np.array([m["utime"] for m in msgs])
        assert all(type(m["utime"]) is int for m in msgs)
        assert np.all(np.diff(utime) == 20_000)
        first = mini_nusc.get("sample", scene["first_sample_token"])
        last = mini_nusc.get("sample", scene["last_sample_token"])
        after_first += int(utime[0] > first["timestamp"])
        assert utime[0] < first["timestamp"] + 100_000 and utime[-1] >= last["timestamp"]
        pos = np.array([m["pos"] for m in msgs])
        for m in msgs[::10]:
            trans, quat = mini_truth.ego_pose(m["utime"])
            assert np.allclose(m["pos"], trans, atol=1e-9) and np.allclose(m["orientation"], quat, atol=1e-12)
            assert len(m["vel"]) == len(m["accel"]) == len(m["rotation_rate"]) == 3
        # vel is in the ego frame: finite differences of pos, rotated into the ego frame, match it
        for k in range(5, len(msgs) - 5, 17):
            v_global = (pos[k + 1] - pos[k - 1]) / 0.04
            v_ego = Quaternion(msgs[k]["orientation"]).inverse.rotate(v_global)
            assert np.allclose(v_ego, msgs[k]["vel"], atol=0.02), (scene["name"], k)
            yaw_rate = msgs[k]["rotation_rate"][2]
            assert abs(yaw_rate - msgs[k]["vel"][0] * mini_truth.scene(scene["name"]).world.ego.kappa) < 1e-9
    assert after_first >= 1


def test_truth_files_are_json_and_describe_the_world(mini_world, mini_truth):
    truth_dir = Path(mini_world["truth"])
    world = json.loads((truth_dir / "world.json").read_text())
    lidar = json.loads((truth_dir / "lidar.json").read_text())
    assert set(world["no_can_scenes"]) == set(mini_truth.no_can_scenes)
    assert [s["name"] for s in world["scenes"]] == mini_world["scenes"]
    box = world["scenes"][0]["boxes"][0]
    assert {"id", "category", "size", "colour", "c0", "vel", "yaw", "t_ref_us"} <= set(box)
    assert {"x0", "y0", "yaw0", "v0", "kappa", "t_ref_us"} <= set(world["scenes"][0]["ego"])
    assert any(b["vel"] != [0.0, 0.0] for s in world["scenes"] for b in s["boxes"])
    assert any(b["vel"] == [0.0, 0.0] for s in world["scenes"] for b in s["boxes"])
    colours = [tuple(b["colour"]) for b in world["scenes"][0]["boxes"]]
    assert len(set(colours)) == len(colours)
    assert len(lidar) == 4 * 71 and all(v["n_ego"] > 0 for v in lidar.values())


def test_truth_queries(mini_truth):
    scene = mini_truth.scenes[0]
    box = next(b for b in scene.world.boxes if b.moving)
    t = scene.t_start_us + 1_000_000
    centre = box.centre(t)
    top = centre + [0.0, 0.0, box.size[2] / 2]
    inside = centre
    far = centre + [0.0, 0.0, box.size[2] / 2 + 3.0]
    d = mini_truth.surface_distance(np.array([top, inside, far, [centre[0], centre[1], -2.0]]), t)
    assert d[0] < 1e-9 and np.isclose(d[1], min(box.size) / 2) and np.isclose(d[2], 3.0) and np.isclose(d[3], 2.0)
    ids = mini_truth.box_id_at(np.array([top, far]), t)
    assert ids.tolist() == [box.id, -1]
    # a moving box is somewhere else 1 s later
    assert mini_truth.box_id_at(top[None], t + 1_000_000)[0] != box.id
    dist, hit = mini_truth.cast(top + [0, 0, 5.0], np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]), t)
    assert hit.tolist() == [box.id, -2] and np.isclose(dist[0], 5.0)
