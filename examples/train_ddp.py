#!/usr/bin/env python
"""A DDP-style training loop over hermes-shards with exact-once epochs and mid-epoch resume.

Run one process per rank (explicit --rank/--world-size; no torch.distributed init needed, so it
runs on a CPU box). Each rank sees an equal share of every epoch ("pad" remainder policy), the
shuffle changes per epoch through set_epoch, and --state saves the loader position so that a
restarted run yields exactly the samples the interrupted epoch had not delivered:

    python examples/train_ddp.py OUT/mini_train/keyframes --rank 0 --world-size 2 --num-workers 2 \
        --epochs 2 --state /tmp/r0.json --stop-after 3      # "preempted" after 3 steps
    python examples/train_ddp.py OUT/mini_train/keyframes --rank 0 --world-size 2 --num-workers 2 \
        --epochs 2 --state /tmp/r0.json --resume            # continues where it stopped

The model is a toy (a linear map from the frame-0 can_bus to the mean ray depth) so that the loop
does real work per batch; with torch it trains with SGD, without torch it keeps a running mean.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from pipeline.files import atomic_write_json
from pipeline.loader import ShardDataset, collate

log = logging.getLogger("train_ddp")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("source", help="build dir, shard-set dir, index.json or its URL")
    p.add_argument("--recipe", default="joint")
    p.add_argument("--split", default=None)
    p.add_argument("--rank", type=int, default=0)
    p.add_argument("--world-size", type=int, default=1)
    p.add_argument("--num-workers", type=int, default=0, help="DataLoader workers (torch only)")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--epochs", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--state", type=Path, default=None, help="where the loader/trainer state is saved")
    p.add_argument("--resume", action="store_true", help="continue from --state")
    p.add_argument("--save-every", type=int, default=10, help="steps between state saves")
    p.add_argument("--stop-after", type=int, default=None, help="stop (as if preempted) after N steps")
    p.add_argument("--log-keys", type=Path, default=None, help="append '<epoch> <key> <padded>' per sample")
    p.add_argument("--no-torch", action="store_true", help="plain iteration even when torch is installed")
    return p.parse_args(argv)


def batches(ds: ShardDataset, args: argparse.Namespace, use_torch: bool) -> Iterator[dict[str, Any]]:
    if use_torch:
        from pipeline.loader.torch import make_loader

        yield from make_loader(ds, batch_size=args.batch_size, num_workers=args.num_workers)
        return
    buf: list[dict[str, Any]] = []
    for sample in ds:
        buf.append(sample)
        if len(buf) == args.batch_size:
            yield collate(buf)
            buf = []
    if buf:
        yield collate(buf)


class ToyModel:
    """mean ray depth of frame 0 ~ w . can_bus[frame 0] + b."""

    def __init__(self, use_torch: bool, seed: int) -> None:
        self.use_torch = use_torch
        if use_torch:
            import torch

            torch.manual_seed(seed)
            self.net = torch.nn.Linear(18, 1)
            self.opt = torch.optim.SGD(self.net.parameters(), lr=1e-4)
        self.mean, self.n = 0.0, 0

    def step(self, batch: dict[str, Any]) -> float:
        fr = batch["frames"][0]
        depth = np.add.reduceat(fr["ray_depth"], fr["offsets"][:-1]) / np.maximum(np.diff(fr["offsets"]), 1)
        if not self.use_torch:
            self.n += len(depth)
            self.mean += float((depth - self.mean).sum()) / self.n
            return float(np.mean((depth - self.mean) ** 2))
        import torch

        x = torch.as_tensor(np.asarray(fr["can_bus"], np.float32))
        y = torch.as_tensor(depth.astype(np.float32))[:, None]
        loss = torch.nn.functional.mse_loss(self.net(x), y)
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        return float(loss.detach())


def save(path: Path | None, ds: ShardDataset, step: int) -> None:
    if path is not None:
        atomic_write_json(path, {"step": step, "loader": ds.state_dict()})


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format=f"[rank {args.rank}] %(message)s")
    use_torch = not args.no_torch and _has_torch()
    ds = ShardDataset(args.source, recipe=args.recipe, split=args.split, shuffle=True, seed=args.seed,
                      rank=args.rank, world_size=args.world_size, remainder="pad")
    if use_torch:
        ds = ds.as_torch()
    step, start_epoch = 0, 0
    if args.resume and args.state is not None and args.state.exists():
        state = json.loads(args.state.read_text())
        ds.load_state_dict(state["loader"])
        step, start_epoch = int(state["step"]), int(state["loader"]["epoch"])
        log.info("resumed at step %d, epoch %d, consumed %s", step, start_epoch, state["loader"]["consumed"])
    model = ToyModel(use_torch, args.seed)
    keys = open(args.log_keys, "a") if args.log_keys else None
    try:
        for epoch in range(start_epoch, args.epochs):
            ds.set_epoch(epoch)
            seen = 0
            for batch in batches(ds, args, use_torch):
                ds.observe(batch)
                loss = model.step(batch)
                step += 1
                seen += batch["batch_size"]
                if keys:
                    keys.writelines(f"{epoch} {k} {int(p)}\n" for k, p in zip(batch["__key__"], batch["__padded__"]))
                    keys.flush()
                if step % args.save_every == 0:
                    save(args.state, ds, step)
                if args.stop_after is not None and step >= args.stop_after:
                    save(args.state, ds, step)
                    log.info("stopping after step %d (epoch %d, loss %.4f)", step, epoch, loss)
                    return 0
            log.info("epoch %d: %d samples on this rank (of %d per rank), step %d", epoch, seen,
                     ds.num_samples(), step)
            save(args.state, ds, step)
    finally:
        if keys:
            keys.close()
    return 0


def _has_torch() -> bool:
    import importlib.util

    return importlib.util.find_spec("torch") is not None


if __name__ == "__main__":
    sys.exit(main())
