"""Verify shard sets: every shard against index.json (size, sha256, count) and every sample
against the schema (members, meta fields, npz dtypes/shapes, finite values, JPEGs decode).

`verify(dir)` accepts a shard set dir (holding index.json) or a split dir (its keyframes/ and
sweeps/ sets) and returns a `VerifyReport`; every problem names the shard and, where it can, the
sample key.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import tarfile
import zipfile
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from pipeline.errors import PipelineError
from pipeline.files import sha256_file
from pipeline.resources import load_schema
from pipeline.shards.format import SETS, check_schema_version, load_npz
from pipeline.shards.images import JpegProblem, decode_jpeg, jpeg_size
from pipeline.shards.writer import INDEX_KIND, INDEX_NAME

log = logging.getLogger(__name__)

_JSON_TYPES = {"string": str, "integer": int, "array": list, "boolean": bool, "object": dict}


@dataclasses.dataclass(frozen=True)
class Problem:
    set_dir: str
    shard: str | None
    sample: str | None
    message: str

    def __str__(self) -> str:
        where = [self.set_dir]
        if self.shard:
            where.append(f"shard {self.shard}")
        if self.sample:
            where.append(f"sample {self.sample}")
        return f"{': '.join(where)}: {self.message}"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class VerifyReport:
    set_dirs: list[str] = dataclasses.field(default_factory=list)
    shards: int = 0
    samples: int = 0
    problems: list[Problem] = dataclasses.field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems and bool(self.set_dirs)

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "set_dirs": self.set_dirs, "shards": self.shards, "samples": self.samples,
                "problems": [p.to_dict() for p in self.problems]}


def set_dirs_of(path: Path) -> list[Path]:
    """The shard set dirs under `path`: itself if it holds index.json, else its keyframes/ sweeps/."""
    path = Path(path)
    if (path / INDEX_NAME).exists():
        return [path]
    found = [path / s for s in SETS if (path / s / INDEX_NAME).exists()]
    if not found:
        raise PipelineError(f"{path}: no {INDEX_NAME} here nor in {', '.join(SETS)}/ (not a shard set "
                            f"or split dir)")
    return found


def verify(path: Path | str, *, decode_images: bool = True) -> VerifyReport:
    report = VerifyReport()
    for set_dir in set_dirs_of(Path(path)):
        report.set_dirs.append(str(set_dir))
        _verify_set(set_dir, report, decode_images)
    return report


# --------------------------------------------------------------------------------------------- set level
def _verify_set(set_dir: Path, report: VerifyReport, decode_images: bool) -> None:
    def problem(msg: str, shard: str | None = None, sample: str | None = None) -> None:
        report.problems.append(Problem(set_dir.name, shard, sample, msg))

    try:
        index = json.loads((set_dir / INDEX_NAME).read_text())
    except (OSError, json.JSONDecodeError) as err:
        problem(f"{INDEX_NAME} unreadable: {err}")
        return
    from pipeline.schema import json_errors

    for err in json_errors(index, "shard_index"):
        problem(f"{INDEX_NAME} does not match schema shard_index: {err}")
    if index.get("__kind__") != INDEX_KIND:
        problem(f"{INDEX_NAME}: __kind__ is {index.get('__kind__')!r}, expected {INDEX_KIND!r}")
    try:
        check_schema_version(index.get("schema_version", ""))
    except PipelineError as err:
        problem(f"{INDEX_NAME}: {err}")
        return
    set_name = index.get("set", set_dir.name)
    if set_name not in SETS:
        problem(f"{INDEX_NAME}: unknown set {set_name!r}")
        return
    schema = load_schema(f"shard_{set_name}")
    listed = [s["url"] for s in index.get("shardlist", [])]
    on_disk = sorted(p.name for p in set_dir.glob("*.tar"))
    for extra in sorted(set(on_disk) - set(listed)):
        problem("extra shard not listed in index.json", shard=extra)
    seen: dict[str, str] = {}
    total = 0
    for entry in index.get("shardlist", []):
        total += _verify_shard(set_dir, entry, schema, seen, problem, decode_images, report)
    if total != index.get("nsamples", total):
        problem(f"index.json nsamples {index.get('nsamples')} but the shardlist sums to {total}")


def _verify_shard(set_dir: Path, entry: Mapping[str, Any], schema: Mapping[str, Any], seen: dict[str, str],
                  problem: Any, decode_images: bool, report: VerifyReport) -> int:
    name = entry["url"]
    path = set_dir / name
    if not path.exists():
        problem("shard listed in index.json is missing", shard=name)
        return int(entry.get("nsamples", 0))
    report.shards += 1
    size = path.stat().st_size
    if size != entry.get("size"):
        problem(f"size {size} bytes, index.json says {entry.get('size')}", shard=name)
    elif sha256_file(path) != entry.get("sha256"):
        problem("sha256 differs from index.json (content changed)", shard=name)
    count, last = 0, None
    try:
        for key, members in iter_samples(path):
            count += 1
            last = key
            report.samples += 1
            if key in seen:
                problem(f"duplicate sample key (also in {seen[key]})", shard=name, sample=key)
            seen[key] = name
            for msg in check_sample(key, members, schema, decode_images=decode_images):
                problem(msg, shard=name, sample=key)
    except (tarfile.TarError, EOFError, OSError, ValueError) as err:
        problem(f"unreadable tar after {count} samples (last good: {last}): {err}", shard=name)
    if count != entry.get("nsamples"):
        problem(f"{count} samples read, index.json says {entry.get('nsamples')}", shard=name)
    return int(entry.get("nsamples", 0))


def iter_samples(path: Path) -> Iterator[tuple[str, dict[str, bytes]]]:
    """Stream (key, members) from a tar; a key that reappears after another key is an error."""
    done: set[str] = set()
    key, members = None, {}
    with tarfile.open(path, mode="r:") as tar:
        for info in tar:
            if not info.isfile():
                raise ValueError(f"non-file member {info.name!r}")
            k, _, member = info.name.partition(".")
            if k != key:
                if key is not None:
                    yield key, members
                    done.add(key)
                if k in done:
                    raise ValueError(f"members of sample {k} are not contiguous")
                key, members = k, {}
            f = tar.extractfile(info)
            if f is None:
                raise ValueError(f"cannot read member {info.name!r}")
            data = f.read()
            if len(data) != info.size:
                raise EOFError(f"member {info.name!r} truncated")
            members[member] = data
    if key is not None:
        yield key, members


# --------------------------------------------------------------------------------------------- sample level
def check_sample(key: str, members: Mapping[str, bytes], schema: Mapping[str, Any], *,
                 decode_images: bool = True) -> list[str]:
    """Problems of one sample against a shard schema (empty list = valid)."""
    spec = schema["members"]
    problems = [f"missing member {m}" for m in spec if m not in members]
    problems += [f"unexpected member {m}" for m in members if m not in spec]
    meta: dict[str, Any] = {}
    for name, mspec in spec.items():
        if name not in members:
            continue
        try:
            if mspec["type"] == "json":
                obj = json.loads(members[name])
                problems += [f"{name}: {p}" for p in _check_json(obj, mspec.get("required", {}))]
                if name == "meta.json" and isinstance(obj, dict):
                    meta = obj
            elif mspec["type"] == "npz":
                problems += [f"{name}: {p}" for p in _check_npz(load_npz(members[name]), mspec["arrays"])]
        except (ValueError, OSError, KeyError, EOFError, zipfile.BadZipFile) as err:   # json/zip/npy errors
            problems.append(f"{name}: cannot be read: {err}")
    problems += _check_meta(key, meta, schema)
    problems += _check_images(members, spec, meta, decode_images)
    return problems


def _check_json(obj: Any, required: Mapping[str, str]) -> list[str]:
    if not isinstance(obj, dict):
        return [f"expected an object, got {type(obj).__name__}"]
    out = []
    for field, typ in required.items():
        if field not in obj:
            out.append(f"missing field {field}")
        elif not isinstance(obj[field], _JSON_TYPES[typ]) or (typ == "integer" and isinstance(obj[field], bool)):
            out.append(f"field {field} is {type(obj[field]).__name__}, expected {typ}")
    return out


def _check_npz(arrays: Mapping[str, np.ndarray], spec: Mapping[str, Any]) -> list[str]:
    out = [f"missing array {a}" for a in spec if a not in arrays]
    out += [f"unexpected array {a}" for a in arrays if a not in spec]
    dims: dict[str, int] = {}
    for name, aspec in spec.items():
        if name not in arrays:
            continue
        arr = arrays[name]
        if str(arr.dtype) != aspec["dtype"]:
            out.append(f"{name} dtype {arr.dtype}, expected {aspec['dtype']}")
        if len(arr.shape) != len(aspec["shape"]):
            out.append(f"{name} shape {arr.shape}, expected {aspec['shape']}")
        else:
            for got, want in zip(arr.shape, aspec["shape"]):
                want_n = _dim(want, dims, got)
                if want_n != got:
                    out.append(f"{name} shape {arr.shape}, expected {aspec['shape']} ({want}={want_n})")
                    break
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            out.append(f"{name} has non-finite values")
    if "offsets" in arrays and "xyz" in arrays:
        out += _check_offsets(arrays)
    return out


def _dim(want: Any, dims: dict[str, int], got: int) -> int:
    if isinstance(want, int):
        return want
    if want.endswith("+1"):
        base = want[:-2]
        return dims.setdefault(base, got - 1) + 1
    return dims.setdefault(want, got)


def _check_offsets(a: Mapping[str, np.ndarray]) -> list[str]:
    off, n = a["offsets"], len(a["xyz"])
    if off.ndim != 1 or len(off) < 2 or off[0] != 0 or off[-1] != n or np.any(np.diff(off) < 0):
        return [f"offsets {off.tolist()} do not cut {n} points into frames"]
    slots = a.get("frame_of_slot")
    if slots is not None and (np.any(slots < 0) or np.any(slots >= len(off) - 1)):
        return [f"frame_of_slot {slots.tolist()} outside 0..{len(off) - 2}"]
    return []


def _check_meta(key: str, meta: Mapping[str, Any], schema: Mapping[str, Any]) -> list[str]:
    if not meta:
        return []
    out = []
    if meta.get("token") != key:
        out.append(f"meta.json token {meta.get('token')!r} is not the sample key")
    if meta.get("set") != schema["set"]:
        out.append(f"meta.json set {meta.get('set')!r}, expected {schema['set']!r}")
    try:
        check_schema_version(meta.get("schema_version", ""))
    except PipelineError as err:
        out.append(f"meta.json: {err}")
    return out


def _check_images(members: Mapping[str, bytes], spec: Mapping[str, Any], meta: Mapping[str, Any],
                  decode: bool) -> list[str]:
    out = []
    sizes = meta.get("image_size") or []
    cams = [m for m, s in spec.items() if s["type"] == "jpeg"]
    for i, name in enumerate(cams):
        if name not in members:
            continue
        try:
            size = jpeg_size(members[name])
            if decode:
                img = decode_jpeg(members[name])
                size = (img.shape[1], img.shape[0])
        except JpegProblem as err:
            out.append(f"{name}: {err}")
            continue
        if i < len(sizes) and list(size) != list(sizes[i]):
            out.append(f"{name}: decodes to {size[0]}x{size[1]}, meta.json image_size {sizes[i]}")
    return out
