"""Streaming whole shards from a real `python -m http.server` (no Range support) on 127.0.0.1."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from pipeline.loader import ShardDataset
from tests.loader.shardsets import all_tokens


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def http_url(shard_dir: Path):
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1",
                             "--directory", str(shard_dir)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}/"
    try:
        for _ in range(100):                     # bounded wait for the server to listen
            try:
                urllib.request.urlopen(url + "index.json", timeout=2).close()
                break
            except OSError:
                if proc.poll() is not None:
                    pytest.fail("http.server exited")
                time.sleep(0.1)
        else:
            pytest.fail("http.server did not start")
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_http_index_gives_the_same_samples_as_local_files(shard_dir, http_url):
    remote = list(ShardDataset(http_url + "index.json", recipe="joint", conversation=False, shuffle=True, seed=1,
                               rank=1, world_size=3))
    local = list(ShardDataset(shard_dir, recipe="joint", conversation=False, shuffle=True, seed=1, rank=1,
                              world_size=3))
    assert [s["__key__"] for s in remote] == [s["__key__"] for s in local] and len(local) == 16
    assert remote[0]["__shard__"] == local[0]["__shard__"]
    for a, b in zip(remote, local):
        assert np.array_equal(a["images"], b["images"])
        assert np.array_equal(a["frames"][3]["points"], b["frames"][3]["points"])


def test_http_directory_and_explicit_urls(shard_dir, http_url):
    assert [s["__key__"] for s in ShardDataset(http_url, recipe="raw")] == all_tokens()
    urls = [http_url + p.name for p in sorted(shard_dir.glob("*.tar"))][:2]
    assert [s["__key__"] for s in ShardDataset(urls, recipe="raw")] == all_tokens()[:14]


def test_fsspec_urls(shard_dir):
    urls = [f"file://{p}" for p in sorted(shard_dir.glob("*.tar"))]
    assert [s["__key__"] for s in ShardDataset(urls, recipe="raw", counts=[3, 11, 5, 8, 4, 9, 6])] == all_tokens()
    ds = ShardDataset(f"file://{shard_dir}/index.json", recipe="raw", rank=0, world_size=2)
    assert ds.shardset.shards[0].url == f"file://{shard_dir}/keyframes-000000.tar"
    assert [s["__key__"] for s in ds] == all_tokens()[:23]
