"""The cards of a real build of the synthetic world (the session `built` fixture)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from tests.cards.conftest import md_tables, read_card

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def split_dir(built) -> Path:
    out = Path(built.ctx.out)
    if not (out / "keyframes" / "index.json").exists():
        pytest.skip("the shards stage has not produced a keyframes set in this installation yet")
    if not (out / "keyframes" / "README.md").exists():
        from pipeline.cards import write_build_outputs

        from pipeline.configs import BuildConfig

        write_build_outputs(built.ctx, BuildConfig(), built.summaries)
    return out


def test_build_card_numbers_equal_index_and_manifests(split_dir) -> None:
    for set_name in ("keyframes", "sweeps"):
        set_dir = split_dir / set_name
        if not (set_dir / "index.json").exists():
            continue
        index = json.loads((set_dir / "index.json").read_text())
        fm, body = read_card(set_dir / "README.md")
        info = fm["dataset_info"]["splits"][0]
        assert info["num_examples"] == index["nsamples"] == sum(s["nsamples"] for s in index["shardlist"])
        assert info["num_bytes"] == sum((set_dir / s["url"]).stat().st_size for s in index["shardlist"])
        tables = md_tables(body)
        acc = {r["stage"]: r for t in tables if t and list(t[0])[:3] == ["stage", "source", "in"] for r in t
               if r["source"] == "all"}
        for path in split_dir.glob("*/_manifest.json"):
            m = json.loads(path.read_text())
            assert acc[m["stage"]]["quarantined"] == str(m["quarantined"])
            assert acc[m["stage"]]["in"] == str(m["totals"].get("in", "-"))
        for name in ("CC BY-NC-SA 4.0", "NVIDIA non-commercial", "MIT", "NuInteract", "DriveLM"):
            assert name in body


def test_build_croissant_lists_every_shard_sha256(split_dir) -> None:
    for set_name in ("keyframes", "sweeps"):
        set_dir = split_dir / set_name
        if not (set_dir / "index.json").exists():
            continue
        doc = json.loads((set_dir / "croissant.json").read_text())
        files = {n["contentUrl"]: n["sha256"] for n in doc["distribution"] if n["@type"] == "cr:FileObject"}
        tars = sorted(set_dir.glob("*.tar"))
        assert sorted(files) == [p.name for p in tars]
        for p in tars:
            assert files[p.name] == hashlib.sha256(p.read_bytes()).hexdigest()


def test_build_json_is_valid_and_holds_every_manifest(split_dir) -> None:
    from pipeline.schema import validate_json

    doc = json.loads((split_dir / "build.json").read_text())
    validate_json(doc, "build_info")
    stages = {p.parent.name for p in split_dir.glob("*/_manifest.json")}
    assert set(doc["stages"]) == stages


def test_text_coverage_in_card_equals_text_report(split_dir) -> None:
    report_path = split_dir / "text" / "report.json"
    if not report_path.exists():
        pytest.skip("no text report in this build")
    from pipeline.cards.stats import text_sources

    per_source = text_sources(json.loads(report_path.read_text()))
    _, body = read_card(split_dir / "keyframes" / "README.md")
    rows = {r["source"]: r for t in md_tables(body) if t and "joined" in t[0] and "read" in t[0] for r in t}
    for source, numbers in per_source.items():
        for metric, value in numbers.items():
            cell = rows[source][metric]
            assert cell == (str(value) if not isinstance(value, float) else f"{value:g}"), (source, metric)


def test_real_build_outputs_validate_against_the_packaged_schemas(split_dir) -> None:
    """pipeline.schema against the other stages' real outputs and their own schemas."""
    import pyarrow.parquet as pq

    from pipeline import schema

    for name in ("keyframes", "sweeps", "scenes", "samples_all"):
        path = split_dir / "index" / f"{name}.parquet"
        if path.exists():
            table = pq.read_table(path)
            schema.validate_table(table, f"index_{name}")
            broken = table.drop_columns([table.column_names[0]])
            assert f"missing column {table.column_names[0]!r}" in schema.table_errors(broken, f"index_{name}")
    for set_name in ("keyframes", "sweeps"):
        if (split_dir / set_name / "index.json").exists():
            index = json.loads((split_dir / set_name / "index.json").read_text())
            schema.validate_json(index, "shard_index")
            schema.check_compatible(index["schema_version"], "shard_index")
    if (split_dir / "text" / "report.json").exists():
        schema.validate_json(json.loads((split_dir / "text" / "report.json").read_text()), "text_report")

