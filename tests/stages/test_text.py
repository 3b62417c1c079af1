"""Stage `text`: join, accounting (read = joined + quarantined + orphaned), report, load_text, re-run key."""

from __future__ import annotations

import json
import shutil

import pytest

from pipeline.schema import json_errors
from pipeline.stages.text import TextStage, load_text
from tests.sources.textworld import make_text_world, quarantine_lines, run_stage_inline


@pytest.fixture(scope="module")
def joined(tmp_path_factory):
    tw = make_text_world(tmp_path_factory.mktemp("tw"))
    report, manifests = run_stage_inline(tw["ctx"], "text")
    return tw, report, manifests


def test_report_adds_up_and_is_written(joined):
    tw, report, _ = joined
    assert json_errors(report, "text_report") == []
    assert json.loads((tw["ctx"].stage_dir("text") / "report.json").read_text()) == report
    for name, s in report["sources"].items():
        assert s["read"] == s["joined"] + s["quarantined"] + s["orphaned"], name
        assert s["read"] == tw["summary"][name]["records"] + tw["summary"][name]["quarantined"], name
    assert report["keyframes"] == len(tw["split_tokens"])
    assert report["keyframes_with_text"] + report["keyframes_without_text"] == report["keyframes"]
    assert report["sources"]["omnidrive"]["quarantine_reasons"] == {"file name is not a sample token": 1}
    assert report["sources"]["nuscenes_qa"]["orphaned_unknown"] == 1


def test_join_keeps_only_split_keyframes(joined):
    tw, report, _ = joined
    ctx = tw["ctx"]
    split = set(tw["split_tokens"])
    seen, total = set(), 0
    for pid in ("p000", "p001"):
        text = load_text(ctx, pid)
        assert set(text) <= split
        seen |= set(text)
        total += sum(len(v) for v in text.values())
        for recs in text.values():
            assert [r.source for r in recs] == sorted((r.source for r in recs),
                                                      key=["omnidrive", "nuinteract", "nuscenes_qa", "drivelm"].index)
    assert total == sum(s["joined"] for s in report["sources"].values())
    assert seen == split
    drivelm = report["sources"]["drivelm"]
    assert drivelm["keyframes_covered"] == tw["summary"]["drivelm"]["keyframes"]


def test_orphans_are_the_records_of_the_scene_outside_the_split(joined):
    tw, report, _ = joined
    other = set(tw["other_tokens"])
    n_other_qa = sum(1 for line in json.loads((tw["text"] / "nuscenes_qa/NuScenes_train_questions.json").read_text())
                     ["questions"] if line["sample_token"] in other)
    assert report["sources"]["nuscenes_qa"]["orphaned"] == n_other_qa + 1      # + the token not in the dataset
    listed = [json.loads(line) for line in
              (tw["ctx"].stage_dir("text") / "nuscenes_qa" / "_orphans.jsonl").read_text().splitlines()]
    assert len(listed) == n_other_qa + 1
    assert sum(1 for o in listed if not o["in_dataroot"]) == 1
    assert {o["sample_token"] for o in listed if o["in_dataroot"]} <= other
    assert all(o["file"] and o["kind"] == "qa" for o in listed)


def test_quarantine_file_names_file_and_reason(joined):
    tw, _, manifests = joined
    lines = quarantine_lines(tw["ctx"])
    assert [(q["source"], q["file"], q["reason"]) for q in lines] == [
        ("omnidrive", "desc/train/README_not_a_token.json", "file name is not a sample token")]
    assert any(k.startswith("_quarantine/") for k in manifests["omnidrive"]["outputs"])


def test_absent_source_is_reported(tmp_path):
    tw = make_text_world(tmp_path, scenes=2, keyframes=2)
    shutil.rmtree(tw["text"] / "drivelm")
    report, _ = run_stage_inline(tw["ctx"], "text")
    assert report["sources"]["drivelm"] == {"status": "absent"}
    assert report["sources"]["omnidrive"]["status"] == "ok"


def test_changed_source_changes_the_input_fingerprint(tmp_path):
    tw = make_text_world(tmp_path, scenes=2, keyframes=2)
    config = TextStage.config_cls()
    before = TextStage().input_fingerprint(tw["ctx"], config)
    assert TextStage().input_fingerprint(tw["ctx"], config) == before
    f = next((tw["text"] / "omnidrive" / "keywords").rglob("*.json"))
    f.write_text(json.dumps("Turn left."))
    assert TextStage().input_fingerprint(tw["ctx"], config) != before


def test_strict_stops_on_the_first_bad_record(tmp_path):
    tw = make_text_world(tmp_path, scenes=2, keyframes=2, on_error="strict")
    with pytest.raises(RuntimeError, match="file name is not a sample token.*README_not_a_token"):
        run_stage_inline(tw["ctx"], "text")


def test_built_world_report_adds_up(built):
    """On the shared synthetic world's full build (skips until the generator lands)."""
    report = built.ctx and json.loads((built.ctx.stage_dir("text") / "report.json").read_text())
    for name, s in report["sources"].items():
        if s["status"] == "ok":
            assert s["read"] == s["joined"] + s["quarantined"] + s["orphaned"], name
    assert report["keyframes_with_text"] + report["keyframes_without_text"] == report["keyframes"]
