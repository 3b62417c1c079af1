"""Smoke test of the benchmark harness on a tiny world: it runs and writes its JSON and Markdown.

No timing assertions: only that every section is produced, the devkit baseline's output equals the
pipeline's targets, and the figures are internally consistent (counts, not speeds).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.bench.baseline import keep_mask
from pipeline.bench.measure import rss_profile
from pipeline.cli import main
from pipeline.configs import TargetsConfig
from pipeline.geometry import target_mask


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path, Path]:
    pytest.importorskip("pipeline.synthetic.generate", reason="synthetic world generator not available")
    out = tmp_path_factory.mktemp("bench")
    js, md = out / "bench.json", out / "BENCHMARKS.md"
    code = main(["bench", "--small", "--scenes", "1", "--keyframes", "2", "--repeat", "1", "--no-full-build",
                 "--no-growth", "--dataloader-workers", "1", "--work", str(out / "work"), "--json", str(js), "--md", str(md)])
    return code, js, md


def test_bench_writes_json_and_markdown(bench_run: tuple[int, Path, Path]) -> None:
    code, js, md = bench_run
    assert code == 0
    r = json.loads(js.read_text())
    assert r["command"].startswith("pipeline bench")
    assert r["machine"]["logical_cores"] >= 1 and r["machine"]["cpu_model"]
    b = r["build"]
    kf = r["world"]["keyframes"]
    assert b["baseline"]["keyframes"] == b["pipeline_1w"]["keyframes"] == b["pipeline_2w"]["keyframes"] == kf == 2
    assert b["output_check"]["ok"] and b["output_check"]["equal"] == kf
    assert {s for s in b["pipeline_2w"]["stages"]} >= {"index", "targets", "shards"}
    assert b["bytes"]["keyframe_shards"]["samples"] == kf
    assert {"jpg", "lidar.npz", "meta.json"} <= set(b["bytes"]["keyframe_shards"]["member_bytes_per_sample"])
    assert b["bytes"]["shard_vs_source"] > 0
    assert r["loader"]["recipes"]["joint"]["samples"] == kf
    assert 0 < r["loader"]["recipes"]["align"]["samples"] <= 7 * kf
    assert r["loader"]["decode_bound"]["keyframes"] == kf
    assert r["loader"]["dataloader"]["joint"]["1"]["samples"] == kf
    assert r["loader"]["reduced_decode"]["loader_joint_image_reduce_2"]["samples"] == kf
    assert b["profile"]["stage"] in b["pipeline_1w"]["stages"] and b["profile"]["top"]
    text = md.read_text()
    for heading in ("## Machine", "## 1. Build cost", "## 2. Build I/O", "## 3. Parallel efficiency",
                    "## 4. Loader throughput", "## 5. Memory", "## 6. Index stage", "## Where the time goes"):
        assert heading in text
    assert r["command"] in text


def test_bench_rejects_bad_repeat(tmp_path: Path) -> None:
    assert main(["bench", "--small", "--repeat", "0", "--work", str(tmp_path), "--json", str(tmp_path / "x.json"),
                 "--md", str(tmp_path / "x.md")]) == 2
    assert not (tmp_path / "x.json").exists()


def test_baseline_filter_equals_pipeline_filter() -> None:
    """The devkit baseline's hand-written ROI / ego filter keeps exactly the pipeline's points,
    including points exactly on the ROI and ego-box boundaries."""
    cfg = TargetsConfig()
    rng = np.random.default_rng(0)
    pts = rng.uniform(-60, 60, size=(5000, 3)).astype(np.float32)
    edges = np.array([[51.2, 0, 0], [-51.2, 0, 0], [0, 0, 3.0], [0, 0, -5.0], [0.8, 2.5, 0], [-0.8, -1.5, 9],
                      [0.81, 0, 0], [0, 2.51, 0], [10, 10, 2.99]], dtype=np.float32)
    pts = np.concatenate([pts, edges])
    devkit = np.concatenate([pts.T, np.zeros((1, len(pts)), np.float32)])  # (4, N) like LidarPointCloud
    ours = keep_mask(devkit, cfg.roi, cfg.ego_box)
    assert np.array_equal(ours, target_mask(pts, cfg.roi, cfg.ego_box))
    assert ours[-3:].all() and not ours[-9:-3].any()


def test_rss_profile_reports_growth() -> None:
    flat = rss_profile([100 * 2**20] * 8)
    assert flat["growth_mib"] == 0 and flat["peak_mib"] == 100
    grow = rss_profile([100 * 2**20, 100 * 2**20, 150 * 2**20, 200 * 2**20])
    assert grow["growth_mib"] == 100 and grow["peak_mib"] == 200


def test_bench_renders_again_from_its_json(bench_run: tuple[int, Path, Path], tmp_path: Path) -> None:
    """`--render-from` rebuilds the same report from the saved JSON, plus the notes."""
    _, js, md = bench_run
    notes = tmp_path / "notes.md"
    notes.write_text("## Reading the figures\n\nA note.\n")
    again = tmp_path / "again.md"
    assert main(["bench", "--render-from", str(js), "--md", str(again), "--notes", str(notes)]) == 0
    text = again.read_text()
    assert text.startswith(md.read_text().rstrip("\n"))
    assert text.rstrip().endswith("A note.")


def test_memory_scale_doubles_the_scenes(tmp_path: Path) -> None:
    from pipeline.bench.memory_scale import memory_scale

    r = memory_scale(tmp_path, train_scenes=1, keyframes=3, workers=1)
    assert r["train_scenes"] == [1, 2] and r["small"]["keyframes"] == 3 and r["large"]["keyframes"] == 6
    assert r["keyframes_ratio"] == 2.0
    assert r["small"]["peak_mib"] > 0 and r["peak_rss_ratio"] == round(r["large"]["peak_mib"] / r["small"]["peak_mib"], 3)
