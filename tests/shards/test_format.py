"""Sample encoding/decoding: member names, exact round trip, determinism, no pickle, schema versions."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from pipeline.errors import DataError, PipelineError
from pipeline.shards import format as fmt

from .conftest import keyframe_members, points, pose, sweep_members, token


def test_keyframe_members_are_the_contract_names():
    members = keyframe_members(1)
    assert sorted(members) == sorted(fmt.KEYFRAME_MEMBERS)
    assert all(m == m.lower() and m.count(".") == 1 for m in members)
    assert sorted(sweep_members(1)) == sorted(fmt.SWEEP_MEMBERS)


def test_encoding_is_byte_identical_across_calls():
    assert keyframe_members(3) == keyframe_members(3)
    assert keyframe_members(3)["lidar.npz"] != keyframe_members(4)["lidar.npz"]


def test_npz_has_fixed_zip_dates_and_no_pickle():
    data = fmt.npz_bytes({"b": np.zeros(3, np.uint8), "a": np.eye(2)})
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        assert [i.filename for i in zf.infolist()] == ["a.npy", "b.npy"]
        assert {i.date_time for i in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}
    with pytest.raises(TypeError):
        fmt.npz_bytes({"o": np.array([{"x": 1}], dtype=object)})


def test_decode_round_trip_keyframe():
    i = 2
    out = fmt.decode_sample({"__key__": token(i), **{f"{token(i)}.{k}": v for k, v in keyframe_members(i).items()}})
    assert out["__key__"] == token(i)
    meta = out["meta"]
    assert meta["schema_version"] == fmt.SCHEMA_VERSION and meta["set"] == "keyframes"
    assert meta["frame_valid"] == [True, True, True, False] and meta["frame_src"] == [0, 1, 2, 2]
    assert meta["all_futures_valid"] is False
    assert set(out["images"]) == {"CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT",
                                  "CAM_BACK_RIGHT"}
    np.testing.assert_array_equal(out["calib"]["lidar2img"], pose(i)["calib"]["lidar2img"])
    lidar = out["lidar"]
    # hold-last: slot 3 points at the same unique frame as slot 2; only 3 frames stored
    assert lidar["frame_of_slot"].tolist() == [0, 1, 2, 2] and len(lidar["offsets"]) == 4
    for slot, k in [(0, 0), (1, 1), (2, 2), (3, 2)]:
        np.testing.assert_array_equal(fmt.frame_points(lidar, slot), points(1000 * i + k, 40 + k)[0])
    assert lidar["xyz"].dtype == np.float32 and lidar["intensity"].dtype == np.uint8
    assert out["ego"]["can_bus"].shape == (4, 18) and out["ego"]["valid"].tolist() == [True, True, True, False]
    assert out["plan"]["command"].shape == () and int(out["plan"]["command"]) == 2
    assert out["text"]["records"][0]["answer"] == "caption 2" and len(out["text"]["masked"]) == 7


def test_rays_recover_points_exactly():
    xyz = points(5)[0]
    direction, depth = fmt.rays_from_points(xyz)
    np.testing.assert_allclose(direction * depth[:, None], xyz, rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(direction, axis=1), 1.0, atol=1e-12)


def test_schema_version_major_checked():
    fmt.check_schema_version("1.7.3")
    for bad in ("2.0.0", "0.9.0", "x"):
        with pytest.raises(PipelineError, match="unknown schema major version"):
            fmt.check_schema_version(bad)
    members = keyframe_members(1)
    meta = json.loads(members["meta.json"])
    meta["schema_version"] = "2.0.0"
    members["meta.json"] = json.dumps(meta).encode()
    with pytest.raises(PipelineError, match="unknown schema major version 2"):
        fmt.decode_sample(members)


def test_decode_names_missing_members():
    members = keyframe_members(1)
    del members["ego.npz"]
    with pytest.raises(DataError, match="ego.npz"):
        fmt.decode_sample(members)


def test_schema_files_carry_the_format_version():
    from pipeline.schema import schema_version

    for name in ("shard_keyframes", "shard_sweeps", "shard_index"):
        assert schema_version(name) == fmt.SCHEMA_VERSION
