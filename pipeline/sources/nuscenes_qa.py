"""NuScenes-QA reader: `NuScenes_{train,val}_questions.json`, a flat list of questions.

Raw format (SOURCES.md section 4; record from ../real/nuscenes_qa/quoted_records.json):

    {"info": {"split": "val", ...},
     "questions": [{"split": "val", "sample_token": "c9b7e76f90594a84b5a4ea6750912d02",
                    "question": "Are there any other construction vehicles of the same status as the
                                 construction vehicle?",
                    "answer": "no", "num_hop": 0, "template_type": "exist"}, ...]}

There is no question id and exact duplicates within one keyframe exist: records are keyed by
(sample_token, position) and duplicates are KEPT (meta.duplicate = True marks the repeats).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Iterator

from pipeline.errors import DataError, Quarantine
from pipeline.sources.records import (DEFAULT_MAX_TEXT_CHARS, TextRecord, check_text, check_token, check_type,
                                      load_json_file)

log = logging.getLogger(__name__)
SOURCE = "nuscenes_qa"


def source_files(root: Path) -> list[Path]:
    return [p for p in sorted(Path(root).glob("*.json")) if p.is_file() and p.name != "answer_dict.json"]


def read_nuscenes_qa(root: Path, quarantine: Quarantine, *,
                     max_text_chars: int = DEFAULT_MAX_TEXT_CHARS) -> Iterator[TextRecord]:
    root = Path(root)
    positions: dict[str, int] = {}
    seen: set[tuple[str, str, str]] = set()
    for path in source_files(root):
        rel = str(path.relative_to(root))
        try:
            questions = _questions(load_json_file(path, source=SOURCE, rel=rel), rel)
        except DataError as err:
            quarantine.handle(err, f"{SOURCE}:{rel}")
            continue
        for i, item in enumerate(questions):
            try:
                rec = _record(item, i, rel, max_text_chars)
            except DataError as err:
                quarantine.handle(err, f"{SOURCE}:{rel}#{i}")
                continue
            pos = positions.get(rec.sample_token, 0)
            positions[rec.sample_token] = pos + 1
            key = (rec.sample_token, rec.question, rec.answer)
            meta = {**rec.meta, "duplicate": key in seen}
            seen.add(key)
            yield TextRecord(rec.sample_token, SOURCE, "qa", pos, rec.question, rec.answer, "", meta, rel)


def _questions(data: Any, rel: str) -> list:
    if not isinstance(data, dict) or not isinstance(data.get("questions"), list):
        got = type(data).__name__ if not isinstance(data, dict) else f"questions: {type(data.get('questions')).__name__}"
        raise DataError("wrong top-level type", file=rel, source=SOURCE, field="questions",
                        detail=f"expected {{'questions': [...]}}, got {got}")
    return data["questions"]


def _record(item: Any, i: int, rel: str, max_chars: int) -> TextRecord:
    where = f"[{i}]"
    check_type(item, dict, source=SOURCE, rel=rel, record=where, field="<item>")
    token = check_token(item.get("sample_token"), source=SOURCE, rel=rel, record=where, field="sample_token")
    where = f"{token}[{i}]"
    q = check_text(item.get("question"), source=SOURCE, rel=rel, record=where, field="question", max_chars=max_chars)
    a = check_text(item.get("answer"), source=SOURCE, rel=rel, record=where, field="answer", max_chars=max_chars)
    meta: dict[str, Any] = {"index": i}
    if "num_hop" in item:
        meta["num_hop"] = check_type(item["num_hop"], int, source=SOURCE, rel=rel, record=where, field="num_hop")
    if "template_type" in item:
        meta["template_type"] = check_type(item["template_type"], str, source=SOURCE, rel=rel, record=where,
                                           field="template_type")
    if "split" in item:
        meta["split"] = check_type(item["split"], str, source=SOURCE, rel=rel, record=where, field="split")
    return TextRecord(token, SOURCE, "qa", 0, q, a, "", meta, rel)
