from pipeline.errors import Quarantine
from pipeline.sources.nuscenes_qa import read_nuscenes_qa


def test_duplicates_kept_with_positions(tw):
    q = Quarantine("text", "strict")
    recs = list(read_nuscenes_qa(tw["text"] / "nuscenes_qa", q))
    assert len(recs) == tw["summary"]["nuscenes_qa"]["records"]
    keys = [(r.sample_token, r.position) for r in recs]
    assert len(set(keys)) == len(keys)
    dups = [r for r in recs if r.meta["duplicate"]]
    assert len(dups) == 1
    twin = [r for r in recs if r.sample_token == dups[0].sample_token and r.question == dups[0].question]
    assert len(twin) == 2 and twin[0].position != twin[1].position
    assert all(r.meta["template_type"] in {"exist", "count", "object", "status", "comparison"} for r in recs)
    assert all(r.meta["num_hop"] in (0, 1) for r in recs)


def test_real_quoted_records(real_root, tmp_path):
    import json

    raw = json.loads((real_root / "nuscenes_qa" / "quoted_records.json").read_text())
    questions = [e["record"] for e in raw["records"]]
    (tmp_path / "NuScenes_val_questions.json").write_text(json.dumps({"info": {}, "questions": questions}))
    recs = list(read_nuscenes_qa(tmp_path, Quarantine("text", "strict")))
    assert [(r.sample_token, r.answer, r.meta["template_type"]) for r in recs] == [
        (q["sample_token"], q["answer"], q["template_type"]) for q in questions]
    assert "split" not in recs[2].meta
