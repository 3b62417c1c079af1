"""Recipe outputs against the sample contract (schemas/loader_sample.json) on a real shard set."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from pipeline.constants import CAMERAS
from pipeline.errors import PipelineError
from pipeline.loader import RECIPES, ShardDataset
from pipeline.loader.recipes import HERMES_DEPTH_SCALE
from tests.loader.shardsets import COUNTS, write_sweep_set

SCHEMA = Path(__file__).resolve().parents[2] / "schemas" / "loader_sample.json"


def first(shard_dir, recipe="joint", **kw):
    return next(iter(ShardDataset(shard_dir, recipe=recipe, **kw)))


def test_joint_sample_contract(shard_dir):
    s = first(shard_dir)
    assert isinstance(s["token"], str) and s["token"] == s["__key__"] == "s00k000"
    assert s["images"].dtype == np.uint8 and s["images"].shape == (6, 8, 16, 3)
    # the test JPEGs hold R = 40 (k+1), B = 255 - R: RGB order, HERMES camera order
    assert abs(int(s["images"][2, 0, 0, 0]) - 120) <= 3 and abs(int(s["images"][2, 0, 0, 2]) - 135) <= 3
    assert s["cams"] == list(CAMERAS) and s["lidar2img"].shape == (6, 4, 4)
    assert len(s["frames"]) == 4
    # keyframe 0 of each shard holds its last frame after +0.5 s... (n_valid = 2): slots 2, 3 repeat slot 1
    valid = [f["valid"] for f in s["frames"]]
    assert valid == [True, True, False, False]
    assert s["frames"][3]["token"] == s["frames"][1]["token"]
    assert np.array_equal(s["frames"][3]["points"], s["frames"][1]["points"])
    for f in s["frames"]:
        assert f["points"].dtype == np.float32 and f["points"].shape[1] == 5
        assert f["can_bus"].shape == (18,) and f["lidar0_from_lidark"].shape == (4, 4)
        assert f["ray_dir"].shape == (len(f["points"]), 3) and f["ray_depth"].shape == (len(f["points"]),)
        assert np.allclose(f["ray_origin"], 0)
        assert np.allclose(f["ray_dir"] * f["ray_depth"][:, None], f["points"][:, :3], atol=1e-4)
    assert s["plan"]["waypoints"].shape == (6, 3) and s["plan"]["mask"].dtype == bool
    assert s["plan"]["command"] in (0, 1, 2)
    conv = s["conversation"]
    assert conv[0]["from"] == "human" and conv[0]["value"].startswith("<image>\n")
    assert {t["from"] for t in conv} == {"human", "gpt"}
    assert any("A road scene s00k000." == t["value"] for t in conv)
    assert s["all_futures_valid"] is False


def test_depth_scaling_and_point_ray_options(shard_dir):
    plain = first(shard_dir, conversation=False)
    scaled = first(shard_dir, conversation=False, scale_depth=True)
    assert np.allclose(scaled["frames"][0]["ray_depth"], plain["frames"][0]["ray_depth"] * HERMES_DEPTH_SCALE)
    bare = first(shard_dir, conversation=False, points=False, rays=False, images=False)
    assert "points" not in bare["frames"][0] and "ray_dir" not in bare["frames"][0] and "images" not in bare


def test_align_yields_seven_masked_variants_per_captioned_keyframe(shard_dir):
    samples = list(ShardDataset(shard_dir, recipe="align"))
    per_key = Counter(s["token"] for s in samples)
    assert set(per_key.values()) == {7} and len(per_key) == 25      # even keyframes are captioned
    group = [s for s in samples if s["token"] == "s01k002"]
    assert sorted(s["masked_cam"] for s in group) == list(range(-1, 6))
    full = next(s for s in group if s["masked_cam"] == -1)
    for s in group:
        k = s["masked_cam"]
        assert len(s["frames"]) == 1
        assert s["conversation"][1]["value"] == f"caption s01k002 without {k}"
        for cam in range(6):
            if cam == k:
                assert not s["images"][cam].any()                  # the black mask image
            else:
                assert np.array_equal(s["images"][cam], full["images"][cam])
        assert np.array_equal(s["lidar2img"], full["lidar2img"])  # calibration unchanged


def test_refine_and_eval(shard_dir, tmp_path):
    r = first(shard_dir, recipe="refine")
    assert len(r["frames"]) == 1 and r["conversation"][0]["value"].startswith("<image>\n")
    (tmp_path / "val").mkdir()
    (tmp_path / "val" / "keyframes").symlink_to(shard_dir)
    ev = ShardDataset(tmp_path, recipe="eval", shuffle=True, conversation=False, images=False)
    assert ev.shuffle is False                                        # eval always reads in order
    keys = [(s["__index__"], s["all_futures_valid"]) for s in ev]
    assert [i for i, _ in keys] == list(range(46))
    assert sum(v for _, v in keys) == sum(1 for n in COUNTS for i in range(n) if i % 3)  # every third holds last


def test_pretrain_needs_a_sweeps_set(shard_dir):
    with pytest.raises(PipelineError, match="reads the sweeps set"):
        ShardDataset(shard_dir / "index.json", recipe="pretrain")
    with pytest.raises(PipelineError, match="unknown recipe 'stage9'"):
        ShardDataset(shard_dir, recipe="stage9")


def test_pretrain_reads_the_sweeps_set(tmp_path):
    write_sweep_set(tmp_path / "train" / "sweeps")
    samples = list(ShardDataset(tmp_path, recipe="pretrain"))
    assert [s["token"] for s in samples] == ["sw0x0", "sw0x1", "sw0x2", "sw0x3", "sw1x0", "sw1x1", "sw1x2"]
    s = samples[1]
    assert s["images"].shape == (6, 8, 16, 3) and len(s["frames"]) == 1
    f = s["frames"][0]
    assert f["valid"] and f["token"] == "sw0l1" and f["points"].shape == (51, 5)
    assert np.allclose(f["points"][:, 4], 1) and f["can_bus"].shape == (18,)


def test_schema_describes_every_recipe(shard_dir, tmp_path):
    schema = json.loads(SCHEMA.read_text())
    assert set(schema["recipes"]) == set(RECIPES)
    for name, spec in schema["recipes"].items():
        assert set(spec["required"]) <= set(schema["properties"]), name
    (tmp_path / "val").mkdir()
    (tmp_path / "val" / "keyframes").symlink_to(shard_dir)
    (tmp_path / "train").mkdir()
    (tmp_path / "train" / "keyframes").symlink_to(shard_dir)
    write_sweep_set(tmp_path / "train" / "sweeps")
    for name, spec in schema["recipes"].items():
        sample = next(iter(ShardDataset(tmp_path, recipe=name)))
        assert set(spec["required"]) <= set(sample), (name, set(spec["required"]) - set(sample))
        assert set(sample) <= set(schema["properties"]), (name, set(sample) - set(schema["properties"]))
        for frame in sample.get("frames", []):
            assert set(frame) <= set(schema["properties"]["frames"]["items"]["properties"])
