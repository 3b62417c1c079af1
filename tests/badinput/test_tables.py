"""Bad input (issue #9, tables part): corrupted nuScenes tables and paths, on copies of the synthetic world.

Whole-dataset problems (a missing table, a dangling token, duplicate tokens, a table in float seconds) stop
the build in BOTH modes with a DataError naming file, table, record and field. Per-keyframe problems set
the keyframe (the whole scene for a broken `next` chain) aside under `quarantine`, with exact accounting,
and stop the build under `strict`; the rest of the index equals the clean build's.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from pipeline.constants import CAMERAS
from pipeline.errors import PipelineError
from pipeline.synthetic import corrupt
from tests.badinput.conftest import (STRICT, keyframe_rows, quarantine_records, split_dir, stage_manifest,
                                     stage_summary, sweep_tokens, without_frame_idx)
from tests.conftest import run_build

POLICIES = ["quarantine", "strict"]


def build_index(w: dict, out: Path, client, policy: str) -> Any:
    return run_build(w, out, client, STRICT if policy == "strict" else None, stages=["index"])


def expect_stop(w: dict, out: Path, client, policy: str) -> str:
    """The build must stop with a PipelineError (not a bare exception) and write no index table."""
    with pytest.raises(PipelineError) as exc:
        build_index(w, out, client, policy)
    assert not (out / "mini_train" / "index" / "keyframes.parquet").exists()
    return str(exc.value)


# -- whole-dataset problems: stop in both modes --------------------------------------------------------------

@pytest.mark.parametrize("policy", POLICIES)
def test_missing_table_file_stops_naming_file_and_table(corrupted, client, tmp_path, policy):
    w, info = corrupted("table_missing", table="sample_annotation")
    msg = expect_stop(w, tmp_path / "out", client, policy)
    assert "nuScenes table file missing" in msg
    assert "table sample_annotation" in msg and "v1.0-mini/sample_annotation.json" in msg


@pytest.mark.parametrize("policy", POLICIES)
def test_dangling_token_stops_naming_table_record_field(corrupted, client, tmp_path, policy):
    w, info = corrupted("dangling_token", table="sample_data", field="ego_pose_token")
    msg = expect_stop(w, tmp_path / "out", client, policy)
    assert "a record refers to a token that does not exist" in msg
    assert f"'{'f' * 32}' is not a token of table ego_pose" in msg
    assert "table sample_data" in msg and f"record {info['token']}" in msg and "field ego_pose_token" in msg
    assert "v1.0-mini/sample_data.json" in msg


def test_dangling_token_the_devkit_trips_on_is_located_too(corrupted, client, tmp_path):
    # The devkit's reverse index raises a bare KeyError for this one; the message must still locate it.
    w, info = corrupted("dangling_token", table="sample_data", field="calibrated_sensor_token", index=3)
    msg = expect_stop(w, tmp_path / "out", client, "quarantine")
    assert "is not a token of table calibrated_sensor" in msg
    assert f"record {info['token']}" in msg and "field calibrated_sensor_token" in msg


@pytest.mark.parametrize("table,policy", [("sample", "quarantine"), ("sample", "strict"), ("log", "quarantine")])
def test_duplicate_tokens_stop_naming_the_token(corrupted, client, tmp_path, table, policy):
    # sample: the devkit itself fails (KeyError on the replaced token); log: the devkit loads silently.
    w, info = corrupted("duplicate_tokens", table=table, index=1)
    msg = expect_stop(w, tmp_path / "out", client, policy)
    assert "duplicate token in table: second occurrence at record #1" in msg
    assert f"table {table}" in msg and f"record {info['token']}" in msg and "field token" in msg
    assert f"v1.0-mini/{table}.json" in msg


@pytest.mark.parametrize("policy", POLICIES)
def test_float_second_timestamps_table_wide_stops(corrupted, client, tmp_path, policy):
    w, info = corrupted("float_second_timestamps", table="sample_data")
    msg = expect_stop(w, tmp_path / "out", client, policy)
    assert "timestamps are not integer microseconds: every record" in msg and "float seconds?" in msg
    assert "table sample_data" in msg and "field timestamp" in msg and "v1.0-mini/sample_data.json" in msg


def _rewrite(folder: Path, table: str, body: bytes) -> dict:
    root, version = corrupt.dataroot(folder)
    corrupt._replace(root / version / f"{table}.json", body)
    return {}


def _truncated_scene(folder: Path) -> dict:
    root, version = corrupt.dataroot(folder)
    return _rewrite(folder, "scene", (root / version / "scene.json").read_bytes()[:50])


def _log_without_token(folder: Path) -> dict:
    recs = corrupt.load_table(folder, "log")
    del recs[1]["token"]
    corrupt.save_table(folder, "log", recs)
    return {}


@pytest.mark.parametrize("mutate,expected", [
    (_truncated_scene, ["table is not valid JSON", "table scene", "v1.0-mini/scene.json"]),
    (lambda f: _rewrite(f, "attribute", b"{}"),              # the devkit loads this one silently
     ["table must be a JSON list of objects", "table attribute", "v1.0-mini/attribute.json"]),
    (lambda f: _rewrite(f, "sample", b'{"a": 1}'),           # the devkit fails with a TypeError on this one
     ["table must be a JSON list of objects", "table sample", "v1.0-mini/sample.json"]),
    (_log_without_token, ["record has no token", "table log", "record #1", "field token"]),
], ids=["not_json", "dict_table_devkit_loads", "dict_table_devkit_fails", "record_without_token"])
def test_malformed_table_stops_naming_the_file(corrupted, client, tmp_path, mutate, expected):
    w, _ = corrupted(mutate)
    msg = expect_stop(w, tmp_path / "out", client, "quarantine")
    assert all(part in msg for part in expected), msg


# -- per-keyframe problems: quarantine the keyframe (scene for a chain), stop under strict --------------------

def raw_sd(w: dict) -> dict[str, dict[str, Any]]:
    return {r["token"]: r for r in corrupt.load_table(Path(w["dataroot"]).parent, "sample_data")}


def touches(row: dict[str, Any], sds: set[str]) -> bool:
    """Does a clean keyframe row read any of these sample_data (own LiDAR, 6 cameras, LiDAR sweep history)?"""
    own = {row["lidar"]["sd_token"], *(c["sd_token"] for c in row["cams"])}
    return bool((own | {s["sd_token"] for s in row["lidar_sweeps"]}) & sds)


def expected_from_sds(clean: list[dict[str, Any]], sds: set[str]) -> set[str]:
    return {r["sample_token"] for r in clean if touches(r, sds)}


def non_numeric_rotation(folder: Path) -> dict:
    recs = corrupt.load_table(folder, "ego_pose")
    recs[0]["rotation"] = ["a", 0, 0, 0]
    corrupt.save_table(folder, "ego_pose", recs)
    return {"table": "ego_pose", "token": recs[0]["token"], "field": "rotation"}


def next_skips_a_sample(folder: Path) -> dict:
    """Mid-scene, `next` of sample k jumps over sample k+1 to k+2 (same scene): k+1 is off the chain."""
    samples = sorted(corrupt.load_table(folder, "sample"), key=lambda s: (s["scene_token"], s["timestamp"]))
    scene = samples[0]["scene_token"]
    mine = [s for s in samples if s["scene_token"] == scene]
    k = len(mine) // 2
    recs = corrupt.load_table(folder, "sample")
    for r in recs:
        if r["token"] == mine[k]["token"]:
            r["next"] = mine[k + 2]["token"]
    corrupt.save_table(folder, "sample", recs)
    return {"table": "sample", "token": mine[k + 1]["token"], "sample_token": mine[k + 1]["token"], "field": "next",
            "row_changes": {mine[k]["token"]: {"next": mine[k + 2]["token"]}}}


def one_float_timestamp(folder: Path) -> dict:
    """ONE keyframe camera record in float seconds (the rest of the table is fine)."""
    sd = corrupt.keyframe_sd(folder, "CAM_FRONT_LEFT", 2)
    recs = corrupt.load_table(folder, "sample_data")
    for r in recs:
        if r["token"] == sd["token"]:
            r["timestamp"] = r["timestamp"] / 1e6
    corrupt.save_table(folder, "sample_data", recs)
    return {"table": "sample_data", "token": sd["token"], "sample_token": sd["sample_token"], "field": "timestamp"}


def expected_where(name: str, info: dict) -> dict[str, str]:
    """The quarantine record / error location a corruption must produce."""
    if name == "non_unit_quaternion":
        return {"reason": "quaternion is not a unit quaternion", "table": "ego_pose", "record": info["token"],
                "field": "rotation", "detail": "norm 1.5"}
    if name == "zero_quaternion":
        return {"reason": "quaternion is not a unit quaternion", "table": "calibrated_sensor",
                "record": info["token"], "field": "rotation", "detail": "norm 0"}
    if name in ("filename_escape", "symlink_outside"):
        detail = "../../etc/passwd" if name == "filename_escape" else f"{info['file']} is a symlink to {info['target']}"
        return {"reason": "path escapes the dataroot", "table": "sample_data", "record": info["token"],
                "field": "filename", "detail": detail}
    if name == "one_float_timestamp":
        return {"reason": "timestamp is not integer microseconds", "table": "sample_data", "record": info["token"],
                "field": "timestamp"}
    if name == "non_numeric_rotation":
        return {"reason": "not a list of numbers", "table": "ego_pose", "record": info["token"], "field": "rotation"}
    if name == "next_skips_a_sample":
        return {"reason": "sample is not on its scene's next-chain", "table": "sample", "record": info["token"],
                "field": "next"}
    if name in ("sample_missing_camera", "sample_missing_lidar"):
        return {"reason": "sample lacks a sensor channel", "table": "sample", "record": info["sample_token"],
                "field": "data", "detail": info["channel"]}
    reason = {"next_chain_loop": "sample next-chain loops",
              "next_scene_jump": "sample next-chain jumps to another scene"}[name]
    return {"reason": reason, "table": "sample", "record": info["token"], "field": "next"}


def expected_units(name: str, info: dict, w: dict, clean: list[dict[str, Any]]) -> set[str]:
    """The sample tokens a corruption must set aside, derived from the raw tables and the clean index."""
    sd = raw_sd(w)
    if name in ("non_unit_quaternion", "non_numeric_rotation"):
        return expected_from_sds(clean, {t for t, r in sd.items() if r["ego_pose_token"] == info["token"]})
    if name == "zero_quaternion":
        return expected_from_sds(clean, {t for t, r in sd.items() if r["calibrated_sensor_token"] == info["token"]})
    if name in ("filename_escape", "symlink_outside", "one_float_timestamp"):
        return expected_from_sds(clean, {info["token"]})
    if name in ("sample_missing_camera", "sample_missing_lidar", "next_skips_a_sample"):
        return {info["sample_token"]}
    samples = {s["token"]: s for s in corrupt.load_table(Path(w["dataroot"]).parent, "sample")}
    scene = samples[info["token"]]["scene_token"]        # the chain breaks in the scene of the bad record
    return {r["sample_token"] for r in clean if r["scene_token"] == scene}


KEYFRAME_CASES = {
    "non_unit_quaternion": {},
    "zero_quaternion": {},
    "sample_missing_camera": {"channel": "CAM_BACK", "sample_index": 3},
    "sample_missing_lidar": {"sample_index": 0},
    "filename_escape": {"channel": "CAM_FRONT", "sample_index": 5},
    "symlink_outside": {"channel": "CAM_BACK_LEFT", "sample_index": 1},
    "next_chain_loop": {},
    "next_scene_jump": {},
    "one_float_timestamp": {},
    "non_numeric_rotation": {},
    "next_skips_a_sample": {},
}

_BUILTIN = {"one_float_timestamp": one_float_timestamp, "non_numeric_rotation": non_numeric_rotation,
            "next_skips_a_sample": next_skips_a_sample}


def apply_case(corrupted, name: str) -> tuple[dict, dict]:
    fn = _BUILTIN.get(name, name)
    return corrupted(fn, **KEYFRAME_CASES[name])


@pytest.mark.parametrize("name", list(KEYFRAME_CASES))
def test_keyframe_problem_is_quarantined_and_the_rest_equals_clean(corrupted, clean_index, client, tmp_path, name):
    clean_dir = split_dir(clean_index)
    clean = keyframe_rows(clean_dir)
    w, info = apply_case(corrupted, name)
    expected, where = expected_units(name, info, w, clean), expected_where(name, info)
    assert expected and len(expected) < len(clean)          # the case really removes some, not all

    result = build_index(w, tmp_path / "out", client, "quarantine")
    out = split_dir(result)
    summary = stage_summary(result)
    n = len(clean)
    assert (summary.counts["in"], summary.counts["out"], summary.counts["quarantined"]) == \
        (n, n - len(expected), len(expected))
    assert summary.quarantined == len(expected)                       # per-reason totals add up to the same
    assert stage_manifest(out)["quarantined"] == len(expected)
    parts = [json.loads(p.read_text()) for p in (out / "index" / "_parts").glob("*.json")]
    assert sum(Counter(p["quarantine"]["nuscenes"]).total() for p in parts) == len(expected)
    assert {r for p in parts for r in p["quarantine"]["nuscenes"]} == {where["reason"]}

    records = quarantine_records(out)
    keyframe_recs = [r for r in records if ":" not in r.unit]
    assert {r.unit for r in keyframe_recs} == expected and len(keyframe_recs) == len(expected)
    for r in keyframe_recs:
        assert r.stage == "index"
        assert {k: getattr(r, k) for k in where} == where

    rows = keyframe_rows(out)
    changes = info.get("row_changes", {})                # the corrupted field itself, where a kept row shows it
    want = [{**r, **changes.get(r["sample_token"], {})} for r in clean if r["sample_token"] not in expected]
    assert without_frame_idx(rows) == without_frame_idx(want)
    for scene in {r["scene_name"] for r in rows}:
        assert [r["frame_idx"] for r in rows if r["scene_name"] == scene] == \
            list(range(sum(r["scene_name"] == scene for r in rows)))

    dropped_sweeps = sweep_tokens(clean_dir) - sweep_tokens(out)
    sweep_units = {r.unit.split(":", 1)[1] for r in records if r.unit.startswith("sweep:")}
    assert summary.counts["sweeps_quarantined"] == len(sweep_units)
    gone_scenes = {r["scene_name"] for r in clean} - {r["scene_name"] for r in rows}
    assert sweep_tokens(out) <= sweep_tokens(clean_dir)
    if gone_scenes:
        import pyarrow.parquet as pq
        sw = pq.read_table(clean_dir / "index" / "sweeps.parquet", columns=["sd_token", "scene_name"]).to_pylist()
        assert dropped_sweeps == {s["sd_token"] for s in sw if s["scene_name"] in gone_scenes}
    else:
        assert dropped_sweeps == sweep_units


@pytest.mark.parametrize("name", list(KEYFRAME_CASES))
def test_keyframe_problem_stops_a_strict_build_naming_it(corrupted, client, tmp_path, name):
    w, info = apply_case(corrupted, name)
    msg = expect_stop(w, tmp_path / "out", client, "strict")
    where = expected_where(name, info)
    assert msg.startswith("stage index, partition all: " + where["reason"])
    assert f"table {where['table']}" in msg and f"record {where['record']}" in msg and f"field {where['field']}" in msg


def test_cli_exits_2_with_error_line_not_traceback(corrupted, client, tmp_path):
    # One run (a CLI start costs ~10 s here): the default policy, quarantine, still exits 2 on a
    # whole-dataset problem; strict per-keyframe stops are covered through the build API above.
    w, info = corrupted("dangling_token")
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline", "build", "--split", "mini_train", "--nuscenes", str(w["dataroot"]),
         "--version", w["version"], "--out", str(tmp_path / "out"), "--stages", "index",
         "--scheduler", client.scheduler.address, "--no-progress", "--on-error", "quarantine"],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    line = next(x for x in proc.stderr.splitlines() if x.startswith("error: "))
    assert "a record refers to a token that does not exist" in line and f"record {info['token']}" in line
    assert "field ego_pose_token" in line and "table sample_data" in line
    assert not (tmp_path / "out" / "mini_train" / "index" / "keyframes.parquet").exists()


def shard_keys(out_split: Path, set_name: str) -> set[str]:
    from pipeline.shards.verify import iter_samples

    index = json.loads((out_split / set_name / "index.json").read_text())
    return {k for e in index["shardlist"] for k, _ in iter_samples(out_split / set_name / e["url"])}


def test_whole_build_equals_clean_build_minus_the_quarantined_keyframe(built, corrupted, client, tmp_path):
    """The full build (every stage) with one escaping camera path: the keyframe shards are the clean
    build's minus that keyframe, the sweep shards minus that camera frame; the index minus the same."""
    clean_dir = split_dir(built)
    if not (clean_dir / "keyframes" / "index.json").exists():
        pytest.skip("the shards stage is not available in this checkout")
    w, info = corrupted("filename_escape", channel="CAM_FRONT", sample_index=5)
    result = run_build(w, tmp_path / "out", client)
    out = split_dir(result)
    expected = expected_units("filename_escape", info, w, keyframe_rows(clean_dir))
    assert expected == {info["sample_token"]}
    assert without_frame_idx(keyframe_rows(out)) == \
        without_frame_idx([r for r in keyframe_rows(clean_dir) if r["sample_token"] not in expected])
    clean_keys = shard_keys(clean_dir, "keyframes")
    assert info["sample_token"] in clean_keys
    assert shard_keys(out, "keyframes") == clean_keys - expected
    clean_sweeps = shard_keys(clean_dir, "sweeps")
    assert info["token"] in clean_sweeps                       # the CAM_FRONT frame keys a sweep sample
    assert shard_keys(out, "sweeps") == clean_sweeps - {info["token"]}
    listed = {r.unit for r in quarantine_records(out) if ":" not in r.unit}
    assert listed == expected


def test_clean_world_has_the_channels_the_cases_assume(clean_index):
    # Guards the expectations above: 6 cameras per row, and two scenes so a chain break leaves one.
    rows = keyframe_rows(split_dir(clean_index))
    assert all([c["channel"] for c in r["cams"]] == list(CAMERAS) for r in rows)
    assert len({r["scene_name"] for r in rows}) >= 2
    assert stage_summary(clean_index).quarantined == 0
