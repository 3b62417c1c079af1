"""Shared helpers for the bad-input tests on corrupted copies of the synthetic world.

`clean_index` is the index-only build of the session `world` (the reference the corrupted builds are
compared to); `corrupted(name, **kwargs)` makes a fresh corrupted copy of the world in tmp and returns
(world dict for `run_build`, the corruption's description).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import pyarrow.parquet as pq
import pytest

from pipeline.errors import QuarantineRecord, read_quarantine
from tests.conftest import run_build

STRICT = {"run": {"on_error": "strict"}}


def world_folder(world: dict) -> Path:
    """The folder holding nuscenes/ and text/ of a generated world."""
    return Path(world["dataroot"]).parent


def copy_of(world: dict, dst: Path) -> dict:
    """A corruptible copy of `world` (tables copied, blobs hard-linked) as a world dict."""
    from pipeline.synthetic import corrupt

    corrupt.copy_world(world_folder(world), dst)
    return {**world, "dataroot": dst / "nuscenes", "text": dst / "text"}


def split_dir(result: Any) -> Path:
    return Path(result.ctx.out)


def keyframe_rows(out_split: Path) -> list[dict[str, Any]]:
    return pq.read_table(out_split / "index" / "keyframes.parquet").to_pylist()


def sweep_tokens(out_split: Path) -> set[str]:
    return set(pq.read_table(out_split / "index" / "sweeps.parquet", columns=["sd_token"]).column(0).to_pylist())


def quarantine_records(out_split: Path, stage: str = "index") -> list[QuarantineRecord]:
    return read_quarantine(sorted((out_split / stage / "_quarantine").glob("*.jsonl")))


def stage_summary(result: Any, stage: str = "index") -> Any:
    return next(s for s in result.summaries if s.stage == stage)


def stage_manifest(out_split: Path, stage: str = "index") -> dict[str, Any]:
    return json.loads((out_split / stage / "_manifest.json").read_text())


def without_frame_idx(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows minus `frame_idx` (renumbered 0..n-1 per scene after a keyframe is set aside)."""
    return [{k: v for k, v in r.items() if k != "frame_idx"} for r in rows]


@pytest.fixture(scope="session")
def clean_index(world: dict, client, tmp_path_factory: pytest.TempPathFactory) -> Any:
    """Index-only build of the uncorrupted world (the reference)."""
    return run_build(world, tmp_path_factory.mktemp("clean_index"), client, stages=["index"])


@pytest.fixture
def corrupted(world: dict, tmp_path: Path) -> Callable[..., tuple[dict, dict]]:
    """`corrupted(name, **kwargs) -> (world dict, info)`: a fresh copy with one `pipeline.synthetic.corrupt`
    corruption applied (name = a key of `corrupt.CORRUPTIONS`, or a callable taking the copy's folder)."""
    from pipeline.synthetic import corrupt

    def make(name: str | Callable[..., dict], **kwargs: Any) -> tuple[dict, dict]:
        w = copy_of(world, tmp_path / "world")
        fn = corrupt.CORRUPTIONS[name] if isinstance(name, str) else name
        return w, fn(world_folder(w), **kwargs)

    return make
