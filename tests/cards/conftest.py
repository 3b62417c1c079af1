"""A small fake build directory on disk for the card tests: index tables, stage manifests,
quarantine logs, a text report, and real shard sets written with the shards helper's encoders."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.build import StageSummary, make_context
from pipeline.configs import BuildConfig
from pipeline.constants import CAMERAS
from pipeline.errors import DataError, Quarantine
from pipeline.files import atomic_write_json

SPLIT = "mini_train"
SCENES = ("scene-0061", "scene-0553", "scene-0655")
KF_PER_SCENE = 8                     # 24 keyframes, one quarantined by "shards"
TEXT_REPORT = {"sources": {
    "omnidrive": {"read": 14, "joined": 9, "quarantined": 2, "orphaned": 3, "keyframes_covered": 9,
                  "status": "ok", "quarantine_reasons": {"invalid JSON": 2}},
    "nuinteract": {"read": 11, "joined": 11, "quarantined": 0, "orphaned": 0, "keyframes_covered": 11},
    "nuscenes_qa": {"read": 60, "joined": 57, "quarantined": 0, "orphaned": 3, "keyframes_covered": 12},
    "drivelm": {"read": 30, "joined": 29, "quarantined": 1, "orphaned": 0, "keyframes_covered": 2,
                "quarantine_reasons": {"image path disagrees with the nuScenes tables": 1}},
}, "keyframes": 24, "keyframes_without_text": 0}
QUARANTINE = {  # stage -> [(source, reason, unit)]
    "text": [("omnidrive", "invalid JSON", "desc/a.json"), ("omnidrive", "invalid JSON", "desc/b.json"),
             ("drivelm", "image path disagrees with the nuScenes tables", "drivelm/kf7")],
    "shards": [(None, "zero-byte JPEG", "tok0005")],
}


def _token(i: int) -> str:
    return f"{i:032x}"


def _jpeg(rng: np.random.Generator) -> bytes:
    ok, buf = cv2.imencode(".jpg", rng.integers(0, 255, (18, 32, 3), dtype=np.uint8))
    assert ok
    return buf.tobytes()


def _pose(token: str, k: int, last: int) -> dict[str, Any]:
    frames = []
    for slot in range(4):
        valid = k + 2 * slot <= last
        src = slot if valid else max(s for s in range(4) if k + 2 * s <= last)
        frames.append({"token": f"{token}-{src}", "timestamp": 1_000_000 * slot, "valid": valid, "src": src,
                       "lidar_sd_token": f"lidar-{token}-{src}", "ego2global": np.eye(4), "lidar2ego": np.eye(4),
                       "lidar0_from_lidark": np.eye(4), "can_bus": np.zeros(18)})
    eye = np.eye(4)
    calib = {"cam_intrinsic": np.tile(np.eye(3), (6, 1, 1)), "cam2img": np.tile(np.eye(3), (6, 1, 1)),
             "lidar2cam": np.tile(eye, (6, 1, 1)), "lidar2img": np.tile(eye, (6, 1, 1)),
             "lidar2ego": eye, "ego2global": eye}
    return {"frames": frames, "calib": calib, "can_available": True,
            "all_futures_valid": all(f["valid"] for f in frames),
            "plan": {"waypoints": np.zeros((6, 3)), "mask": np.ones(6, bool), "command": 2}}


def _points(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (rng.normal(size=(n, 3)).astype(np.float32), rng.integers(0, 255, n).astype(np.uint8),
            rng.integers(0, 32, n).astype(np.uint8))


def _keyframe_samples(rng: np.random.Generator) -> list[tuple[str, dict[str, bytes]]]:
    from pipeline.shards.format import encode_keyframe, unique_frames

    samples = []
    i = 0
    for s, scene in enumerate(SCENES):
        for k in range(KF_PER_SCENE):
            token = _token(i)
            i += 1
            if token == _token(5):      # quarantined by the shards stage
                continue
            pose = _pose(token, k, KF_PER_SCENE - 1)
            tokens, _ = unique_frames(pose["frames"])
            points = {t: _points(int(rng.integers(50, 400)), rng) for t in tokens}
            records = [{"sample_token": token, "source": src, "kind": "qa", "position": j, "question": "q?",
                        "answer": "a", "view": "", "meta": {}, "file": "f.json"}
                       for j, src in enumerate(["nuscenes_qa"] * (1 + k) + ["omnidrive"] * (s % 2))]
            masked = [{"masked_cam": m, "question": "q", "answer": "c", "views": []}
                      for m in range(-1, 6)] if k != 1 else []
            meta = {"token": token, "scene_name": scene, "scene_token": f"st{s}", "split": SPLIT,
                    "timestamp": 1000 * i, "frame_idx": k, "location": "singapore-onenorth",
                    "cams": list(CAMERAS), "image_size": [[32, 18]] * 6}
            samples.append((token, encode_keyframe(meta=meta, images=[_jpeg(rng) for _ in CAMERAS], pose=pose,
                                                   points=points, records=records, masked=masked)))
    return samples


def _sweep_samples(rng: np.random.Generator) -> list[tuple[str, dict[str, bytes]]]:
    from pipeline.shards.format import encode_sweep

    calib = _pose("x", 0, 9)["calib"]
    out = []
    for i in range(5):
        meta = {"token": f"sw{i:030x}", "scene_name": SCENES[i % 3], "timestamp": 1000 * i}
        out.append((f"sw{i:030x}", encode_sweep(meta=meta, images=[_jpeg(rng) for _ in CAMERAS], calib=calib,
                                                 points=_points(int(rng.integers(100, 900)), rng))))
    return out


def _write_set(split_dir: Path, set_name: str, samples: list, cuts: list[int], config_hash: str) -> None:
    from pipeline.shards.writer import index_dict, shard_name, write_index, write_shard

    set_dir = split_dir / set_name
    infos, start = [], 0
    for n, end in enumerate(cuts + [len(samples)]):
        infos.append(write_shard(set_dir / shard_name(set_name, n), samples[start:end]))
        start = end
    write_index(set_dir, index_dict(set_name, SPLIT, infos, config_hash=config_hash))


def _write_tables(split_dir: Path) -> None:
    names = [scene for scene in SCENES for _ in range(KF_PER_SCENE)]
    kf = pa.table({"sample_token": [_token(i) for i in range(len(names))], "scene_name": names})
    (split_dir / "index").mkdir(parents=True)
    pq.write_table(kf, split_dir / "index" / "keyframes.parquet")
    pq.write_table(pa.table({"scene_name": list(SCENES), "can_available": [True, True, False]}),
                   split_dir / "index" / "scenes.parquet")


def _write_manifests(split_dir: Path, config: BuildConfig) -> list[StageSummary]:
    n_kf = len(SCENES) * KF_PER_SCENE
    totals = {"index": (n_kf, n_kf, 0), "targets": (n_kf, n_kf, 0), "poses": (n_kf, n_kf, 0),
              "text": (115, 106, 3), "augment": (11, 70, 0), "shards": (n_kf, n_kf - 1, 1)}
    summaries = []
    for stage, (n_in, n_out, n_q) in totals.items():
        q = Quarantine(stage, "quarantine")
        for source, reason, unit in QUARANTINE.get(stage, []):
            q.handle(DataError(reason, source=source, file=unit), unit)
        if q.records:
            q.write_jsonl(split_dir / stage / "_quarantine" / "p000.jsonl")
        if stage == "text":     # the text stage partitions by source
            for source, c in TEXT_REPORT["sources"].items():
                atomic_write_json(split_dir / stage / "_parts" / f"{source}.json", {
                    "stage": stage, "partition": source, "counts": {
                        "in": c["read"], "out": c["joined"], "quarantined": c["quarantined"]}})
        cfg = config.stage(stage)
        report = {"examples": 70, "keyframes_captioned": 10, "skipped": {"missing_view": 1}} if stage == "augment" else {}
        atomic_write_json(split_dir / stage / "_manifest.json", {
            "stage": stage, "config": cfg.to_dict(), "config_hash": cfg.config_hash(), "upstream": {},
            "base": "b", "fingerprint": f"fp-{stage}", "partitions": {"p000": "k"},
            "totals": {"in": n_in, "out": n_out, "quarantined": n_q}, "quarantined": n_q, "report": report})
        summaries.append(StageSummary(stage, 1, 0, n_in, {"in": n_in, "out": n_out}, n_q, 0.5, 0.25))
    return summaries


@pytest.fixture(scope="session")
def fake_build(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """{ctx, config, summaries, split_dir, text_root}: a complete small build on disk."""
    pytest.importorskip("pipeline.shards.writer", reason="the shards helper's writer is not available yet")
    root = tmp_path_factory.mktemp("fakebuild")
    nus, text = root / "nuscenes", root / "text"
    (nus / "v1.0-mini").mkdir(parents=True)
    (nus / "v1.0-mini" / "scene.json").write_text("[]")
    for name in ("omnidrive", "nuinteract", "nuscenes_qa", "drivelm"):
        (text / name).mkdir(parents=True)
        (text / name / "x.json").write_text("{}")
    config = BuildConfig().merged({"targets": {"roi": [-51.2, -51.2, -3.0, 51.2, 51.2, 5.0]}})
    ctx = make_context(config, split=SPLIT, nuscenes=nus, version="v1.0-mini", text=text, out=root / "out")
    split_dir = Path(ctx.out)
    _write_tables(split_dir)
    summaries = _write_manifests(split_dir, config)
    atomic_write_json(split_dir / "text" / "report.json", TEXT_REPORT)
    rng = np.random.default_rng(0)
    _write_set(split_dir, "keyframes", _keyframe_samples(rng), [4, 8], config.shards.config_hash())
    _write_set(split_dir, "sweeps", _sweep_samples(rng), [3], config.shards.config_hash())
    return {"ctx": ctx, "config": config, "summaries": summaries, "split_dir": split_dir, "text_root": text}


@pytest.fixture(scope="session")
def fake_outputs(fake_build: dict[str, Any]) -> dict[str, Any]:
    """The result of write_build_outputs on the fake build (run once)."""
    from pipeline.cards import write_build_outputs

    return write_build_outputs(fake_build["ctx"], fake_build["config"], fake_build["summaries"],
                               tokenizer_stats={"image_tokens": 2025, "n": 5, "max": 4200,
                                                "exceed": {"4096": 1, "8192": 0},
                                                "lengths": [2100, 2200, 2350, 2500, 4200]})


def read_card(path: Path) -> tuple[dict[str, Any], str]:
    """(front matter dict, body) of a card; asserts the '---' delimiters."""
    import yaml

    text = path.read_text()
    assert text.startswith("---\n"), "card must start with YAML front matter"
    head, sep, body = text[4:].partition("\n---\n")
    assert sep, "front matter is not closed by '---'"
    return yaml.safe_load(head), body


def md_tables(body: str) -> list[list[dict[str, str]]]:
    """Every markdown table of a body as a list of row dicts (header -> cell)."""
    tables, lines = [], body.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("| ") and i + 1 < len(lines) and lines[i + 1].startswith("|---"):
            head = [c.strip() for c in lines[i].strip("|").split(" | ")]
            rows, i = [], i + 2
            while i < len(lines) and lines[i].startswith("| "):
                cells = [c.strip() for c in lines[i].strip().strip("|").split(" | ")]
                rows.append(dict(zip(head, cells)))
                i += 1
            tables.append(rows)
        else:
            i += 1
    return tables


def json_load(path: Path) -> Any:
    return json.loads(Path(path).read_text())
