"""Loader measurements: recipe throughput in one process vs the JPEG decode bound, DataLoader scaling,
loader-worker memory over an epoch, and reduced-size (DCT-scaled) JPEG decoding.

The decode bound decodes the same six JPEGs per keyframe with `cv2.imdecode` in a tight loop (bytes
already in memory): no loader can deliver decoded images faster than that in one process.
"""

from __future__ import annotations

import dataclasses
import logging
import tarfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipeline.bench.measure import RssSampler, ratio
from pipeline.errors import PipelineError
from pipeline.loader.recipes import RecipeOptions

log = logging.getLogger(__name__)

JPEG_MEMBERS = ("cam_front.jpg", "cam_front_right.jpg", "cam_front_left.jpg", "cam_back.jpg",
                "cam_back_left.jpg", "cam_back_right.jpg")


def keyframe_jpegs(set_dir: Path, limit: int | None = None) -> list[list[bytes]]:
    """The six JPEGs of each keyframe in the shard set (in memory), up to `limit` keyframes."""
    out: dict[str, dict[str, bytes]] = {}
    for tar_path in sorted(set_dir.glob("*.tar")):
        with tarfile.open(tar_path) as tar:
            for m in tar:
                key, _, member = m.name.partition(".")
                if member in JPEG_MEMBERS:
                    out.setdefault(key, {})[member] = tar.extractfile(m).read()  # type: ignore[union-attr]
        if limit and len(out) >= limit:
            break
    samples = [[d[m] for m in JPEG_MEMBERS] for d in out.values() if len(d) == len(JPEG_MEMBERS)]
    return samples[:limit] if limit else samples


def decode_bound(samples: list[list[bytes]], flag: int | None = None, resize_half: bool = False) -> dict[str, Any]:
    """Keyframes/s decoding the six JPEGs of every sample (optionally `flag`, or full + resize to half)."""
    import cv2

    flag = cv2.IMREAD_COLOR if flag is None else flag
    t0, c0 = time.perf_counter(), time.process_time()
    shape = None
    for jpegs in samples:
        for data in jpegs:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
            if resize_half:
                img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)
            shape = img.shape
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = len(samples)
    return {"keyframes": n, "wall_s": round(wall, 4), "cpu_s": round(cpu, 4),
            "keyframes_per_s": round(n / wall, 2) if wall else None, "image_shape": list(shape or ())}


def _dataset(build_dir: Path, split: str, recipe: str, **kwargs: Any) -> Any:
    from pipeline.loader import ShardDataset

    return ShardDataset(str(build_dir), recipe=recipe, split=split, **kwargs)


def recipe_options(build_dir: Path, split: str, recipe: str) -> dict[str, Any]:
    """Options the recipe can run with here: conversation assembly when that module is present."""
    ds = _dataset(build_dir, split, recipe)
    try:
        next(iter(ds))
        return {}
    except StopIteration:
        return {}
    except (PipelineError, ImportError) as err:
        log.warning("recipe %s without conversation assembly: %s", recipe, err)
        return {"conversation": False}


def in_process(build_dir: Path, split: str, recipe: str, **extra: Any) -> dict[str, Any]:
    """One full epoch of `recipe` iterated in this process (what one DataLoader worker does)."""
    opts = {**recipe_options(build_dir, split, recipe), **extra}
    ds = _dataset(build_dir, split, recipe, **opts)
    t0, c0 = time.perf_counter(), time.process_time()
    n, keys = 0, set()
    for sample in ds:
        n += 1
        keys.add(sample["__key__"])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"recipe": recipe, "options": opts, "samples": n, "keyframes": len(keys), "wall_s": round(wall, 4),
            "cpu_s": round(cpu, 4), "samples_per_s": round(n / wall, 2) if wall else None,
            "keyframes_per_s": round(len(keys) / wall, 2) if wall else None}


