"""A real torch DataLoader with worker processes: exact-once per epoch across ranks, set_epoch, resume."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter

import pytest

from pipeline.loader import ShardDataset
from tests.loader.shardsets import all_tokens

torch = pytest.importorskip("torch", reason="torch is optional; these tests need it")
from pipeline.loader.torch import TorchShardDataset, make_loader  # noqa: E402


def loader_keys(ds, num_workers: int, batch_size: int = 4) -> list[tuple[str, bool]]:
    out = []
    for batch in make_loader(ds, batch_size=batch_size, num_workers=num_workers):
        out += list(zip(batch["__key__"], batch["__padded__"].tolist()))
    return out


@pytest.mark.parametrize("world_size,num_workers", [(1, 1), (2, 2), (3, 2)])
def test_dataloader_workers_see_every_sample_once(shard_dir, world_size, num_workers):
    seen = []
    for rank in range(world_size):
        ds = TorchShardDataset(shard_dir, recipe="raw", shuffle=True, seed=5, rank=rank, world_size=world_size)
        ds.set_epoch(1)
        keys = loader_keys(ds, num_workers)
        assert len(keys) == -(-46 // world_size)
        seen += keys
    assert Counter(k for k, padded in seen if not padded) == Counter(all_tokens())


def test_set_epoch_reaches_new_workers(shard_dir):
    ds = ShardDataset(shard_dir, recipe="raw", shuffle=True, seed=2).as_torch()
    epochs = []
    for e in range(2):
        ds.set_epoch(e)
        epochs.append([k for k, _ in loader_keys(ds, 2)])
    assert sorted(epochs[0]) == sorted(epochs[1]) == sorted(all_tokens())
    assert epochs[0] != epochs[1]


def test_resume_from_a_state_saved_mid_epoch(shard_dir):
    kw = dict(recipe="raw", shuffle=True, seed=8, rank=0, world_size=2, shuffle_buffer=4)
    ds = TorchShardDataset(shard_dir, **kw)
    ds.set_epoch(5)
    head = []
    for step, batch in enumerate(make_loader(ds, batch_size=3, num_workers=2)):
        ds.observe(batch)
        head += batch["__key__"]
        if step == 2:
            break
    state = ds.state_dict()
    assert state["num_workers"] == 2 and sum(c[0] for c in state["consumed"].values()) == 9
    resumed = TorchShardDataset(shard_dir, **kw)
    resumed.load_state_dict(state)
    rest = [k for k, _ in loader_keys(resumed, 2, batch_size=3)]
    full = ShardDataset(shard_dir, epoch=5, **kw)
    expected = [s["__key__"] for w in range(2) for s in full.iter_worker(w, 2)]
    assert len(head) == 9 and len(head) + len(rest) == 23
    assert Counter(head + rest) == Counter(expected)


def test_loader_works_where_torch_cannot_be_imported(shard_dir):
    code = ("import sys; sys.modules['torch'] = None\n"   # makes `import torch` fail like a missing install
            "from pipeline.loader import ShardDataset, collate\n"
            f"ds = ShardDataset({str(shard_dir)!r}, recipe='joint', conversation=False, rank=1, world_size=2)\n"
            "b = collate(list(ds)[:2])\n"
            "print(len(list(ds)), b['images'].shape)\n"
            "try:\n    ds.as_torch()\nexcept ImportError:\n    print('no torch')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["23 (2, 6, 8, 16, 3)", "no torch"]


DIST_SCRIPT = """
import sys, torch.distributed as dist
from pipeline.loader import ShardDataset
rank, init, shard_dir, out = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
dist.init_process_group("gloo", init_method=init, rank=rank, world_size=2)
ds = ShardDataset(shard_dir, recipe="raw", shuffle=True, seed=1)
ds.set_epoch(2)
keys = [s["__key__"] + ("*" if s["__padded__"] else "") for s in ds]
open(out, "w").write(f"{ds.rank} {ds.world_size} " + " ".join(keys))
dist.barrier()
dist.destroy_process_group()
"""


def test_rank_and_world_size_come_from_torch_distributed(shard_dir, tmp_path):
    init = f"file://{tmp_path / 'rendezvous'}"
    outs = [tmp_path / f"rank{r}.txt" for r in range(2)]
    procs = [subprocess.Popen([sys.executable, "-c", DIST_SCRIPT, str(r), init, str(shard_dir), str(outs[r])],
                              stderr=subprocess.PIPE, text=True) for r in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    seen = []
    for r, path in enumerate(outs):
        rank, world, *keys = path.read_text().split()
        assert (int(rank), int(world)) == (r, 2) and len(keys) == 23
        seen += keys
    assert Counter(seen) == Counter(all_tokens())
