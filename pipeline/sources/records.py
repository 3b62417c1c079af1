"""The one normalised text record every language source is read into (schema `schemas/text_record.json`),
plus the small validation helpers the source readers share.

A reader turns bad input into `DataError` (never a silent skip); it hands the error to
`quarantine.handle(err, unit)` and goes on with the next record.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path
from typing import Any

from pipeline.errors import DataError

TOKEN_RE = re.compile(r"^[0-9a-f]{32}$")

#: kinds per source (ARCHITECTURE.md "Text records")
KINDS: dict[str, tuple[str, ...]] = {
    "omnidrive": ("description", "action", "keywords", "conversation", "vqa"),
    "nuinteract": ("caption",),
    "nuscenes_qa": ("qa",),
    "drivelm": ("graph_qa", "key_object", "scene_description"),
}
DEFAULT_MAX_TEXT_CHARS = 100_000


@dataclasses.dataclass(frozen=True)
class TextRecord:
    """One piece of language joined on a nuScenes sample token."""

    sample_token: str
    source: str
    kind: str
    position: int            # order within the source for that token
    question: str            # "" if not a QA
    answer: str              # the text
    view: str = ""           # "" unless a per-view caption (CAM_* | FRONT | BACK | OVERALL)
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    file: str = ""           # path relative to the source root

    def to_dict(self) -> dict[str, Any]:
        return {"sample_token": self.sample_token, "source": self.source, "kind": self.kind,
                "position": self.position, "question": self.question, "answer": self.answer,
                "view": self.view, "meta": dict(self.meta), "file": self.file}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TextRecord":
        return cls(sample_token=d["sample_token"], source=d["source"], kind=d["kind"],
                   position=int(d["position"]), question=d.get("question", ""), answer=d["answer"],
                   view=d.get("view", ""), meta=dict(d.get("meta") or {}), file=d.get("file", ""))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, ensure_ascii=False)


def is_token(value: Any) -> bool:
    return isinstance(value, str) and bool(TOKEN_RE.match(value))


def load_json_file(path: Path, *, source: str, rel: str) -> Any:
    """Read a JSON file strictly: UTF-8 and valid JSON, else DataError naming the file."""
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DataError("not UTF-8", file=rel, source=source, detail=f"byte {exc.start}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError("invalid JSON", file=rel, source=source, detail=f"line {exc.lineno} col {exc.colno}") from None


def check_text(value: Any, *, source: str, rel: str, record: str, field: str, max_chars: int,
               allow_empty: bool = False) -> str:
    """A text field: a str, not empty/whitespace (unless allowed), at most `max_chars` long."""
    if not isinstance(value, str):
        raise DataError("wrong type", file=rel, source=source, record=record, field=field,
                        detail=f"expected str, got {type(value).__name__}")
    if not allow_empty and not value.strip():
        raise DataError("empty text", file=rel, source=source, record=record, field=field)
    if len(value) > max_chars:
        raise DataError("text too long", file=rel, source=source, record=record, field=field,
                        detail=f"{len(value)} > {max_chars} chars")
    return value


def check_type(value: Any, types: type | tuple[type, ...], *, source: str, rel: str, record: str,
               field: str) -> Any:
    tys = types if isinstance(types, tuple) else (types,)
    if not isinstance(value, tys) or (isinstance(value, bool) and bool not in tys):
        names = "/".join(t.__name__ for t in tys)
        raise DataError("wrong type", file=rel, source=source, record=record, field=field,
                        detail=f"expected {names}, got {type(value).__name__}")
    return value


def check_token(value: Any, *, source: str, rel: str, record: str, field: str) -> str:
    if not is_token(value):
        raise DataError("not a sample token", file=rel, source=source, record=record, field=field,
                        detail=repr(value)[:80])
    return value
