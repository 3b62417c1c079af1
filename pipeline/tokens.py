"""Token statistics of assembled conversations with a LOCAL tokenizer (never a hub download).

A conversation is rendered with the InternVL2 `internlm2-chat` template; each `<image>` becomes
`<img>` + N x `<IMG_CONTEXT>` + `</img>` with N = 2,025 (HERMES++, 180x180 BEV / 4) or 2,500 (v1).
`<IMG_CONTEXT>` is one added special token of the InternVL tokenizer, so the count is
tokens(text with `<img></img>`) + N per image (exact when IMG_CONTEXT is a single token, which
`count_tokens(..., expand=True)` lets a test check). Lengths are compared with the max lengths
4,096 (v1) / 8,192 (HERMES++).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

from pipeline.errors import PipelineError
from pipeline.runner import BuildContext

log = logging.getLogger(__name__)

IMAGE_TOKENS: dict[str, int] = {"hermes_pp": 2025, "hermes_v1": 2500}
MAX_LENGTHS: tuple[int, ...] = (4096, 8192)
#: which conversations to count: stage 3 joint, stage 2-2 refine, stage 2-1 masked captions
RECIPES: tuple[str, ...] = ("stage3", "refine", "caption")
IMG_START, IMG_END, IMG_CONTEXT = "<img>", "</img>", "<IMG_CONTEXT>"
#: InternVL2's default system message of the internlm2-chat template.
INTERNVL_SYSTEM = ("你是由上海人工智能实验室联合商汤科技开发的书生多模态大模型，英文名叫InternVL, "
                   "是一个有用无害的人工智能助手。")


def load_tokenizer(path: Path | str) -> Any:
    """AutoTokenizer from a local folder only (local_files_only=True); a PipelineError if unusable."""
    from transformers import AutoTokenizer

    path = Path(path)
    if not path.is_dir():
        raise PipelineError(f"tokenizer folder not found: {path} (pass a local folder; nothing is downloaded)")
    try:
        return AutoTokenizer.from_pretrained(str(path), local_files_only=True)
    except (OSError, ValueError) as err:
        raise PipelineError(f"cannot load a tokenizer from {path}: {err}") from None


def render_chat(conversation: Sequence[dict[str, str]], system: str | None = INTERNVL_SYSTEM) -> str:
    """The internlm2-chat template: <|im_start|>{role}\\n{text}<|im_end|>\\n per turn."""
    parts = [f"<|im_start|>system\n{system}<|im_end|>\n"] if system else []
    for turn in conversation:
        role = {"human": "user", "gpt": "assistant"}.get(turn["from"])
        if role is None:
            raise ValueError(f"unknown turn role {turn['from']!r}")
        parts.append(f"<|im_start|>{role}\n{turn['value']}<|im_end|>\n")
    return "".join(parts)


def count_tokens(tokenizer: Any, conversation: Sequence[dict[str, str]], *, image_tokens: int = 2025,
                 system: str | None = INTERNVL_SYSTEM, expand: bool = False) -> int:
    """Tokens of one conversation including the image placeholder expansion."""
    text = render_chat(conversation, system)
    n_images = text.count("<image>")
    if expand:
        text = text.replace("<image>", IMG_START + IMG_CONTEXT * image_tokens + IMG_END)
        return len(tokenizer(text, add_special_tokens=True)["input_ids"])
    text = text.replace("<image>", IMG_START + IMG_END)
    return len(tokenizer(text, add_special_tokens=True)["input_ids"]) + n_images * image_tokens


def length_stats(lengths: Sequence[int], max_lengths: Sequence[int] = MAX_LENGTHS) -> dict[str, Any]:
    """Distribution (min/mean/percentiles/max) and how many exceed each max length."""
    if not lengths:
        return {"n": 0, "exceed": {str(m): 0 for m in max_lengths}}
    a = np.asarray(lengths, dtype=np.int64)
    pct = {f"p{q}": int(np.percentile(a, q, method="nearest")) for q in (50, 90, 99)}
    return {"n": int(a.size), "min": int(a.min()), "mean": round(float(a.mean()), 2), **pct, "max": int(a.max()),
            "exceed": {str(m): int((a > m).sum()) for m in max_lengths}}


def token_report(tokenizer: Any, conversations: Iterable[Sequence[dict[str, str]]], *, image_tokens: int = 2025,
                 max_lengths: Sequence[int] = MAX_LENGTHS, system: str | None = INTERNVL_SYSTEM) -> dict[str, Any]:
    lengths = [count_tokens(tokenizer, c, image_tokens=image_tokens, system=system) for c in conversations]
    report = {"image_tokens": image_tokens, **length_stats(lengths, max_lengths)}
    log.info("tokens: %s", report)
    return report


def conversations(ctx: BuildContext, recipe: str, seed: int) -> Iterator[list[dict[str, str]]]:
    from pipeline.conversation import assemble_conversation, caption_example, keyframe_seed, refine_conversation
    from pipeline.stages.augment import load_masked
    from pipeline.stages.text import load_text

    for pid in partition_ids(ctx, recipe):
        if recipe == "caption":
            for token, examples in sorted(load_masked(ctx, pid).items()):
                for ex in examples:
                    yield caption_example(ex, keyframe_seed(seed, f"{token}:{ex['masked_cam']}"))
            continue
        for token, records in sorted(load_text(ctx, pid).items()):
            fn = assemble_conversation if recipe == "stage3" else refine_conversation
            yield fn(records, seed=keyframe_seed(seed, token))


def partition_ids(ctx: BuildContext, recipe: str) -> list[str]:
    if recipe == "caption":
        base = ctx.stage_dir("augment")
        ids = {p.stem for p in base.glob("*.jsonl")}
    else:
        base = ctx.stage_dir("text")
        ids = {p.stem for p in base.glob("*/*.jsonl") if not p.stem.startswith("_")}
    if not base.is_dir():
        raise PipelineError(f"{base} not found: build the split first (pipeline build ... --out {ctx.out_path.parent})")
    return sorted(ids)


def build_token_stats(ctx: BuildContext, tokenizer_path: Path | str, *, image_tokens: int = 2025,
                      seed: int = 0) -> dict[str, Any]:
    """Token statistics of a built split's stage-3 conversations, with the lengths (for the data card)."""
    tokenizer = load_tokenizer(tokenizer_path)
    lengths = [count_tokens(tokenizer, c, image_tokens=image_tokens) for c in conversations(ctx, "stage3", seed)]
    return {"image_tokens": image_tokens, "recipe": "stage3", "seed": seed, **length_stats(lengths),
            "lengths": lengths}
