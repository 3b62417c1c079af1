"""A real dask cluster on 127.0.0.1: `dask scheduler` and `dask worker` processes (no nanny, so a kill -9 is a
lost worker, not a restart)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RealCluster:
    def __init__(self, tmp: Path, n_workers: int = 2, env: dict | None = None) -> None:
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.logs = tmp
        dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
        self.scheduler = subprocess.Popen(
            dask + ["--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard"],
            stdout=open(tmp / "scheduler.log", "wb"), stderr=subprocess.STDOUT)
        self.workers: list[subprocess.Popen] = []
        wenv = {**os.environ, **(env or {})}
        for i in range(n_workers):
            self.workers.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", self.address, "--nthreads", "1",
                 "--no-nanny", "--no-dashboard", "--name", f"w{i}"],
                stdout=open(tmp / f"worker{i}.log", "wb"), stderr=subprocess.STDOUT, env=wenv))
        self.wait(n_workers)

    def wait(self, n: int, timeout: float = 60) -> None:
        from distributed import Client

        deadline = time.time() + timeout
        while True:
            try:
                with Client(self.address, timeout="5s") as c:
                    c.wait_for_workers(n, timeout=max(1, deadline - time.time()))
                    return
            except (OSError, TimeoutError):
                if time.time() > deadline:
                    raise RuntimeError(f"cluster did not start; logs in {self.logs}")
                time.sleep(0.5)

    def close(self) -> None:
        for p in self.workers + [self.scheduler]:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.workers + [self.scheduler]:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.fixture
def real_cluster(tmp_path):
    made: list[RealCluster] = []

    def start(n_workers: int = 2, env: dict | None = None) -> RealCluster:
        c = RealCluster(tmp_path, n_workers, env)
        made.append(c)
        return c

    yield start
    for c in made:
        c.close()


def shard_digests(split_dir: Path) -> dict[str, list[tuple[str, str]]]:
    """{shard set: [(url, sha256)]} from each set's index.json, plus a check that the files hash to it."""
    from pipeline.files import sha256_file

    out = {}
    for name in ("keyframes", "sweeps"):
        index = split_dir / name / "index.json"
        if index.exists():
            entries = json.loads(index.read_text())["shardlist"]
            out[name] = [(e["url"], e["sha256"]) for e in entries]
            for url, sha in out[name]:
                assert sha256_file(split_dir / name / url) == sha, url
    assert out, f"no shard sets under {split_dir}"
    return out
