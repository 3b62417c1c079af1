"""Build outputs for people and tools: data cards, croissant.json, plots and build.json.

`write_build_outputs(ctx, config, summaries)` is called by the driver at the end of a build. It
reads everything from disk (stage manifests, quarantine logs, index tables, each shard set's
index.json and shards, the text report) and writes, per shard set present:
`OUT/<split>/<set>/README.md`, `croissant.json` and the histogram PNGs; then
`OUT/<split>/build.json`. A set the shards stage did not write gets no card (logged).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any, Iterable

from pipeline.files import atomic_write_bytes, atomic_write_json

log = logging.getLogger(__name__)

SHARD_SETS: tuple[str, ...] = ("keyframes", "sweeps")


def _sources_used(ctx: Any, config: Any, stats: dict[str, Any]) -> list[str]:
    used = ["nuscenes"]
    text_root = Path(ctx.text) if ctx.text else None
    for name in config.text.sources:
        if name in (stats.get("text") or {}) or (text_root is not None and (text_root / name).exists()):
            used.append(name)
    return used


def write_plots(set_dir: Path, stats: dict[str, Any]) -> dict[str, str]:
    """Histogram PNGs next to the card; returns {plot name: file name}."""
    from pipeline.cards.plots import bar_png, histogram_png

    out: dict[str, str] = {}
    sh = stats["shards"]
    if sh["points_values"]:
        histogram_png(sh["points_values"], set_dir / "points_per_frame.png",
                      title=f"{stats['set']}: LiDAR points per frame (frame 0)", xlabel="points after ROI + ego removal")
        out["points_per_frame"] = "points_per_frame.png"
    if sh["member_bytes"]:
        names = list(sh["member_bytes"])
        bar_png(names, [sh["member_bytes"][n]["mean"] for n in names],
                set_dir / "member_bytes.png", title=f"{stats['set']}: mean bytes per sample, by member")
        out["member_bytes"] = "member_bytes.png"
    tokens = stats.get("tokens") or {}
    if tokens.get("lengths"):
        histogram_png(tokens["lengths"], set_dir / "token_lengths.png", title="tokens per conversation",
                      xlabel="tokens (with the image placeholder expansion)")
        out["token_lengths"] = "token_lengths.png"
    return out


def write_set_outputs(ctx: Any, config: Any, set_name: str, manifests: dict[str, dict[str, Any]],
                      tokenizer_stats: dict[str, Any] | None, git_commit: str | None) -> dict[str, Any]:
    """Card, croissant.json and plots of one shard set; returns their paths."""
    import pipeline
    from pipeline.cards.card import render_card
    from pipeline.cards.croissant import croissant
    from pipeline.cards.stats import measure

    split_dir = Path(ctx.out)
    set_dir = split_dir / set_name
    stats = measure(split_dir, set_name, manifests, tokenizer_stats if set_name == "keyframes" else None)
    plots = write_plots(set_dir, stats)
    text = render_card(stats, config=config, manifests=manifests, nuscenes_version=ctx.version,
                       sources=_sources_used(ctx, config, stats), package_version=pipeline.__version__,
                       git_commit=git_commit, plots=plots)
    card_path = set_dir / "README.md"
    atomic_write_bytes(card_path, text.encode())
    index = json.loads((set_dir / "index.json").read_text())
    doc = croissant(set_dir, index, stats, version=f"{pipeline.__version__}+{config.config_hash()}")
    cr_path = set_dir / "croissant.json"
    atomic_write_json(cr_path, doc)
    log.info("wrote the %s card, croissant.json and %d plots in %s", set_name, len(plots), set_dir)
    rel = lambda p: str(Path(p).relative_to(split_dir))  # noqa: E731
    return {"index": rel(set_dir / "index.json"), "card": rel(card_path), "croissant": rel(cr_path),
            "plots": [rel(set_dir / p) for p in plots.values()]}


def write_build_outputs(ctx: Any, config: Any, summaries: Iterable[Any],
                        tokenizer_stats: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write build.json and, per shard set present, its card, croissant.json and plots.

    Returns {"build_json": path, "sets": {set: {"index", "card", "croissant", "plots"}}} with
    paths relative to OUT/<split> (build_json absolute).
    """
    from pipeline.cards.buildinfo import git_info, read_manifests, write_build_json

    split_dir = Path(ctx.out)
    manifests = read_manifests(split_dir)
    commit = git_info()["commit"]
    sets: dict[str, Any] = {}
    for set_name in SHARD_SETS:
        if not (split_dir / set_name / "index.json").exists():
            log.info("no %s shard set in %s: no card for it", set_name, split_dir)
            continue
        sets[set_name] = write_set_outputs(ctx, config, set_name, manifests, tokenizer_stats, commit)
    path = write_build_json(ctx, config, list(summaries), outputs=sets)
    return {"build_json": str(path), "sets": sets}


__all__ = ["write_build_outputs", "write_set_outputs", "write_plots"]
