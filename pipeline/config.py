"""Frozen configuration objects, one per stage, with explicit to_dict/from_dict and a stable hash.

Every stage's config hash goes into that stage's manifest, so a changed option re-runs exactly
that stage and its dependents (see `pipeline.runner`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from typing import Any, ClassVar, TypeVar

T = TypeVar("T", bound="Config")


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return value.to_dict()  # type: ignore[union-attr]
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: the form that is hashed."""
    return json.dumps(_plain(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def stable_hash(obj: Any, length: int = 16) -> str:
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:length]


@dataclasses.dataclass(frozen=True)
class Config:
    """Base of every config: frozen, dict round trip, hash of the canonical JSON form."""

    #: Fields that do not change a stage's output (performance knobs): excluded from the hash.
    NOT_HASHED: ClassVar[tuple[str, ...]] = ()

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls: type[T], data: dict[str, Any]) -> T:
        hints = typing.get_type_hints(cls)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown option(s) {sorted(unknown)}; known: {sorted(names)}")
        kwargs = {}
        for key, value in data.items():
            kwargs[key] = _coerce(hints[key], value)
        return cls(**kwargs)

    def replace(self: T, **changes: Any) -> T:
        return dataclasses.replace(self, **changes)

    def config_hash(self) -> str:
        d = self.to_dict()
        for name in self.NOT_HASHED:
            d.pop(name, None)
        return stable_hash({"type": type(self).__name__, "values": d})


def _coerce(hint: Any, value: Any) -> Any:
    origin = typing.get_origin(hint)
    if isinstance(hint, type) and issubclass(hint, Config) and isinstance(value, dict):
        return hint.from_dict(value)
    if origin is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v) for v in value)
        return tuple(_coerce(a, v) for a, v in zip(args, value))
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if value is None:
            return None
        for arg in typing.get_args(hint):
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value)
            except (TypeError, ValueError):
                continue
        return value
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value
