"""Stage `augment`: the 7x masked caption augmentation of HERMES stage 2-1 (MASKED_CAM -1..5).

Per keyframe with NuInteract captions: MASKED_CAM -1 = all six views, answer = the surround caption
(OVERALL, else FRONT + BACK); MASKED_CAM k = camera `camera_order[k]` replaced by the constant mask
image (`mask_value`, camera-sized; the loader renders it), answer = the five unmasked views' captions
stitched in camera order with `stitch_separator` (optionally "CAM_X: " prefixed). An example whose
captions are incomplete is skipped and counted by reason (`no_surround_caption`,
`unmasked_view_missing`). Output per scene partition: `augment/<pid>.jsonl`, one line per captioned
keyframe {"sample_token", "masked": [...]}; read back with `load_masked`.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections import Counter
from typing import Any

from pipeline.configs import AugmentConfig
from pipeline.conversation import DESCRIPTION_TEMPLATES, caption_views, surround_caption
from pipeline.errors import Quarantine
from pipeline.files import atomic_write_json, atomic_write_jsonl
from pipeline.runner import BuildContext, Partition, PartResult, Stage, output_entry
from pipeline.stages.text import load_text

log = logging.getLogger(__name__)
SKIP_REASONS: tuple[str, ...] = ("no_surround_caption", "unmasked_view_missing")


def template_for(token: str, masked_cam: int) -> str:
    """The description template of one example: stable per (token, MASKED_CAM)."""
    h = int(hashlib.sha256(f"{token}:{masked_cam}".encode()).hexdigest()[:8], 16)
    return DESCRIPTION_TEMPLATES[h % len(DESCRIPTION_TEMPLATES)]


def stitch(views: dict[str, str], cams: list[str], config: AugmentConfig) -> str:
    parts = [f"{c}: {views[c]}" if config.stitch_with_view_names else views[c] for c in cams]
    return config.stitch_separator.join(parts)


def masked_examples(token: str, views: dict[str, str], config: AugmentConfig) -> tuple[list[dict[str, Any]], Counter]:
    """The (up to) 7 examples of one keyframe from its {view: caption}, and the skipped ones by reason."""
    examples: list[dict[str, Any]] = []
    skipped: Counter = Counter()
    surround = surround_caption(views)
    if surround is None:
        skipped["no_surround_caption"] += 1
    else:
        used = ["OVERALL"] if "OVERALL" in views else ["FRONT", "BACK"]
        examples.append(_example(token, -1, "", surround, used))
    order = list(config.camera_order)
    for k, cam in enumerate(order):
        unmasked = [c for c in order if c != cam]
        if any(c not in views for c in unmasked):
            skipped["unmasked_view_missing"] += 1
            continue
        examples.append(_example(token, k, cam, stitch(views, unmasked, config), unmasked))
    return examples, skipped


def _example(token: str, k: int, cam: str, answer: str, views: list[str]) -> dict[str, Any]:
    return {"masked_cam": k, "masked_view": cam, "question": template_for(token, k), "answer": answer,
            "views": views}


class AugmentStage(Stage):
    name = "augment"
    deps = ("text",)
    config_cls = AugmentConfig

    def partitions(self, ctx: BuildContext, config: AugmentConfig) -> list[Partition]:
        from pipeline.stages.index import scene_partitions

        if len(config.camera_order) != 6 or len(set(config.camera_order)) != 6:
            raise ValueError(f"augment.camera_order must name 6 distinct cameras, got {config.camera_order}")
        return [Partition(id=pid, payload={"scenes": scenes}) for pid, scenes in scene_partitions(ctx).items()]

    def run(self, ctx: BuildContext, config: AugmentConfig, part: Partition, quarantine: Quarantine) -> PartResult:
        from pipeline.stages.index import keyframe_rows

        text = load_text(ctx, part.id)
        tokens = [r["sample_token"] for r in keyframe_rows(ctx, part.id)]
        lines, skipped, counts = [], Counter(), Counter()
        for token in tokens:
            views = caption_views(text.get(token, []))
            if not views:
                counts["keyframes_without_captions"] += 1
                continue
            examples, why = masked_examples(token, views, config)
            skipped.update(why)
            counts["keyframes_with_captions"] += 1
            counts["keyframes_complete"] += len(examples) == 7
            counts["examples"] += len(examples)
            lines.append({"sample_token": token, "masked": examples})
        path = ctx.stage_dir(self.name) / f"{part.id}.jsonl"
        atomic_write_jsonl(path, lines, ensure_ascii=False)
        rel, entry = output_entry(ctx.stage_dir(self.name), path)
        result = {"in": len(tokens), "out": counts["examples"], **{k: counts[k] for k in (
            "examples", "keyframes_with_captions", "keyframes_without_captions", "keyframes_complete")},
                  **{f"skipped_{r}": skipped[r] for r in SKIP_REASONS}}
        return PartResult(counts=result, outputs={rel: entry})

    def finalize(self, ctx: BuildContext, config: AugmentConfig, results: dict[str, dict[str, Any]]) -> dict[str, Any]:
        total: Counter = Counter()
        for m in results.values():
            total.update({k: v for k, v in m["counts"].items() if isinstance(v, int)})
        report = {"split": ctx.split, "keyframes": total["in"], "examples": total["examples"],
                  "keyframes_with_captions": total["keyframes_with_captions"],
                  "keyframes_without_captions": total["keyframes_without_captions"],
                  "keyframes_complete": total["keyframes_complete"],
                  "skipped": {r: total[f"skipped_{r}"] for r in SKIP_REASONS},
                  "options": config.to_dict()}
        log.info("augment %s: %d examples from %d captioned keyframes (%d x 7 = %d if all complete)", ctx.split,
                 report["examples"], report["keyframes_with_captions"], report["keyframes_with_captions"],
                 7 * report["keyframes_with_captions"])
        atomic_write_json(ctx.stage_dir(self.name) / "report.json", report)
        return report


def load_masked(ctx: BuildContext, partition_id: str) -> dict[str, list[dict[str, Any]]]:
    """{sample_token: [examples in MASKED_CAM order -1, 0..5 (those that were well defined)]}."""
    path = ctx.stage_dir("augment") / f"{partition_id}.jsonl"
    out: dict[str, list[dict[str, Any]]] = {}
    if not path.exists():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        if line:
            row = json.loads(line)
            out[row["sample_token"]] = row["masked"]
    return out
