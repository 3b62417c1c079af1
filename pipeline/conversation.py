"""Conversation assembly from a keyframe's text records, as HERMES.md "Text" describes it.

- `assemble_conversation` (stage 3): OmniDrive keywords / desc / conv / vqa, NuScenes-QA with its
  answer-format suffix, DriveLM graph QA sub-selected per category; the pairs are shuffled with the
  given seed, then the action turn and the imagine-the-future turn are appended; the first human turn
  is prefixed with "<image>\\n".
- `refine_conversation` (stage 2-2): OmniDrive description (+ the NuInteract surround caption).
- `caption_example` (stage 2-1): one masked-caption example of the augment stage.
Deterministic for a given seed (one `random.Random(seed)`, consumed in a fixed order). The exact
template lists of the HERMES code are not public; these lists are the documented stand-ins.
"""

from __future__ import annotations

import random
from typing import Any, Iterable, Sequence

from pipeline.sources.records import TextRecord

DESCRIPTION_TEMPLATES: tuple[str, ...] = (
    "Can you provide a summary of the current driving scenario based on the input images?",
    "Describe the current driving scene in detail.",
    "What can you see around the ego vehicle?",
    "Please describe the surroundings of the ego car.",
)
ACTION_TEMPLATES: tuple[str, ...] = (
    "What should the ego vehicle do next, and why?",
    "Based on the scene, what driving action should the ego car take?",
    "Please describe the next driving action of the ego vehicle.",
)
KEYWORDS_QUESTION = "Please shortly describe your driving action."
NUSCENES_QA_SUFFIX = "Use one or two words to answer the question."
FUTURE_QUESTION = "Please try to imagine the future scene."
FUTURE_ANSWER = "Sure, I can try to envision the future scene based on the understanding of the driving scenario."
IMAGE_PREFIX = "<image>\n"
DRIVELM_ALWAYS_KEEP = "What's your comment on"
DRIVELM_HALVED: tuple[str, ...] = ("perception", "prediction", "planning")
STAGE3_SOURCES: tuple[str, ...] = ("omnidrive", "nuscenes_qa", "drivelm")
OMNIDRIVE_KINDS: tuple[str, ...] = ("keywords", "description", "conversation", "vqa")
SOURCE_ORDER: tuple[str, ...] = ("omnidrive", "nuinteract", "nuscenes_qa", "drivelm")

Turn = dict[str, str]


def _ordered(records: Iterable[TextRecord]) -> list[TextRecord]:
    rank = {s: i for i, s in enumerate(SOURCE_ORDER)}
    return sorted(records, key=lambda r: (rank.get(r.source, 99), r.position))


def _of(records: Sequence[TextRecord], source: str, kind: str) -> list[TextRecord]:
    return [r for r in records if r.source == source and r.kind == kind]


def to_turns(pairs: Sequence[tuple[str, str]]) -> list[Turn]:
    """Q/A pairs -> alternating human/gpt turns, the first human turn prefixed with "<image>\\n"."""
    turns: list[Turn] = []
    for q, a in pairs:
        turns += [{"from": "human", "value": q}, {"from": "gpt", "value": a}]
    if turns:
        turns[0] = {"from": "human", "value": IMAGE_PREFIX + turns[0]["value"]}
    return turns


