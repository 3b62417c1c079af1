"""Bad camera JPEGs and upstream-quarantined keyframes at the shards stage (issue #9, shard part).

One small world, one keyframe per corruption: zero bytes, truncated, not a JPEG, wrong size vs the
other cameras, missing file, and a bad LiDAR file (quarantined upstream by `targets`). Each keyframe
is quarantined with a reason naming the file, the channel and the sample, and is absent from the
shards; under strict the build stops with that DataError.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.errors import PipelineError, read_quarantine
from pipeline.shards.verify import iter_samples, verify
from tests.conftest import run_build

#: keyframe index (in scene order) -> (channel, corruption)
CORRUPTIONS = {
    1: ("CAM_FRONT", "zero_bytes"),
    2: ("CAM_BACK", "truncated"),
    3: ("CAM_FRONT_LEFT", "not_jpeg"),
    5: ("CAM_BACK_RIGHT", "wrong_size"),
    7: ("CAM_BACK_LEFT", "missing"),
    0: ("LIDAR_TOP", "lidar_truncated"),
}
EXPECTED_REASON = {
    "zero_bytes": "zero-byte JPEG", "truncated": "truncated JPEG", "not_jpeg": "not a JPEG",
    "wrong_size": "size differs from the other cameras", "missing": "camera JPEG missing",
    "lidar_truncated": "quarantined upstream in stage targets",
}


def keyframe_files(dataroot: Path, version: str) -> list[tuple[str, dict[str, str]]]:
    """[(sample token, {channel: relative filename})] of the keyframes in time order (from the JSON tables)."""
    tables = dataroot / version
    samples = sorted(json.loads((tables / "sample.json").read_text()), key=lambda s: s["timestamp"])
    sensors = {s["token"]: s["channel"] for s in json.loads((tables / "sensor.json").read_text())}
    calib = {c["token"]: sensors[c["sensor_token"]] for c in json.loads((tables / "calibrated_sensor.json").read_text())}
    files: dict[str, dict[str, str]] = {}
    for sd in json.loads((tables / "sample_data.json").read_text()):
        if sd["is_key_frame"]:
            files.setdefault(sd["sample_token"], {})[calib[sd["calibrated_sensor_token"]]] = sd["filename"]
    return [(s["token"], files[s["token"]]) for s in samples]


def corrupt(path: Path, kind: str) -> None:
    data = path.read_bytes()
    if kind == "zero_bytes":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif kind == "not_jpeg":
        ok, png = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))
        path.write_bytes(png.tobytes())
    elif kind == "wrong_size":
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        path.write_bytes(cv2.imencode(".jpg", cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2)))[1].tobytes())
    elif kind == "missing":
        path.unlink()
    elif kind == "lidar_truncated":
        path.write_bytes(data[:-7])


@pytest.fixture(scope="module")
def bad_world(tmp_path_factory):
    from pipeline.synthetic.generate import generate   # (the package attribute is shadowed by the submodule once imported)

    w = generate(tmp_path_factory.mktemp("badcam_world"), version="v1.0-mini", scenes=1, keyframes=8, seed=3,
                 text=False)
    root = Path(w["dataroot"])
    frames = keyframe_files(root, w["version"])
    victims = {}
    for i, (channel, kind) in CORRUPTIONS.items():
        token, files = frames[i]
        corrupt(root / files[channel], kind)
        victims[kind] = (token, channel, files[channel])
    return w, victims, [t for t, _ in frames]


@pytest.fixture(scope="module")
def bad_build(bad_world, tmp_path_factory):
    from distributed import Client, LocalCluster

    w, _, _ = bad_world
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0",
                           silence_logs=logging.WARNING)
    with Client(cluster) as c:
        result = run_build(w, tmp_path_factory.mktemp("badcam_out"), c, {"shards": {"max_samples_per_shard": 3}})
    cluster.close()
    return result


def _shard_keys(split_dir: Path, set_name: str) -> set[str]:
    index = json.loads((split_dir / set_name / "index.json").read_text())
    return {k for e in index["shardlist"] for k, _ in iter_samples(split_dir / set_name / e["url"])}


@pytest.mark.parametrize("kind", list(EXPECTED_REASON))
def test_bad_input_keyframe_is_quarantined_and_absent(bad_world, bad_build, kind):
    _, victims, _ = bad_world
    token, channel, rel = victims[kind]
    split_dir = bad_build.ctx.out_path
    assert token not in _shard_keys(split_dir, "keyframes")
    records = [q for q in read_quarantine(sorted((split_dir / "shards" / "_quarantine").glob("*.jsonl")))
               if q.unit == token]
    assert len(records) == 1, records
    q = records[0]
    assert EXPECTED_REASON[kind] in q.reason, q
    if channel != "LIDAR_TOP":
        assert (q.file, q.field, q.record) == (rel, channel, token)
    else:
        assert q.file and Path(q.file).name == Path(rel).name and q.record == token   # names the LiDAR file


def test_accounting_and_verify_with_bad_input(bad_world, bad_build):
    _, victims, tokens = bad_world
    split_dir = bad_build.ctx.out_path
    index = json.loads((split_dir / "keyframes" / "index.json").read_text())
    assert index["planned"] == len(tokens) == index["nsamples"] + index["quarantined"]
    assert index["quarantined"] == len(victims)
    assert _shard_keys(split_dir, "keyframes") == set(tokens) - {v[0] for v in victims.values()}
    assert verify(split_dir).ok


@pytest.mark.parametrize("kind", ["zero_bytes", "wrong_size"])
def test_strict_raises_the_data_error_and_writes_no_shard(bad_world, bad_build, tmp_path, kind):
    """Under strict the shard task raises the camera's DataError and leaves no shard (nor temp file)."""
    import dataclasses
    import shutil

    from pipeline.configs import ShardsConfig
    from pipeline.errors import DataError, Quarantine
    from pipeline.stages.shards import ShardsStage

    _, victims, _ = bad_world
    token, channel, rel = victims[kind]
    ctx = bad_build.ctx
    shutil.copytree(ctx.out_path, tmp_path / ctx.split)
    ctx = dataclasses.replace(ctx, out=str(tmp_path / ctx.split), on_error="strict")
    config = ShardsConfig(max_samples_per_shard=3)
    stage = ShardsStage()
    part = next(p for p in stage.partitions(ctx, config) if token in [t for t, _ in p.payload["samples"]])
    only = [[t, pid] for t, pid in part.payload["samples"] if t == token]   # (other victims may share it)
    part = dataclasses.replace(part, payload={**part.payload, "samples": only})
    with pytest.raises(DataError) as info:
        stage.run(ctx, config, part, Quarantine("shards", "strict"))
    assert (info.value.file, info.value.field, info.value.record) == (rel, channel, token)
    set_dir = ctx.out_path / part.payload["set"]
    assert not (set_dir / part.payload["shard"]).exists()
    assert not [p for p in set_dir.iterdir() if p.name.startswith(".")]


def test_strict_build_stops_naming_the_bad_file(bad_world, tmp_path):
    from distributed import Client, LocalCluster

    w, victims, _ = bad_world
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0",
                           silence_logs=logging.WARNING)
    with Client(cluster) as c:
        with pytest.raises(PipelineError) as info:
            run_build(w, tmp_path, c, {"run": {"on_error": "strict", "progress": False}})
    cluster.close()
    assert Path(victims["lidar_truncated"][2]).name in str(info.value)   # targets runs first and stops
    assert not list(tmp_path.glob("*/keyframes/*.tar"))
