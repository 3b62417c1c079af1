"""The data card of a build: valid front matter, and every number recomputed from the files."""

from __future__ import annotations

import json
import tarfile
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from tests.cards.conftest import QUARANTINE, TEXT_REPORT, md_tables, read_card

RECIPES = ("joint", "align", "refine", "pretrain", "eval")


def _samples(set_dir: Path) -> list[dict[str, Any]]:
    """Independent read of a shard set: per sample its member sizes and small members."""
    index = json.loads((set_dir / "index.json").read_text())
    out: dict[str, dict[str, Any]] = {}
    for shard in index["shardlist"]:
        with tarfile.open(set_dir / shard["url"]) as tar:
            for info in tar.getmembers():
                key, member = info.name.split(".", 1)
                smp = out.setdefault(key, {"sizes": {}})
                smp["sizes"][member] = info.size
                if member in ("meta.json", "text.json", "lidar.npz"):
                    smp[member] = tar.extractfile(info).read()
    return list(out.values())


def _table(tables: list[list[dict[str, str]]], first_header: str, *more: str) -> list[dict[str, str]]:
    found = [t for t in tables if t and next(iter(t[0])) == first_header and all(h in t[0] for h in more)]
    assert len(found) == 1, f"expected one table with columns {first_header!r}, {more}: {len(found)}"
    return found[0]


def _quantity(tables, name: str) -> str:
    rows = {r["quantity"]: r["value"] for t in tables if t and "quantity" in t[0] for r in t}
    return rows[name]


@pytest.fixture(scope="module")
def card(fake_outputs, fake_build) -> dict[str, Any]:
    set_dir = fake_build["split_dir"] / "keyframes"
    fm, body = read_card(set_dir / fake_outputs["sets"]["keyframes"]["card"].split("/", 1)[1])
    return {"fm": fm, "body": body, "tables": md_tables(body), "set_dir": set_dir,
            "index": json.loads((set_dir / "index.json").read_text())}


def test_front_matter_has_the_hugging_face_fields(card) -> None:
    fm, index = card["fm"], card["index"]
    for key in ("license", "pretty_name", "task_categories", "size_categories", "configs", "source_datasets"):
        assert fm.get(key), key
    assert fm["configs"][0]["config_name"] == "keyframes"
    files = fm["configs"][0]["data_files"]
    assert files == [{"split": "mini_train", "path": "keyframes-*.tar"}]
    matched = sorted(p.name for p in card["set_dir"].glob(files[0]["path"]))
    assert matched == sorted(s["url"] for s in index["shardlist"])
    split = fm["dataset_info"]["splits"][0]
    assert split["num_examples"] == sum(s["nsamples"] for s in index["shardlist"])
    assert split["num_bytes"] == sum((card["set_dir"] / s["url"]).stat().st_size for s in index["shardlist"])
    assert split["num_shards"] == len(index["shardlist"])
    assert fm["size_categories"] == ["n<1K"]
    assert set(fm["source_datasets"]) == {f"extended|{s}" for s in
                                          ("nuscenes", "omnidrive", "nuinteract", "nuscenes_qa", "drivelm")}


def test_composition_numbers_equal_the_files(card, fake_build) -> None:
    split_dir, tables = fake_build["split_dir"], card["tables"]
    samples = _samples(card["set_dir"])
    metas = [json.loads(s["meta.json"]) for s in samples]
    texts = [json.loads(s["text.json"]) for s in samples]
    kf = pq.read_table(split_dir / "index" / "keyframes.parquet")
    scenes = pq.read_table(split_dir / "index" / "scenes.parquet")
    expect = {
        "keyframes in the split (index table)": kf.num_rows,
        "scenes in the split (index table)": scenes.num_rows,
        "scenes with CAN bus data": sum(scenes.column("can_available").to_pylist()),
        "samples in this set": len(samples),
        "scenes in this set": len({m["scene_name"] for m in metas}),
        "shards": len(card["index"]["shardlist"]),
        "shard bytes (total)": sum(s["size"] for s in card["index"]["shardlist"]),
        "keyframes with all futures valid": sum(m["all_futures_valid"] for m in metas),
        "masked-caption examples": sum(len(t["masked"]) for t in texts),
        "keyframes with masked captions": sum(bool(t["masked"]) for t in texts),
    }
    for name, value in expect.items():
        assert _quantity(tables, name) == str(value), name
    assert _quantity(tables, "camera image size (W x H, samples)") == f"32x18: {len(samples)}"
    assert 0 < expect["keyframes with all futures valid"] < len(samples)   # the fixture exercises both
    mean = np.mean([sum(s["sizes"].values()) for s in samples])
    assert float(_quantity(tables, "bytes per sample (mean)")) == pytest.approx(mean, abs=0.06)


