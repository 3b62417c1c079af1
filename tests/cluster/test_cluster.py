"""Cluster mode and fault tolerance with real processes (issue #6)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.cluster.conftest import shard_digests
from tests.conftest import run_build

pytestmark = pytest.mark.cluster


def _build_cmd(world: dict, out: Path, scheduler: str) -> list[str]:
    return [sys.executable, "-m", "pipeline", "build", "--split", "mini_train", "--nuscenes", str(world["dataroot"]),
            "--version", world["version"], "--text", str(world["text"]), "--out", str(out), "--scheduler", scheduler,
            "--no-progress"]


def test_scheduler_build_equals_localcluster_build(world, built, real_cluster, tmp_path):
    cluster = real_cluster(2)
    proc = subprocess.run(_build_cmd(world, tmp_path / "out", cluster.address), capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert shard_digests(tmp_path / "out" / "mini_train") == shard_digests(Path(built.ctx.out))


def test_worker_killed_mid_task_build_completes_identically(world, built, real_cluster, tmp_path):
    from distributed import Client

    cluster = real_cluster(2, env={"PIPELINE_FAULT_DELAY": "targets:2,shards:1"})
    client = Client(cluster.address)
    result: dict = {}

    def run() -> None:
        try:
            result["build"] = run_build(world, tmp_path / "out", client)
        except BaseException as err:  # surfaced by the assertion below
            result["error"] = err

    pids = client.run(os.getpid)  # {worker address: pid}
    thread = threading.Thread(target=run)
    thread.start()
    killed = None
    deadline = time.time() + 120
    while killed is None and time.time() < deadline and thread.is_alive():
        for addr, keys in client.processing().items():
            if any(str(k).startswith("targets-") for k in keys):
                pid = pids[addr]
                os.kill(pid, signal.SIGKILL)
                killed = (addr, sorted(map(str, keys)))
                break
        time.sleep(0.05)
    thread.join(timeout=600)
    client.close()
    assert killed is not None, "never saw a targets task running to kill its worker"
    assert "error" not in result, result.get("error")
    assert sum(1 for w in cluster.workers if w.poll() is None) == 1
    assert shard_digests(tmp_path / "out" / "mini_train") == shard_digests(Path(built.ctx.out))
    final = {p.name for p in (tmp_path / "out" / "mini_train" / "keyframes").iterdir()}
    assert not any(n.endswith(".tmp") and not n.startswith(".") for n in final)


def test_driver_killed_then_rerun_resumes_identically(world, built, real_cluster, tmp_path):
    cluster = real_cluster(2, env={"PIPELINE_FAULT_DELAY": "poses:1.5"})
    out = tmp_path / "out"
    driver = subprocess.Popen(_build_cmd(world, out, cluster.address), stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    targets_done = out / "mini_train" / "targets" / "_manifest.json"
    deadline = time.time() + 300
    while not targets_done.exists() and time.time() < deadline and driver.poll() is None:
        time.sleep(0.1)
    assert targets_done.exists() and driver.poll() is None, "driver finished before it could be killed"
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    assert not (out / "mini_train" / "build_summary.json").exists()
    proc = subprocess.run(_build_cmd(world, out, cluster.address), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "mini_train" / "build_summary.json").read_text())
    by_stage = {s["stage"]: s for s in summary["stages"]}
    assert by_stage["index"]["skipped"] and by_stage["targets"]["skipped"]
    assert by_stage["targets"]["partitions_reused"] >= 1 and by_stage["targets"]["partitions_run"] == 0
    assert "reused" in proc.stdout
    assert shard_digests(out / "mini_train") == shard_digests(Path(built.ctx.out))