def dataloader_epoch(build_dir: Path, split: str, recipe: str, workers: int, batch_size: int = 1) -> dict[str, Any]:
    """One epoch through `torch.utils.data.DataLoader` with `workers` worker processes; samples the
    workers' RSS every 50 ms."""
    from pipeline.loader.torch import make_loader

    opts = recipe_options(build_dir, split, recipe)
    ds = _dataset(build_dir, split, recipe, **opts)
    loader = make_loader(ds, batch_size=batch_size, num_workers=workers, as_torch=True)
    n = 0
    with RssSampler(interval=0.05) as rss:
        t0 = time.perf_counter()
        for batch in loader:
            n += len(batch["__key__"])
        wall = time.perf_counter() - t0
    return {"recipe": recipe, "workers": workers, "samples": n, "wall_s": round(wall, 4),
            "samples_per_s": round(n / wall, 2) if wall else None, "worker_rss": rss.summary()}


def reduced_decode(samples: list[list[bytes]]) -> dict[str, Any]:
    """DCT-scaled decode (`IMREAD_REDUCED_COLOR_2`) vs full decode + INTER_AREA resize to half size."""
    import cv2

    reduced = decode_bound(samples, flag=cv2.IMREAD_REDUCED_COLOR_2)
    resized = decode_bound(samples, resize_half=True)
    return {"reduced_color_2": reduced, "full_then_resize": resized,
            "speedup": ratio(reduced["keyframes_per_s"], resized["keyframes_per_s"])}


def median_run(fn: Callable[[], dict[str, Any]], n: int, key: str) -> dict[str, Any]:
    """Run `fn` n times; return the run with the median `key`, plus every run's value of `key`."""
    runs = [fn() for _ in range(max(1, n))]
    runs.sort(key=lambda r: r.get(key) or 0.0)
    chosen = dict(runs[(len(runs) - 1) // 2])
    chosen["runs"] = [r.get(key) for r in runs]
    return chosen


def loader_bench(build_dir: Path, split: str, recipes: tuple[str, ...] = ("joint", "align"),
                 dataloader_workers: tuple[int, ...] = (1, 2), repeat: int = 3) -> dict[str, Any]:
    """Every loader figure for one build (the keyframes set of `split`), medians over `repeat` runs."""
    build_dir = Path(build_dir)
    jpegs = keyframe_jpegs(build_dir / split / "keyframes")
    bound = median_run(lambda: decode_bound(jpegs), repeat, "keyframes_per_s")
    out: dict[str, Any] = {"decode_bound": bound, "recipes": {}, "dataloader": {}}
    for recipe in recipes:
        r = median_run(lambda: in_process(build_dir, split, recipe), repeat, "keyframes_per_s")
        r["vs_decode_bound"] = ratio(r["keyframes_per_s"], bound["keyframes_per_s"])
        out["recipes"][recipe] = r
    try:
        import torch  # noqa: F401
    except ImportError:
        out["dataloader"] = {"skipped": "torch not installed"}
    else:
        if not dataloader_workers:
            out["dataloader"] = {"skipped": "no DataLoader worker counts requested"}
        for recipe in recipes if dataloader_workers else ():
            runs = {str(w): median_run(lambda: dataloader_epoch(build_dir, split, recipe, w), repeat, "samples_per_s")
                    for w in dataloader_workers}
            if "1" in runs and "2" in runs:
                runs["speedup_2_vs_1"] = ratio(runs["2"]["samples_per_s"], runs["1"]["samples_per_s"])
            out["dataloader"][recipe] = runs
    red = [reduced_decode(jpegs) for _ in range(max(1, repeat))]
    red.sort(key=lambda r: r["speedup"] or 0.0)
    out["reduced_decode"] = red[(len(red) - 1) // 2]
    if "image_reduce" in {f.name for f in dataclasses.fields(RecipeOptions)}:
        r = median_run(lambda: in_process(build_dir, split, "joint", image_reduce=2), repeat, "keyframes_per_s")
        half = out["reduced_decode"]["full_then_resize"]["keyframes_per_s"]
        r["vs_full_decode_resize_bound"] = ratio(r["keyframes_per_s"], half)
        r["vs_full_size_joint"] = ratio(r["keyframes_per_s"], out["recipes"].get("joint", {}).get("keyframes_per_s"))
        out["reduced_decode"]["loader_joint_image_reduce_2"] = r
    return out