def drivelm_subselect(items: Sequence[TextRecord], rng: random.Random) -> list[TextRecord]:
    """Per category perception/prediction/planning keep max(1, len // 2) items, always keeping those
    whose Q contains "What's your comment on" (even beyond that number); all behavior items; order kept."""
    out: list[TextRecord] = []
    for category in ("perception", "prediction", "planning", "behavior"):
        group = [r for r in items if r.meta.get("category") == category]
        if category not in DRIVELM_HALVED or not group:
            out += group
            continue
        must = [r for r in group if DRIVELM_ALWAYS_KEEP in r.question]
        rest = [r for r in group if DRIVELM_ALWAYS_KEEP not in r.question]
        k = max(0, max(1, len(group) // 2) - len(must))
        chosen = set(id(r) for r in rng.sample(rest, min(k, len(rest))))
        chosen.update(id(r) for r in must)
        out += [r for r in group if id(r) in chosen]
    return out


def qa_pairs(records: Sequence[TextRecord], rng: random.Random, *, sources: Sequence[str],
             omnidrive_kinds: Sequence[str], description_templates: Sequence[str]) -> list[tuple[str, str]]:
    """The unshuffled Q/A pairs of stage 3 (source order: omnidrive, nuscenes_qa, drivelm)."""
    pairs: list[tuple[str, str]] = []
    if "omnidrive" in sources:
        for kind in OMNIDRIVE_KINDS:
            if kind not in omnidrive_kinds:
                continue
            for r in _of(records, "omnidrive", kind):
                if kind == "keywords":
                    pairs.append((KEYWORDS_QUESTION, r.answer))
                elif kind == "description":
                    pairs.append((rng.choice(list(description_templates)), r.answer))
                else:
                    pairs.append((r.question, r.answer))
    if "nuscenes_qa" in sources:
        pairs += [(r.question + NUSCENES_QA_SUFFIX, r.answer) for r in _of(records, "nuscenes_qa", "qa")]
    if "drivelm" in sources:
        pairs += [(r.question, r.answer) for r in drivelm_subselect(_of(records, "drivelm", "graph_qa"), rng)]
    return pairs


def assemble_conversation(records: Sequence[TextRecord], *, seed: int, sources: Sequence[str] = STAGE3_SOURCES,
                          omnidrive_kinds: Sequence[str] = OMNIDRIVE_KINDS,
                          description_templates: Sequence[str] = DESCRIPTION_TEMPLATES,
                          action_templates: Sequence[str] = ACTION_TEMPLATES,
                          imagine_future: bool = True) -> list[Turn]:
    """Stage-3 conversation of one keyframe: shuffled pairs, then the action turn (when OmniDrive has
    an action for it) and the imagine-the-future turn; `<image>\\n` before the first human turn."""
    rng = random.Random(seed)
    recs = _ordered(records)
    pairs = qa_pairs(recs, rng, sources=sources, omnidrive_kinds=omnidrive_kinds,
                     description_templates=description_templates)
    rng.shuffle(pairs)
    actions = _of(recs, "omnidrive", "action") if "omnidrive" in sources else []
    if actions:
        pairs.append((rng.choice(list(action_templates)), actions[0].answer))
    if imagine_future:
        pairs.append((FUTURE_QUESTION, FUTURE_ANSWER))
    return to_turns(pairs)


def caption_views(records: Iterable[TextRecord]) -> dict[str, str]:
    """{view: caption} of a keyframe's NuInteract records."""
    return {r.view: r.answer for r in records if r.source == "nuinteract" and r.kind == "caption"}


def surround_caption(views: dict[str, str]) -> str | None:
    """OVERALL when given, else FRONT + BACK (plain concatenation); None when neither is complete."""
    if "OVERALL" in views:
        return views["OVERALL"]
    if "FRONT" in views and "BACK" in views:
        return views["FRONT"] + views["BACK"]
    return None


def refine_conversation(records: Sequence[TextRecord], *, seed: int, with_captions: bool = True,
                        description_templates: Sequence[str] = DESCRIPTION_TEMPLATES) -> list[Turn]:
    """Stage 2-2: the OmniDrive description (+ the NuInteract surround caption), each asked with a
    description template, shuffled with the seed; `<image>\\n` before the first human turn."""
    rng = random.Random(seed)
    recs = _ordered(records)
    pairs = [(rng.choice(list(description_templates)), r.answer) for r in _of(recs, "omnidrive", "description")]
    if with_captions:
        surround = surround_caption(caption_views(recs))
        if surround is not None:
            pairs.append((rng.choice(list(description_templates)), surround))
    rng.shuffle(pairs)
    return to_turns(pairs)


def caption_example(masked: dict[str, Any], seed: int | None,
                    description_templates: Sequence[str] = DESCRIPTION_TEMPLATES) -> list[Turn]:
    """Stage 2-1: one augment example -> [human "<image>\\n" + template, gpt caption]. The template is
    drawn with `seed`; seed None keeps the question stored by the augment stage."""
    question = masked["question"] if seed is None else random.Random(seed).choice(list(description_templates))
    return to_turns([(question, masked["answer"])])


def keyframe_seed(seed: int, token: str) -> int:
    """A per-keyframe seed derived from a run seed and the sample token (stable across processes)."""
    import hashlib

    return int(hashlib.sha256(f"{seed}:{token}".encode()).hexdigest()[:12], 16)
