"""The shard tasks' per-process text cache: a hit while the jsonl files are unchanged, a miss once rewritten."""

from __future__ import annotations

from pathlib import Path

from pipeline.build import make_context
from pipeline.configs import BuildConfig
from pipeline.files import atomic_write_bytes
from pipeline.stages import shards


def test_text_cache_hits_until_a_source_file_is_rewritten(tmp_path: Path):
    ctx = make_context(BuildConfig(), split="mini_train", nuscenes=tmp_path / "nus", version="v1.0-mini",
                       text=None, out=tmp_path / "out")
    path = ctx.stage_dir("text") / "omnidrive" / "p0000.jsonl"
    atomic_write_bytes(path, b"first\n")
    calls: list[str] = []

    def load(c, pid):
        calls.append(path.read_text())
        return {"tok": [len(calls)]}

    first = shards._cached_text(ctx, "p0000", load)
    assert shards._cached_text(ctx, "p0000", load) is first and len(calls) == 1
    atomic_write_bytes(path, b"second\n")                      # a rebuilt partition: new inode
    again = shards._cached_text(ctx, "p0000", load)
    assert calls == ["first\n", "second\n"] and again == {"tok": [2]}
    other = ctx.stage_dir("text") / "drivelm" / "p0000.jsonl"   # a source appearing also invalidates
    atomic_write_bytes(other, b"x\n")
    shards._cached_text(ctx, "p0000", load)
    assert len(calls) == 3
    for i in range(shards._TEXT_CACHE_SIZE + 1):                  # bounded
        shards._cached_text(ctx, f"p{i + 1:04d}", load)
    assert len(shards._TEXT_CACHE) <= shards._TEXT_CACHE_SIZE