def test_bytes_per_member_and_points_per_frame(card) -> None:
    samples = _samples(card["set_dir"])
    rows = {r["member"]: r for r in _table(card["tables"], "member")}
    members = {m for s in samples for m in s["sizes"]}
    assert set(rows) == members and "cam_front.jpg" in members
    for m in members:
        sizes = [s["sizes"][m] for s in samples if m in s["sizes"]]
        assert int(rows[m]["total bytes"]) == sum(sizes)
        assert (int(rows[m]["min"]), int(rows[m]["max"])) == (min(sizes), max(sizes))
    counts = []
    for s in samples:
        import io

        z = np.load(io.BytesIO(s["lidar.npz"]), allow_pickle=False)
        f0 = int(z["frame_of_slot"][0])
        counts.append(int(z["offsets"][f0 + 1] - z["offsets"][f0]))
    section = card["body"].split("### LiDAR points per frame", 1)[1].split("###", 1)[0]
    dist = _table(md_tables(section), "count")[0]
    assert int(dist["count"]) == len(counts)
    assert (float(dist["min"]), float(dist["max"])) == (min(counts), max(counts))
    assert float(dist["median"]) == pytest.approx(float(np.median(counts)), abs=1e-3)


def test_text_coverage_equals_the_text_report(card, fake_build) -> None:
    report = json.loads((fake_build["split_dir"] / "text" / "report.json").read_text())
    assert report == TEXT_REPORT
    rows = {r["source"]: r for r in _table(card["tables"], "source", "joined")}
    assert set(rows) == set(report["sources"])
    for source, numbers in report["sources"].items():
        for metric, value in numbers.items():
            if isinstance(value, dict):
                continue
            assert rows[source][metric] == str(value), (source, metric)
    reasons = {(r["source"], r["reason"]): int(r["count"])
               for r in _table(card["tables"], "source", "reason", "count")}
    assert reasons == {(s, f"quarantine_reasons: {k}"): n for s, v in report["sources"].items()
                       for k, n in v.get("quarantine_reasons", {}).items()}
    samples = _samples(card["set_dir"])
    carried = Counter(r["source"] for s in samples for r in json.loads(s["text.json"])["records"])
    got = {r["source"]: int(r["records"]) for t in card["tables"] if t and list(t[0]) == ["source", "records"]
           for r in t}
    assert got == dict(carried)


def test_accounting_equals_manifests_and_quarantine_logs(card, fake_build) -> None:
    split_dir = fake_build["split_dir"]
    table = _table(card["tables"], "stage", "in")
    rows = {(r["stage"], r["source"]): r for r in table}
    manifests = {p.parent.name: json.loads(p.read_text()) for p in split_dir.glob("*/_manifest.json")}
    assert {s for s, src in rows if src == "all"} == set(manifests)
    for stage, m in manifests.items():
        assert rows[stage, "all"]["in"] == str(m["totals"]["in"])
        assert rows[stage, "all"]["out"] == str(m["totals"]["out"])
        assert rows[stage, "all"]["quarantined"] == str(m["quarantined"])
    for path in (split_dir / "text" / "_parts").glob("*.json"):       # per source
        part = json.loads(path.read_text())
        row = rows["text", part["partition"]]
        assert [row["in"], row["out"], row["quarantined"]] == [str(part["counts"][k]) for k in ("in", "out", "quarantined")]
    assert {src for s, src in rows if s == "text"} == {"all", *TEXT_REPORT["sources"]}
    reasons = _table(card["tables"], "stage", "source", "reason")
    logged = Counter()
    for path in split_dir.glob("*/_quarantine/*.jsonl"):
        for line in path.read_text().splitlines():
            rec = json.loads(line)
            logged[(path.parent.parent.name, rec["source"] or "nuscenes", rec["reason"])] += 1
    assert {(r["stage"], r["source"], r["reason"]): int(r["count"]) for r in reasons} == dict(logged)
    assert sum(logged.values()) == sum(len(v) for v in QUARANTINE.values())
    assert int(rows["text", "omnidrive"]["quarantine records"]) == logged[("text", "omnidrive", "invalid JSON")]


def test_every_stage_config_value_and_the_paper_roi_choice_are_stated(card, fake_build) -> None:
    config, body = fake_build["config"], card["body"]
    for stage in config.STAGE_FIELDS:
        assert f"**{stage}** (ran, config hash `{config.stage(stage).config_hash()}`)" in body
        for option, value in config.stage(stage).to_dict().items():
            assert f"| {option} | {json.dumps(value)} |" in body, (stage, option)
    options = [t for t in card["tables"] if t and "same" in t[0]]
    assert len(options) == 1
    roi = {r["option"]: r for r in options[0]}["targets.roi"]
    assert {r["option"]: r["same"] for r in options[0]}["poses.can_bus_rule"] == "yes"
    assert roi["same"] == "**no**" and json.loads(roi["this build"]) == [-51.2, -51.2, -3.0, 51.2, 51.2, 5.0]


