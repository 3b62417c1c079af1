"""build.json: schema-valid, git commit, config and hashes, input fingerprints, manifests, timings."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

import pipeline
from pipeline.cards.buildinfo import git_info, package_source_dir, tree_fingerprint
from pipeline.schema import json_errors


@pytest.fixture(scope="module")
def build_json(fake_outputs, fake_build) -> dict:
    path = Path(fake_outputs["build_json"])
    assert path == fake_build["split_dir"] / "build.json"
    return json.loads(path.read_text())


def test_build_json_matches_its_schema(build_json) -> None:
    assert json_errors(build_json, "build_info") == []
    assert build_json["package"]["version"] == pipeline.__version__


def test_config_hashes_and_manifests(build_json, fake_build) -> None:
    config, split_dir = fake_build["config"], fake_build["split_dir"]
    assert build_json["config"] == json.loads(json.dumps(config.to_dict()))
    assert build_json["config_hash"] == config.config_hash()
    assert build_json["stage_config_hashes"]["targets"] == config.targets.config_hash()
    on_disk = {p.parent.name: json.loads(p.read_text()) for p in split_dir.glob("*/_manifest.json")}
    assert build_json["stages"] == on_disk
    assert build_json["stage_order"] == ["index", "targets", "poses", "text", "augment", "shards"]
    assert build_json["outputs"]["keyframes"]["card"] == "keyframes/README.md"


def test_timings_come_from_the_summaries(build_json, fake_build) -> None:
    summaries = fake_build["summaries"]
    assert build_json["timings"]["total_wall_s"] == pytest.approx(sum(s.wall_s for s in summaries))
    assert build_json["timings"]["total_cpu_s"] == pytest.approx(sum(s.cpu_s for s in summaries))
    assert build_json["timings"]["stages"]["shards"]["quarantined"] == 1


def test_input_fingerprints_cover_tables_and_text(build_json, fake_build) -> None:
    nus = build_json["inputs"]["nuscenes"]
    assert nus["files"] == 1 and nus["fingerprint"]
    assert set(build_json["inputs"]["text"]) == {"omnidrive", "nuinteract", "nuscenes_qa", "drivelm"}


def test_tree_fingerprint_changes_with_the_files(tmp_path) -> None:
    assert tree_fingerprint(tmp_path / "absent")["fingerprint"] is None
    (tmp_path / "a.json").write_text("[]")
    first = tree_fingerprint(tmp_path)
    assert tree_fingerprint(tmp_path) == first
    (tmp_path / "b.json").write_text("[1]")
    second = tree_fingerprint(tmp_path)
    assert second["fingerprint"] != first["fingerprint"] and second["files"] == 2 and second["bytes"] == 5


def test_git_commit_of_the_package_checkout() -> None:
    src = package_source_dir()
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=src, capture_output=True, text=True)
    expected = res.stdout.strip() if res.returncode == 0 else None
    assert git_info()["commit"] == expected
    if expected:
        assert len(expected) == 40


def test_no_git_checkout_gives_null(tmp_path) -> None:
    info = git_info(tmp_path)
    assert info == {"commit": None, "dirty": None, "source_dir": str(tmp_path)}
