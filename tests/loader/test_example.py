"""examples/train_ddp.py end to end: two ranks (one plain and preempted + resumed, one on a torch
DataLoader with 2 workers), every sample once per epoch."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from collections import Counter
from pathlib import Path

from tests.loader.shardsets import all_tokens

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "train_ddp.py"


def run(*args: str) -> None:
    """As a script, the way a user starts it."""
    out = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr


def run_in_process(*args: str) -> None:
    """The same main() without a new interpreter (saves a cold torch import per run)."""
    spec = importlib.util.spec_from_file_location("train_ddp", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(list(args)) == 0


def test_two_ranks_with_a_preempted_resumed_rank(shard_dir, tmp_path):
    log = tmp_path / "keys.txt"
    common = [str(shard_dir), "--world-size", "2", "--epochs", "2", "--batch-size", "4", "--seed", "3",
              "--log-keys", str(log)]
    state0 = str(tmp_path / "rank0.json")
    run(*common, "--rank", "0", "--no-torch", "--state", state0, "--stop-after", "2")
    run_in_process(*common, "--rank", "0", "--no-torch", "--state", state0, "--resume")
    run_in_process(*common, "--rank", "1", "--num-workers", "2", "--state", str(tmp_path / "rank1.json"))
    rows = [line.split() for line in log.read_text().splitlines()]
    for epoch in ("0", "1"):
        got = [k for e, k, padded in rows if e == epoch and padded == "0"]
        assert Counter(got) == Counter(all_tokens()), epoch
        assert sum(1 for e, *_ in rows if e == epoch) == 46   # 23 per rank, no padding needed
    order = {e: [k for ee, k, _ in rows if ee == e] for e in ("0", "1")}
    assert order["0"] != order["1"]