def test_licenses_of_all_five_sources_and_non_commercial_terms(card) -> None:
    rows = {r["source"]: r for r in _table(card["tables"], "source", "license")}
    assert set(rows) == {"nuScenes", "OmniDrive-nuScenes", "NuInteract", "NuScenes-QA", "DriveLM-nuScenes"}
    assert "CC BY-NC-SA 4.0" in rows["nuScenes"]["license"] and "Terms of Use" in rows["nuScenes"]["license"]
    assert "non-commercial" in rows["OmniDrive-nuScenes"]["license"]
    assert "MIT" in rows["NuScenes-QA"]["license"]
    assert "CC BY-NC-SA 4.0" in rows["DriveLM-nuScenes"]["license"]
    assert rows["NuInteract"]["license"] not in ("", "-")
    assert rows["nuScenes"]["version"] == "v1.0-mini"
    assert "non-commercial" in card["body"] and "inherit" in card["body"]
    for key in ("caesar2020nuscenes", "wang2025omnidrive", "zhao2025nuinteract", "qian2024nuscenesqa",
                "sima2024drivelm"):
        assert key in card["body"]


def test_limitations_loading_snippets_and_plots(card) -> None:
    body = card["body"]
    assert "not visible in any camera" in body
    for recipe in RECIPES:
        split = "val" if recipe == "eval" else "mini_train"
        assert f'ShardDataset("OUT/{split}", recipe="{recipe}")' in body
    for png in ("points_per_frame.png", "member_bytes.png", "token_lengths.png"):
        assert f"]({png})" in body and (card["set_dir"] / png).stat().st_size > 0
    assert _quantity(card["tables"], "exceed.4096") == "1"
    assert _quantity(card["tables"], "image_tokens") == "2025"
    tokens = _table(md_tables(body.split("### Token lengths", 1)[1].split("##", 1)[0]), "count")[0]
    assert (tokens["count"], tokens["median"], tokens["max"]) == ("5", "2350", "4200")


def test_sweeps_card_exists_and_counts_its_own_set(fake_outputs, fake_build) -> None:
    set_dir = fake_build["split_dir"] / "sweeps"
    fm, body = read_card(set_dir / "README.md")
    index = json.loads((set_dir / "index.json").read_text())
    assert fm["dataset_info"]["splits"][0]["num_examples"] == index["nsamples"] == 5
    assert fm["configs"][0]["data_files"][0]["path"] == "sweeps-*.tar"
    assert "The sweeps set carries no text." in body
    assert "token_lengths.png" not in body


def test_a_partial_build_gets_a_card_for_what_exists(fake_build, tmp_path) -> None:
    """Only a keyframes set (no manifests, tables, text report): a card, no crash, no sweeps card."""
    import shutil

    from pipeline.build import make_context
    from pipeline.cards import write_build_outputs

    ctx = make_context(fake_build["config"], split="mini_val", nuscenes=tmp_path / "nus", version="v1.0-mini",
                       text=None, out=tmp_path / "out")
    shutil.copytree(fake_build["split_dir"] / "keyframes", Path(ctx.out) / "keyframes",
                    ignore=shutil.ignore_patterns("README.md", "*.png", "croissant.json"))
    result = write_build_outputs(ctx, fake_build["config"], [])
    assert set(result["sets"]) == {"keyframes"}
    assert not (Path(ctx.out) / "sweeps").exists()
    fm, body = read_card(Path(ctx.out) / "keyframes" / "README.md")
    assert fm["source_datasets"] == ["extended|nuscenes"]
    assert "No stage manifests found." in body and "No text report in this build" in body
    assert "No tokenizer was given" in body
    assert json.loads((Path(ctx.out) / "build.json").read_text())["stages"] == {}


def test_an_unreadable_shard_is_named(fake_build, tmp_path) -> None:
    import shutil

    from pipeline.cards.stats import measure
    from pipeline.errors import PipelineError

    split_dir = tmp_path / "mini_train"
    shutil.copytree(fake_build["split_dir"] / "sweeps", split_dir / "sweeps")
    (split_dir / "sweeps" / "sweeps-000001.tar").write_bytes(b"this is not a tar archive" * 40)
    with pytest.raises(PipelineError, match="sweeps-000001.tar"):
        measure(split_dir, "sweeps", {})
