import json
from collections import Counter

from pipeline.errors import Quarantine
from pipeline.sources.omnidrive import read_omnidrive


def test_kinds_positions_and_not_a_token_file(tw):
    q = Quarantine("text", "quarantine")
    recs = list(read_omnidrive(tw["text"] / "omnidrive", q))
    assert len(recs) == tw["summary"]["omnidrive"]["records"]
    kinds = Counter(r.kind for r in recs)
    n = tw["summary"]["keyframes"]
    missing = tw["summary"]["omnidrive"]["missing_desc"]
    assert kinds["keywords"] == n and kinds["description"] == kinds["action"] == n - len(missing)
    assert kinds["vqa"] > 0 and kinds["conversation"] == 2 * n
    assert [r.reason for r in q.records] == ["file name is not a sample token"]
    assert q.records[0].file == "desc/train/README_not_a_token.json"
    by_token: dict = {}
    for r in recs:
        by_token.setdefault(r.sample_token, []).append(r.position)
    assert all(p == list(range(len(p))) for p in by_token.values())   # positions 0..n-1 per token
    assert not any(r.sample_token in missing and r.kind == "description" for r in recs)


def test_values_are_verbatim(tw):
    recs = list(read_omnidrive(tw["text"] / "omnidrive", Quarantine("text", "quarantine")))
    r = next(r for r in recs if r.kind == "action")
    raw = json.loads((tw["text"] / "omnidrive" / r.file).read_text())
    assert r.answer == raw["action"] and "\n- " in r.answer
    kw = next(r for r in recs if r.kind == "keywords")
    assert kw.answer == json.loads((tw["text"] / "omnidrive" / kw.file).read_text())
    vqa = next(r for r in recs if r.kind == "vqa")
    assert vqa.meta["split"] == "val" and "[PT, (" in vqa.question
