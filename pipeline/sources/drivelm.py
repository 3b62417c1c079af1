"""DriveLM-nuScenes reader: v1.0/v1.1 train format and the challenge eval format.

Raw format (real file ../real/drivelm/train_sample.json, abridged):

    {"f0f120e4d4b0441da90ec53b16ee169d": {                         <- scene token
       "scene_description": "The ego vehicle proceeds through the intersection, ...",
       "key_frames": {"4a0798f849ca477ab18009c3a20b7df2": {       <- sample token
          "key_object_infos": {"<c1,CAM_BACK,1088.3,497.5>": {"Category": "Vehicle", "Status": "Moving",
                               "Visual_description": "Brown SUV.", "2d_bbox": [966.6, 403.3, 1224.1, 591.7]}},
          "QA": {"perception": [{"Q": "What are objects to the front right of the ego car?",
                                 "A": "There are many barriers ...", "C": null, "con_up": null,
                                 "con_down": null, "cluster": null, "layer": null}, ...],
                 "prediction": [...], "planning": [...], "behavior": [...]},
          "image_paths": {"CAM_FRONT": "../nuscenes/samples/CAM_FRONT/n008-...__CAM_FRONT__1537291010612404.jpg", ...}}}}}

Challenge format (../real/drivelm/test_eval.json): same nesting, no scene_description /
key_object_infos, each QA has "tag": [int]; multiple-choice options are part of "Q".
Records: `scene_description` (one per keyframe of the scene), `key_object` (one per tag),
`graph_qa` (meta: category, index, c_tags, tag). Question-only files (`*q_only*`) may have empty answers.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

from pipeline.errors import DataError, Quarantine
from pipeline.sources.records import (DEFAULT_MAX_TEXT_CHARS, TextRecord, check_text, check_token, check_type,
                                      load_json_file)

log = logging.getLogger(__name__)
SOURCE = "drivelm"
CATEGORIES: tuple[str, ...] = ("perception", "prediction", "planning", "behavior")
C_TAG_RE = re.compile(r"<c\d+,CAM_[A-Z_]+,-?[\d.]+,-?[\d.]+>")
NULL_FIELDS: tuple[str, ...] = ("C", "con_up", "con_down", "cluster", "layer")


def source_files(root: Path, files: Iterable[str] | None = None) -> list[Path]:
    """The top-level JSON files of root (or just `files`, names relative to root)."""
    if files is not None:
        return [Path(root) / f for f in files]
    return [p for p in sorted(Path(root).glob("*.json")) if p.is_file()]


def image_relpath(path: str) -> str:
    """'../nuscenes/samples/CAM_FRONT/x.jpg' -> 'samples/CAM_FRONT/x.jpg' (from the samples/ or sweeps/ part)."""
    parts = path.replace("\\", "/").split("/")
    for i, part in enumerate(parts):
        if part in ("samples", "sweeps"):
            return "/".join(parts[i:])
    return path


def read_drivelm(root: Path, quarantine: Quarantine, *, max_text_chars: int = DEFAULT_MAX_TEXT_CHARS,
                 image_paths: Mapping[str, Mapping[str, str]] | None = None,
                 files: Iterable[str] | None = None) -> Iterator[TextRecord]:
    """`image_paths` (sample token -> channel -> dataroot-relative path, from the nuScenes tables):
    when given, a keyframe whose image path disagrees is quarantined (tokens not in it are not checked)."""
    root = Path(root)
    seen: set[str] = set()
    for path in source_files(root, files):
        rel = str(path.relative_to(root))
        try:
            data = load_json_file(path, source=SOURCE, rel=rel)
            check_type(data, dict, source=SOURCE, rel=rel, record="<file>", field="<top level>")
        except DataError as err:
            if err.reason == "wrong type":
                err = DataError("wrong top-level type", file=rel, source=SOURCE, field="<top level>", detail=err.detail)
            quarantine.handle(err, f"{SOURCE}:{rel}")
            continue
        ctx = _FileCtx(rel, max_text_chars, "q_only" in path.name, image_paths)
        for scene_token, scene in data.items():
            yield from _scene_records(ctx, scene_token, scene, seen, quarantine)


class _FileCtx:
    def __init__(self, rel: str, max_chars: int, q_only: bool, image_paths: Mapping | None) -> None:
        self.rel, self.max_chars, self.q_only, self.image_paths = rel, max_chars, q_only, image_paths

    def text(self, value: Any, record: str, field: str, allow_empty: bool = False) -> str:
        return check_text(value, source=SOURCE, rel=self.rel, record=record, field=field,
                          max_chars=self.max_chars, allow_empty=allow_empty)


def _scene_records(ctx: _FileCtx, scene_token: str, scene: Any, seen: set[str],
                   quarantine: Quarantine) -> Iterator[TextRecord]:
    try:
        check_type(scene, dict, source=SOURCE, rel=ctx.rel, record=scene_token, field="<scene>")
        frames = check_type(scene.get("key_frames"), dict, source=SOURCE, rel=ctx.rel, record=scene_token,
                            field="key_frames")
        desc = None
        if scene.get("scene_description") is not None:
            desc = ctx.text(scene["scene_description"], scene_token, "scene_description")
    except DataError as err:
        quarantine.handle(err, f"{SOURCE}:{ctx.rel}#{scene_token}")
        return
    for sample_token, frame in frames.items():
        try:
            recs = list(_frame_records(ctx, scene_token, desc, sample_token, frame, seen))
        except DataError as err:
            quarantine.handle(err, f"{SOURCE}:{ctx.rel}#{sample_token}")
            continue
        seen.add(sample_token)
        yield from recs


def _frame_records(ctx: _FileCtx, scene_token: str, desc: str | None, token: str, frame: Any,
                   seen: set[str]) -> Iterator[TextRecord]:
    check_token(token, source=SOURCE, rel=ctx.rel, record=token, field="key_frames")
    if token in seen:
        raise DataError("duplicate record", file=ctx.rel, source=SOURCE, record=token, field="key_frames",
                        detail="keyframe given twice")
    check_type(frame, dict, source=SOURCE, rel=ctx.rel, record=token, field="<key frame>")
    paths = _image_paths(ctx, token, frame.get("image_paths"))
    qa = check_type(frame.get("QA"), dict, source=SOURCE, rel=ctx.rel, record=token, field="QA")
    base = {"scene_token": scene_token}
    out: list[TextRecord] = []
    if desc is not None:
        out.append(TextRecord(token, SOURCE, "scene_description", 0, "", desc, "",
                              {**base, "image_paths": paths}, ctx.rel))
    out += _key_objects(ctx, token, frame.get("key_object_infos"), base)
    out += _graph_qa(ctx, token, qa, base)
    for pos, rec in enumerate(out):
        yield TextRecord(rec.sample_token, SOURCE, rec.kind, pos, rec.question, rec.answer, "", rec.meta, rec.file)


def _image_paths(ctx: _FileCtx, token: str, raw: Any) -> dict[str, str]:
    if raw is None:
        return {}
    check_type(raw, dict, source=SOURCE, rel=ctx.rel, record=token, field="image_paths")
    paths = {}
    for cam, p in raw.items():
        p = ctx.text(p, token, f"image_paths.{cam}")
        paths[cam] = image_relpath(p)
        if f"/{cam}/" not in f"/{paths[cam]}":
            raise DataError("image path disagrees with its camera", file=ctx.rel, source=SOURCE, record=token,
                            field=f"image_paths.{cam}", detail=p)
    if ctx.image_paths is not None and token in ctx.image_paths:
        table = ctx.image_paths[token]
        for cam, p in paths.items():
            if table.get(cam) != p:
                raise DataError("image path disagrees with the nuScenes tables", file=ctx.rel, source=SOURCE,
                                record=token, field=f"image_paths.{cam}",
                                detail=f"{p} != {table.get(cam)}")
    return paths


def _key_objects(ctx: _FileCtx, token: str, infos: Any, base: dict) -> list[TextRecord]:
    if infos is None:
        return []
    check_type(infos, dict, source=SOURCE, rel=ctx.rel, record=token, field="key_object_infos")
    out = []
    for tag, info in infos.items():
        field = f"key_object_infos.{tag}"
        check_type(info, dict, source=SOURCE, rel=ctx.rel, record=token, field=field)
        text = ctx.text(info.get("Visual_description"), token, f"{field}.Visual_description")
        meta = {**base, "tag": tag, "object_category": info.get("Category"), "status": info.get("Status"),
                "bbox_2d": info.get("2d_bbox")}
        for k in ("object_category", "status"):
            if meta[k] is not None:
                check_type(meta[k], str, source=SOURCE, rel=ctx.rel, record=token, field=field)
        out.append(TextRecord(token, SOURCE, "key_object", 0, "", text, "", meta, ctx.rel))
    return out


def _graph_qa(ctx: _FileCtx, token: str, qa: dict, base: dict) -> list[TextRecord]:
    out = []
    for category, items in qa.items():
        if category not in CATEGORIES:
            raise DataError("unknown category", file=ctx.rel, source=SOURCE, record=token, field=f"QA.{category}")
        check_type(items, list, source=SOURCE, rel=ctx.rel, record=token, field=f"QA.{category}")
        for i, item in enumerate(items):
            field = f"QA.{category}[{i}]"
            check_type(item, dict, source=SOURCE, rel=ctx.rel, record=token, field=field)
            q = ctx.text(item.get("Q"), token, f"{field}.Q")
            a = ctx.text(item.get("A"), token, f"{field}.A", allow_empty=ctx.q_only)
            meta: dict[str, Any] = {**base, "category": category, "index": i,
                                    "c_tags": sorted(set(C_TAG_RE.findall(q + " " + a)))}
            if "tag" in item:
                meta["tag"] = check_type(item["tag"], list, source=SOURCE, rel=ctx.rel, record=token, field=f"{field}.tag")
            extra = {k: item[k] for k in NULL_FIELDS if item.get(k) is not None}
            if extra:
                meta["extra"] = extra
            out.append(TextRecord(token, SOURCE, "graph_qa", 0, q, a, "", meta, ctx.rel))
    return out
