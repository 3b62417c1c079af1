"""Re-runs: finished partitions are reused; a changed option re-runs exactly its stage and dependents."""

from __future__ import annotations

from pathlib import Path

from tests.cluster.conftest import shard_digests
from tests.conftest import run_build


def _ran(result) -> dict[str, int]:
    return {s.stage: s.partitions_run for s in result.summaries}


def test_rerun_reuses_everything_and_option_change_reruns_dependents(world, built, client, tmp_path):
    first = run_build(world, tmp_path, client)
    assert all(n > 0 for n in _ran(first).values())
    again = run_build(world, tmp_path, client)
    assert all(s.skipped for s in again.summaries), _ran(again)
    changed = run_build(world, tmp_path, client, overrides={"augment": {"stitch_separator": " | "}})
    ran = _ran(changed)
    assert {k for k, v in ran.items() if v > 0} == {"augment", "shards"}, ran
    back = run_build(world, tmp_path, client)
    assert shard_digests(Path(back.ctx.out)) == shard_digests(Path(built.ctx.out))


def test_two_builds_and_worker_counts_give_identical_shards(world, built, tmp_path):
    from distributed import Client, LocalCluster
    import logging

    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=":0", silence_logs=logging.WARNING) as lc, \
            Client(lc) as one:
        single = run_build(world, tmp_path, one)
    assert shard_digests(Path(single.ctx.out)) == shard_digests(Path(built.ctx.out))
