"""The stages of a build, in dependency order. Each module defines one `Stage` subclass."""

from __future__ import annotations

import importlib

from pipeline.runner import Stage

#: stage name -> "module:class"; order is a valid execution order.
REGISTRY: dict[str, str] = {
    "index": "pipeline.stages.index:IndexStage",
    "targets": "pipeline.stages.targets:TargetsStage",
    "poses": "pipeline.stages.poses:PosesStage",
    "text": "pipeline.stages.text:TextStage",
    "augment": "pipeline.stages.augment:AugmentStage",
    "shards": "pipeline.stages.shards:ShardsStage",
}
ORDER: tuple[str, ...] = tuple(REGISTRY)


def get_stage(name: str) -> Stage:
    try:
        module, cls = REGISTRY[name].split(":")
    except KeyError:
        raise KeyError(f"unknown stage {name!r}; known: {', '.join(REGISTRY)}") from None
    return getattr(importlib.import_module(module), cls)()


def available() -> list[str]:
    """Stages whose module exists in this installation (so partial builds work while developing)."""
    out = []
    for name, target in REGISTRY.items():
        try:
            importlib.import_module(target.split(":")[0])
        except ModuleNotFoundError:
            continue
        out.append(name)
    return out
