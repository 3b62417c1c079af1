"""OmniDrive-nuScenes reader: one JSON per keyframe per task folder, file stem = sample token.

Raw format (SOURCES.md section 2; no public copy of the files exists):

    desc/train/3e8750f331d7499e9b5123e9eb70f2e2.json
        {"description": "The ego car is driving on a wide urban road ...",
         "action": "- Keep the lane.\n- Maintain speed."}
    keywords/train/3e8750f331d7499e9b5123e9eb70f2e2.json
        "Keep lane and go straight at a steady speed."          <- a bare JSON string
    conv/train/3e8750f331d7499e9b5123e9eb70f2e2.json
        [{"question": "Is there a pedestrian ahead?", "answer": "No, ..."}, ...]
    vqa/val/<token>.json                                        <- lane-annotated frames only
        [{"question": "... [PT, (+4.12, +0.03), ...] ...", "answer": "..."}, ...]

The HERMES repackaging (`omnidrive_nusc/{desc,keywords,conv}/train/...`) has the same layout below
its root. Missing files are common; a stem that is not a token is quarantined (the stage reports
tokens outside the split as orphaned).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Iterator

from pipeline.errors import DataError, Quarantine
from pipeline.sources.records import (DEFAULT_MAX_TEXT_CHARS, TextRecord, check_text, check_type, is_token,
                                      load_json_file)

log = logging.getLogger(__name__)
SOURCE = "omnidrive"
TASKS: tuple[str, ...] = ("desc", "keywords", "conv", "vqa")


def source_files(root: Path) -> list[tuple[str, Path]]:
    """(task, path) for every JSON below root/<task>/[<split>/], in a stable order."""
    out = []
    for task in TASKS:
        base = root / task
        if base.is_dir():
            out += [(task, p) for p in sorted(base.rglob("*.json")) if p.is_file()]
    return out


def read_omnidrive(root: Path, quarantine: Quarantine, *,
                   max_text_chars: int = DEFAULT_MAX_TEXT_CHARS) -> Iterator[TextRecord]:
    root = Path(root)
    positions: dict[str, int] = {}
    seen: set[tuple[str, str]] = set()
    for task, path in source_files(root):
        rel = str(path.relative_to(root))
        try:
            token = _token_of(path, rel)
            if (task, token) in seen:
                raise DataError("duplicate record", file=rel, source=SOURCE, record=token,
                                detail=f"a second {task} file for this token")
            seen.add((task, token))
            data = load_json_file(path, source=SOURCE, rel=rel)
        except DataError as err:
            quarantine.handle(err, f"{SOURCE}:{rel}")
            continue
        split = path.parent.name if path.parent != root / task else ""
        meta = {"task": task, "split": split}
        for rec in _records_of(task, data, token, rel, meta, quarantine, max_text_chars):
            pos = positions.get(token, 0)
            positions[token] = pos + 1
            yield _with_position(rec, pos)


def _token_of(path: Path, rel: str) -> str:
    if not is_token(path.stem):
        raise DataError("file name is not a sample token", file=rel, source=SOURCE, detail=path.stem)
    return path.stem


def _with_position(rec: TextRecord, pos: int) -> TextRecord:
    return TextRecord(rec.sample_token, rec.source, rec.kind, pos, rec.question, rec.answer, rec.view,
                      rec.meta, rec.file)


def _records_of(task: str, data: Any, token: str, rel: str, meta: dict, quarantine: Quarantine,
                max_chars: int) -> Iterator[TextRecord]:
    unit = f"{SOURCE}:{rel}"
    expected = {"desc": dict, "keywords": str}.get(task, list)
    if not isinstance(data, expected):
        quarantine.handle(DataError("wrong top-level type", file=rel, source=SOURCE, record=token,
                                    field="<top level>",
                                    detail=f"expected {expected.__name__}, got {type(data).__name__}"), unit)
        return
    if task == "desc":
        for field, kind in (("description", "description"), ("action", "action")):
            try:
                text = check_text(data.get(field), source=SOURCE, rel=rel, record=token, field=field,
                                  max_chars=max_chars)
            except DataError as err:
                quarantine.handle(err, f"{unit}#{field}")
                continue
            yield TextRecord(token, SOURCE, kind, 0, "", text, "", dict(meta), rel)
    elif task == "keywords":
        try:
            text = check_text(data, source=SOURCE, rel=rel, record=token, field="<top level>", max_chars=max_chars)
        except DataError as err:
            quarantine.handle(err, unit)
            return
        yield TextRecord(token, SOURCE, "keywords", 0, "", text, "", dict(meta), rel)
    else:
        kind = "conversation" if task == "conv" else "vqa"
        for i, item in enumerate(data):
            try:
                q, a = _qa_item(item, rel, f"{token}[{i}]", max_chars)
            except DataError as err:
                quarantine.handle(err, f"{unit}#{i}")
                continue
            yield TextRecord(token, SOURCE, kind, 0, q, a, "", {**meta, "index": i}, rel)


def _qa_item(item: Any, rel: str, record: str, max_chars: int) -> tuple[str, str]:
    check_type(item, dict, source=SOURCE, rel=rel, record=record, field="<item>")
    q = check_text(item.get("question"), source=SOURCE, rel=rel, record=record, field="question", max_chars=max_chars)
    a = check_text(item.get("answer"), source=SOURCE, rel=rel, record=record, field="answer", max_chars=max_chars)
    return q, a
