"""NuInteract dense-caption reader (DriveMonkey): a folder of JSON shards, one list of keyframes each.

Raw format (SOURCES.md section 3; no public copy of the files exists):

    all_caption_public/0a1b...32hex.json
        [{"token": "<sample token>", "prev": "", "next": "<token>", "frame_idx": 0,
          "scene_token": "<scene token>", "cam_path": {...}, "gpt_prompt": "...",
          "gemini_caption": {"CAM_FRONT_LEFT": "...", "CAM_FRONT": "...", "CAM_FRONT_RIGHT": "...",
                             "CAM_BACK_LEFT": "...", "CAM_BACK": "...", "CAM_BACK_RIGHT": "...",
                             "FRONT": "...", "BACK": "..."}}, ...]
    all_caption_public/token_name.json       <- NOT a frame list: skipped

The other spelling (a loader written against the real release): `gpt_caption` with keys `OVERALL`,
`FRONT`/`BACK` or `Cam_Front`/`Cam_Back` (the half-surround captions), camera keys with or without
`CAM_`. Key rule: `CAM_X` (upper case) and the unprefixed `FRONT_LEFT, FRONT_RIGHT, BACK_LEFT,
BACK_RIGHT` are cameras; `Cam_Front`/`Cam_Back` are the halves; a bare `FRONT`/`BACK` is the half
caption unless the same dict spells the halves `Cam_Front`/`Cam_Back`, in which case it is the camera.
A view may be missing. Records: kind `caption`, view = CAM_* | FRONT | BACK | OVERALL.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Iterator

from pipeline.constants import CAMERAS
from pipeline.errors import DataError, Quarantine
from pipeline.sources.records import DEFAULT_MAX_TEXT_CHARS, TextRecord, check_text, check_token, load_json_file

log = logging.getLogger(__name__)
SOURCE = "nuinteract"
CAPTION_FIELDS: tuple[str, ...] = ("gemini_caption", "gpt_caption")
VIEW_ORDER: tuple[str, ...] = CAMERAS + ("FRONT", "BACK", "OVERALL")
SKIP_FILES = frozenset({"token_name.json"})
_UNPREFIXED = {c[4:]: c for c in CAMERAS}          # FRONT_LEFT -> CAM_FRONT_LEFT, FRONT -> CAM_FRONT, ...


def source_files(root: Path) -> list[Path]:
    return [p for p in sorted(Path(root).rglob("*.json")) if p.is_file() and p.name not in SKIP_FILES]


def view_of_key(key: str, halves_mixed_case: bool) -> str | None:
    """Canonical view of a caption key (see module doc), None if unknown."""
    if key in CAMERAS or key == "OVERALL":
        return key
    if key in ("Cam_Front", "Cam_Back"):
        return key[4:].upper()
    if key in ("FRONT", "BACK"):
        return _UNPREFIXED[key] if halves_mixed_case else key
    if key in _UNPREFIXED:
        return _UNPREFIXED[key]
    return None


def read_nuinteract(root: Path, quarantine: Quarantine, *,
                    max_text_chars: int = DEFAULT_MAX_TEXT_CHARS) -> Iterator[TextRecord]:
    root = Path(root)
    seen: set[str] = set()
    for path in source_files(root):
        rel = str(path.relative_to(root))
        try:
            data = load_json_file(path, source=SOURCE, rel=rel)
            if not isinstance(data, list):
                raise DataError("wrong top-level type", file=rel, source=SOURCE, field="<top level>",
                                detail=f"expected list, got {type(data).__name__}")
        except DataError as err:
            quarantine.handle(err, f"{SOURCE}:{rel}")
            continue
        for i, frame in enumerate(data):
            yield from _frame_records(frame, i, rel, seen, quarantine, max_text_chars)
    log.debug("nuinteract: %d keyframes", len(seen))


def _frame_records(frame: Any, i: int, rel: str, seen: set[str], quarantine: Quarantine,
                   max_chars: int) -> Iterator[TextRecord]:
    unit = f"{SOURCE}:{rel}#{i}"
    try:
        token, field, captions = _frame_header(frame, i, rel, seen)
    except DataError as err:
        quarantine.handle(err, unit)
        return
    seen.add(token)
    mixed = "Cam_Front" in captions or "Cam_Back" in captions
    views: dict[str, tuple[str, str]] = {}
    for key, text in captions.items():
        try:
            view = view_of_key(key, mixed)
            if view is None:
                raise DataError("unknown caption key", file=rel, source=SOURCE, record=token,
                                field=f"{field}.{key}")
            if view in views:
                raise DataError("duplicate record", file=rel, source=SOURCE, record=token,
                                field=f"{field}.{key}", detail=f"view {view} given twice")
            views[view] = (key, check_text(text, source=SOURCE, rel=rel, record=token,
                                           field=f"{field}.{key}", max_chars=max_chars))
        except DataError as err:
            quarantine.handle(err, f"{unit}.{key}")
    meta_base = {"caption_field": field}
    for k in ("frame_idx", "scene_token"):
        if isinstance(frame.get(k), (int, str)) and not isinstance(frame.get(k), bool):
            meta_base[k] = frame[k]
    pos = 0
    for view in VIEW_ORDER:
        if view in views:
            key, text = views[view]
            yield TextRecord(token, SOURCE, "caption", pos, "", text, view, {**meta_base, "key": key}, rel)
            pos += 1


def _frame_header(frame: Any, i: int, rel: str, seen: set[str]) -> tuple[str, str, dict]:
    if not isinstance(frame, dict):
        raise DataError("wrong type", file=rel, source=SOURCE, record=f"[{i}]", field="<item>",
                        detail=f"expected dict, got {type(frame).__name__}")
    token = check_token(frame.get("token"), source=SOURCE, rel=rel, record=f"[{i}]", field="token")
    present = [f for f in CAPTION_FIELDS if f in frame]
    if len(present) != 1:
        reason = "both caption fields" if present else "no caption field"
        raise DataError(reason, file=rel, source=SOURCE, record=token, field="|".join(CAPTION_FIELDS))
    captions = frame[present[0]]
    if not isinstance(captions, dict):
        raise DataError("wrong type", file=rel, source=SOURCE, record=token, field=present[0],
                        detail=f"expected dict, got {type(captions).__name__}")
    if token in seen:
        raise DataError("duplicate record", file=rel, source=SOURCE, record=token, field="token",
                        detail="keyframe captioned twice")
    return token, present[0], captions
