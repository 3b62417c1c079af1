"""Error policy, data errors that name their file/record/field, and quarantine logs.

A *data* problem (bad input) raises `DataError`; under `strict` it stops the build with a clear
message, under `quarantine` the unit (sample, record, frame) is set aside with a reason. Anything
else is a bug and propagates as an ordinary exception: the two are never mixed.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections import Counter
from pathlib import Path
from typing import Any, Iterable, Literal

ErrorPolicy = Literal["strict", "quarantine"]
POLICIES: tuple[str, ...] = ("strict", "quarantine")


class PipelineError(Exception):
    """A user-facing failure: the CLI prints the message and exits non-zero (no traceback)."""


class DataError(PipelineError):
    """Bad input data, located as precisely as possible."""

    def __init__(self, reason: str, *, file: str | os.PathLike | None = None, record: str | None = None,
                 field: str | None = None, table: str | None = None, source: str | None = None,
                 detail: str = "") -> None:
        self.reason = reason
        self.file = str(file) if file is not None else None
        self.record = record
        self.field = field
        self.table = table
        self.source = source
        self.detail = detail
        super().__init__(self.message())

    def message(self) -> str:
        where = []
        if self.source:
            where.append(f"source {self.source}")
        if self.file:
            where.append(f"file {self.file}")
        if self.table:
            where.append(f"table {self.table}")
        if self.record:
            where.append(f"record {self.record}")
        if self.field:
            where.append(f"field {self.field}")
        text = f"{self.reason}"
        if self.detail:
            text += f": {self.detail}"
        if where:
            text += f" ({', '.join(where)})"
        return text

    def to_quarantine(self, unit: str, stage: str) -> "QuarantineRecord":
        return QuarantineRecord(stage=stage, unit=unit, reason=self.reason, detail=self.detail,
                                source=self.source, file=self.file, table=self.table,
                                record=self.record, field=self.field)


@dataclasses.dataclass(frozen=True)
class QuarantineRecord:
    """One unit set aside: which stage, what unit (sample/record/frame), why, and where."""

    stage: str
    unit: str
    reason: str
    detail: str = ""
    source: str | None = None
    file: str | None = None
    table: str | None = None
    record: str | None = None
    field: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "QuarantineRecord":
        return cls(**d)


class Quarantine:
    """Collects quarantined units of one task; `handle` applies the error policy."""

    def __init__(self, stage: str, policy: ErrorPolicy) -> None:
        if policy not in POLICIES:
            raise ValueError(f"unknown error policy {policy!r}; choose one of {POLICIES}")
        self.stage = stage
        self.policy = policy
        self.records: list[QuarantineRecord] = []

    def handle(self, err: DataError, unit: str) -> None:
        """Raise under strict; record under quarantine."""
        if self.policy == "strict":
            raise err
        self.records.append(err.to_quarantine(unit, self.stage))

    def counts(self) -> dict[str, dict[str, int]]:
        """{source or 'nuscenes': {reason: n}}."""
        out: dict[str, Counter] = {}
        for r in self.records:
            out.setdefault(r.source or "nuscenes", Counter())[r.reason] += 1
        return {k: dict(sorted(v.items())) for k, v in sorted(out.items())}

    def write_jsonl(self, path: Path) -> None:
        from pipeline.files import atomic_write_jsonl

        atomic_write_jsonl(path, (r.to_dict() for r in self.records))


def read_quarantine(paths: Iterable[Path]) -> list[QuarantineRecord]:
    out = []
    for p in paths:
        if p.exists():
            for line in p.read_text().splitlines():
                if line.strip():
                    out.append(QuarantineRecord.from_dict(json.loads(line)))
    return out
