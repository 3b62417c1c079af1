"""Batch recipe samples: fixed-size arrays are stacked, variable-size point sets are concatenated
with offsets (default) or padded with a mask.

`collate(samples)` -> dict with the same keys as a sample:
- arrays of equal shape -> stacked (B, ...); numbers/bools -> (B,) arrays; strings and other
  values (conversation, cams, __key__) -> lists;
- `frames` -> a list of per-slot dicts, each collated the same way, where the variable-size keys
  `points`, `ray_dir`, `ray_depth` become
  points="offsets": (sum N, ...) concatenated + `offsets` (B+1,) int64 (sample b = rows offsets[b]:offsets[b+1]);
  points="pad": (B, max N, ...) zero-padded + `point_mask` (B, max N) bool;
- `plan` -> a dict of stacked arrays.
With `as_torch=True` the numeric arrays become torch tensors (torch must be installed).
"""

from __future__ import annotations

import numbers
from typing import Any, Sequence

import numpy as np

VARIABLE_KEYS: tuple[str, ...] = ("points", "ray_dir", "ray_depth")
POINT_MODES: tuple[str, ...] = ("offsets", "pad")


def _stack_or_list(values: list[Any]) -> Any:
    first = values[0]
    if isinstance(first, np.ndarray):
        if all(isinstance(v, np.ndarray) and v.shape == first.shape for v in values):
            return np.stack(values)
        return values
    if isinstance(first, (bool, np.bool_)) and all(isinstance(v, (bool, np.bool_)) for v in values):
        return np.asarray(values, dtype=bool)
    if isinstance(first, numbers.Number) and all(isinstance(v, numbers.Number) and not isinstance(v, bool)
                                                 for v in values):
        return np.asarray(values)
    return values


def _variable(values: list[np.ndarray], mode: str) -> tuple[np.ndarray, np.ndarray]:
    lengths = np.asarray([len(v) for v in values], dtype=np.int64)
    if mode == "offsets":
        offsets = np.zeros(len(values) + 1, dtype=np.int64)
        offsets[1:] = np.cumsum(lengths)
        return np.concatenate(values), offsets
    width = int(lengths.max()) if len(lengths) else 0
    out = np.zeros((len(values), width) + values[0].shape[1:], dtype=values[0].dtype)
    mask = np.zeros((len(values), width), dtype=bool)
    for b, v in enumerate(values):
        out[b, :len(v)] = v
        mask[b, :len(v)] = True
    return out, mask


def collate_frames(frames: list[dict[str, Any]], mode: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in frames[0]:
        values = [f[key] for f in frames]
        if key in VARIABLE_KEYS:
            data, aux = _variable(values, mode)
            out[key] = data
            out["offsets" if mode == "offsets" else "point_mask"] = aux
        else:
            out[key] = _stack_or_list(values)
    return out


def collate(samples: Sequence[dict[str, Any]], *, points: str = "offsets", as_torch: bool = False) -> dict[str, Any]:
    """Batch a list of samples (see the module docstring)."""
    if points not in POINT_MODES:
        raise ValueError(f"unknown points mode {points!r}; choose one of {POINT_MODES}")
    if not samples:
        raise ValueError("collate needs at least one sample")
    batch: dict[str, Any] = {}
    for key in samples[0]:
        values = [s[key] for s in samples]
        if key == "frames":
            n = min(len(v) for v in values)
            batch[key] = [collate_frames([v[k] for v in values], points) for k in range(n)]
        elif key == "plan":
            batch[key] = {k: _stack_or_list([v[k] for v in values]) for k in values[0]}
        else:
            batch[key] = _stack_or_list(values)
    batch["batch_size"] = len(samples)
    return to_torch(batch) if as_torch else batch


def to_torch(obj: Any) -> Any:
    """Numeric numpy arrays -> torch tensors, recursively (lists of strings stay lists)."""
    import torch

    if isinstance(obj, np.ndarray) and obj.dtype.kind in "biuf":
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, dict):
        return {k: to_torch(v) for k, v in obj.items()}
    if isinstance(obj, list) and obj and isinstance(obj[0], dict) and "valid" in obj[0]:
        return [to_torch(v) for v in obj]
    return obj
