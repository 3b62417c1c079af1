"""Conversation assembly: one test per HERMES.md rule, plus determinism per seed."""

from __future__ import annotations

from collections import Counter

import pytest

from pipeline import conversation as C
from pipeline.sources.records import TextRecord

T = "0123456789abcdef0123456789abcdef"


def rec(source, kind, pos, q, a, view="", **meta):
    return TextRecord(T, source, kind, pos, q, a, view, meta, "f.json")


def drivelm(category, n, comment_at=()):
    return [rec("drivelm", "graph_qa", i, (C.DRIVELM_ALWAYS_KEEP + f" obj{i}?") if i in comment_at else
                f"{category} q{i}?", f"{category} a{i}", category=category, index=i) for i in range(n)]


@pytest.fixture()
def records():
    out = [rec("omnidrive", "description", 0, "", "A wide road."), rec("omnidrive", "action", 1, "", "- Go on."),
           rec("omnidrive", "keywords", 2, "", "Go straight."),
           rec("omnidrive", "conversation", 3, "Any cars?", "Two."), rec("omnidrive", "vqa", 4, "Safe [PT, (+1, +0)]?", "Yes."),
           rec("nuscenes_qa", "qa", 0, "How many cars are there?", "2"),
           rec("nuinteract", "caption", 0, "", "[CAM_FRONT] x", view="CAM_FRONT")]
    for cat, n in (("perception", 6), ("prediction", 5), ("planning", 1), ("behavior", 2)):
        out += drivelm(cat, n)
    return out


def pairs(conv):
    assert [t["from"] for t in conv] == ["human", "gpt"] * (len(conv) // 2)
    vals = [t["value"] for t in conv]
    vals[0] = vals[0].removeprefix(C.IMAGE_PREFIX)
    return list(zip(vals[0::2], vals[1::2]))


def test_keywords_turn(records):
    assert (C.KEYWORDS_QUESTION, "Go straight.") in pairs(C.assemble_conversation(records, seed=0))


def test_description_uses_a_template(records):
    (q,) = [q for q, a in pairs(C.assemble_conversation(records, seed=0)) if a == "A wide road."]
    assert q in C.DESCRIPTION_TEMPLATES


def test_conv_and_vqa_verbatim(records):
    p = pairs(C.assemble_conversation(records, seed=0))
    assert ("Any cars?", "Two.") in p and ("Safe [PT, (+1, +0)]?", "Yes.") in p


def test_nuscenes_qa_suffix_without_space(records):
    p = pairs(C.assemble_conversation(records, seed=0))
    assert ("How many cars are there?Use one or two words to answer the question.", "2") in p


def test_drivelm_halves_per_category_order_kept(records):
    for seed in range(5):
        p = pairs(C.assemble_conversation(records, seed=seed))
        qs = [q for q, _ in p]
        counts = Counter(q.split()[0] for q in qs if q.split()[0] in ("perception", "prediction", "planning"))
        assert counts == {"perception": 3, "prediction": 2, "planning": 1}      # max(1, len // 2)
    sel = C.drivelm_subselect(drivelm("perception", 8), __import__("random").Random(3))
    assert [r.position for r in sel] == sorted(r.position for r in sel) and len(sel) == 4


def test_drivelm_comment_questions_always_kept():
    import random

    items = drivelm("planning", 4, comment_at=(0, 2, 3))
    for seed in range(10):
        sel = C.drivelm_subselect(items, random.Random(seed))
        assert {0, 2, 3} <= {r.position for r in sel}
    one = C.drivelm_subselect(drivelm("perception", 4, comment_at=(3,)), random.Random(0))
    assert len(one) == 2 and 3 in {r.position for r in one}        # max(1, 4 // 2) = 2, the comment one among them


def test_drivelm_all_behavior(records):
    p = pairs(C.assemble_conversation(records, seed=1))
    assert sum(q.startswith("behavior") for q, _ in p) == 2


def test_shuffle_is_deterministic_per_seed(records):
    a = C.assemble_conversation(records, seed=7)
    assert a == C.assemble_conversation(list(reversed(records)), seed=7)   # input order does not matter
    others = {tuple(t["value"] for t in C.assemble_conversation(records, seed=s)) for s in range(8)}
    assert len(others) > 1


def test_two_final_turns(records):
    p = pairs(C.assemble_conversation(records, seed=3))
    assert p[-1] == (C.FUTURE_QUESTION, C.FUTURE_ANSWER)
    assert p[-2][1] == "- Go on." and p[-2][0] in C.ACTION_TEMPLATES
    assert all(a != "- Go on." for _, a in p[:-2])


def test_image_prefix_only_on_first_human_turn(records):
    conv = C.assemble_conversation(records, seed=0)
    assert conv[0]["value"].startswith("<image>\n")
    assert sum("<image>" in t["value"] for t in conv) == 1


def test_sources_option_and_no_captions_in_stage3(records):
    p = pairs(C.assemble_conversation(records, seed=0, sources=("omnidrive",)))
    assert not any(a == "2" or q.startswith("perception") for q, a in p)
    assert not any("[CAM_FRONT]" in a for _, a in pairs(C.assemble_conversation(records, seed=0)))


def test_no_omnidrive_action_means_no_action_turn():
    conv = C.assemble_conversation([rec("nuscenes_qa", "qa", 0, "Q?", "yes")], seed=0)
    assert pairs(conv) == [("Q?" + C.NUSCENES_QA_SUFFIX, "yes"), (C.FUTURE_QUESTION, C.FUTURE_ANSWER)]


def test_refine_conversation(records):
    caps = [rec("nuinteract", "caption", 1, "", "front. ", view="FRONT"), rec("nuinteract", "caption", 2, "", "back.", view="BACK")]
    p = pairs(C.refine_conversation(records + caps, seed=0))
    assert sorted(a for _, a in p) == ["A wide road.", "front. back."]
    assert all(q in C.DESCRIPTION_TEMPLATES for q, _ in p)
    assert [a for _, a in pairs(C.refine_conversation(records + caps, seed=0, with_captions=False))] == ["A wide road."]


def test_caption_example():
    masked = {"masked_cam": 2, "question": C.DESCRIPTION_TEMPLATES[1], "answer": "cap", "views": []}
    conv = C.caption_example(masked, None)
    assert conv == [{"from": "human", "value": "<image>\n" + C.DESCRIPTION_TEMPLATES[1]}, {"from": "gpt", "value": "cap"}]
    assert C.caption_example(masked, 5) == C.caption_example(masked, 5)
    assert C.caption_example(masked, 5)[0]["value"].removeprefix("<image>\n") in C.DESCRIPTION_TEMPLATES
