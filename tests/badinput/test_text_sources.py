"""Bad input in the language sources (issue #9, text part): each case lands in the quarantine file with
its reason, the accounting still adds up, and under strict the first one stops the build naming
file, record and field."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import pytest

from pipeline.errors import DataError, Quarantine
from pipeline.sources.nuscenes_qa import read_nuscenes_qa
from tests.sources.textworld import make_text_world, quarantine_lines, run_stage_inline

BASE_QUARANTINE = {"omnidrive": 1}          # the synthetic world's own stray file in OmniDrive


def run_with(tmp_path: Path, mutate: Callable[[Path, dict], None], on_error: str = "quarantine"):
    tw = make_text_world(tmp_path, scenes=2, keyframes=2, on_error=on_error)
    mutate(tw["text"], tw)
    report, _ = run_stage_inline(tw["ctx"], "text")
    new = [q for q in quarantine_lines(tw["ctx"]) if q["file"] != "desc/train/README_not_a_token.json"]
    for name, s in report["sources"].items():
        assert s["read"] == s["joined"] + s["quarantined"] + s["orphaned"], name
    return tw, report, new


def _one(new: list[dict], source: str, reason: str, report: dict) -> dict:
    assert [(q["source"], q["reason"]) for q in new] == [(source, reason)]
    assert report["sources"][source]["quarantined"] == BASE_QUARANTINE.get(source, 0) + 1
    assert report["sources"][source]["quarantine_reasons"][reason] == 1
    return new[0]


def _first(text: Path, pattern: str) -> Path:
    return sorted(text.glob(pattern))[0]


def test_invalid_json(tmp_path):
    def mutate(text, tw):
        _first(text, "omnidrive/conv/train/*.json").write_text('[{"question": "a", ')
    _, report, new = run_with(tmp_path, mutate)
    q = _one(new, "omnidrive", "invalid JSON", report)
    assert q["file"].startswith("conv/train/") and "line 1" in q["detail"]


def test_wrong_top_level_type(tmp_path):
    def mutate(text, tw):
        (text / "nuscenes_qa" / "NuScenes_train_questions.json").write_text(json.dumps([{"question": "x"}]))
    _, report, new = run_with(tmp_path, mutate)
    _one(new, "nuscenes_qa", "wrong top-level type", report)
    assert report["sources"]["nuscenes_qa"]["read"] == 1 and report["sources"]["nuscenes_qa"]["joined"] == 0


def test_field_of_wrong_type(tmp_path):
    def mutate(text, tw):
        path = text / "nuscenes_qa" / "NuScenes_train_questions.json"
        data = json.loads(path.read_text())
        data["questions"][0]["answer"] = 2
        path.write_text(json.dumps(data))
    tw, report, new = run_with(tmp_path, mutate)
    q = _one(new, "nuscenes_qa", "wrong type", report)
    assert q["field"] == "answer" and q["record"].endswith("[0]")
    assert report["sources"]["nuscenes_qa"]["read"] == tw["summary"]["nuscenes_qa"]["records"]


@pytest.mark.parametrize("blank", ["", "  \n\t "])
def test_empty_or_whitespace_text(tmp_path, blank):
    def mutate(text, tw):
        path = _first(text, "omnidrive/desc/train/[0-9a-f]*.json")
        path.write_text(json.dumps({"description": blank, "action": "- Go."}))
    _, report, new = run_with(tmp_path, mutate)
    assert _one(new, "omnidrive", "empty text", report)["field"] == "description"


def test_non_utf8_bytes(tmp_path):
    def mutate(text, tw):
        path = _first(text, "nuinteract/all_caption_public/[0-9a-f]*.json")
        path.write_bytes(path.read_bytes().replace(b"[CAM_FRONT]", b"[CAM_FRONT\xff]", 1))
    _, report, new = run_with(tmp_path, mutate)
    assert _one(new, "nuinteract", "not UTF-8", report)["file"].startswith("all_caption_public/")


def test_ten_megabyte_string(tmp_path):
    def mutate(text, tw):
        path = _first(text, "omnidrive/keywords/train/*.json")
        path.write_text(json.dumps("x" * 10_000_000))
    _, report, new = run_with(tmp_path, mutate)
    assert "10000000 > 100000" in _one(new, "omnidrive", "text too long", report)["detail"]


def test_file_name_not_a_token(tmp_path):
    def mutate(text, tw):
        (text / "omnidrive/keywords/train/Scene-0001_frame3.json").write_text(json.dumps("Go."))
    _, report, new = run_with(tmp_path, mutate)
    assert [(q["reason"], q["file"]) for q in new] == [("file name is not a sample token",
                                                        "keywords/train/Scene-0001_frame3.json")]
    assert report["sources"]["omnidrive"]["quarantined"] == 2


def test_tokens_from_another_split_are_orphaned_and_counted(tmp_path):
    tw, report, new = run_with(tmp_path, lambda text, tw: None)
    assert new == []
    n_other = sum(1 for q in json.loads((tw["text"] / "nuscenes_qa/NuScenes_train_questions.json").read_text())
                  ["questions"] if q["sample_token"] in set(tw["other_tokens"]))
    s = report["sources"]["nuscenes_qa"]
    assert s["orphaned"] == n_other + 1 and s["orphaned_unknown"] == 1 and s["quarantined"] == 0
    omni = report["sources"]["omnidrive"]
    assert omni["orphaned"] > 0 and omni["joined"] > 0


def test_duplicate_records(tmp_path):
    def mutate(text, tw):
        src = _first(text, "omnidrive/desc/train/[0-9a-f]*.json")
        (text / "omnidrive/desc/val").mkdir(parents=True)
        (text / "omnidrive/desc/val" / src.name).write_text(src.read_text())
    _, report, new = run_with(tmp_path, mutate)
    assert _one(new, "omnidrive", "duplicate record", report)["file"].startswith("desc/val/")


def test_drivelm_duplicate_keyframe(tmp_path):
    def mutate(text, tw):
        path = text / "drivelm" / "v1_1_train_nus.json"
        data = json.loads(path.read_text())
        first = next(iter(data.values()))
        data["f" * 32] = {"scene_description": "again", "key_frames": dict(list(first["key_frames"].items())[:1])}
        path.write_text(json.dumps(data))
    _, report, new = run_with(tmp_path, mutate)
    _one(new, "drivelm", "duplicate record", report)


def test_nuinteract_shards_mixing_both_caption_spellings(tmp_path):
    def mutate(text, tw):
        path = _first(text, "nuinteract/all_caption_public/[0-9a-f]*.json")
        frames = json.loads(path.read_text())
        field = "gemini_caption" if "gemini_caption" in frames[0] else "gpt_caption"
        other = "gpt_caption" if field == "gemini_caption" else "gemini_caption"
        frames[0][other] = dict(frames[0][field])           # one record carrying both spellings
        frames[1][other] = frames[1].pop(field)              # a shard mixing spellings across records: fine
        path.write_text(json.dumps(frames))
    tw, report, new = run_with(tmp_path, mutate)
    q = _one(new, "nuinteract", "both caption fields", report)
    assert q["field"] == "gemini_caption|gpt_caption"


def test_strict_raises_naming_file_record_and_field(tmp_path):
    qa = {"info": {}, "questions": [{"sample_token": "a" * 32, "question": "Q?", "answer": "yes"},
                                    {"sample_token": "b" * 32, "question": ["not", "text"], "answer": "no"}]}
    (tmp_path / "NuScenes_val_questions.json").write_text(json.dumps(qa))
    with pytest.raises(DataError) as exc:
        list(read_nuscenes_qa(tmp_path, Quarantine("text", "strict")))
    err = exc.value
    assert (err.reason, err.file, err.record, err.field) == ("wrong type", "NuScenes_val_questions.json",
                                                             "b" * 32 + "[1]", "question")
    assert "NuScenes_val_questions.json" in str(err) and "field question" in str(err)


def test_strict_build_stops_on_the_first(tmp_path):
    def mutate(text, tw):
        _first(text, "omnidrive/conv/train/*.json").write_text("{")
    with pytest.raises(RuntimeError, match=r"source omnidrive, file .*\.json"):
        run_with(tmp_path, mutate, on_error="strict")
