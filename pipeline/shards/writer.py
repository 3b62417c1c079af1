"""Byte-reproducible WebDataset tar shards, the sample-to-shard assignment, and index.json.

Every tar member gets the same fixed header fields (mtime, uid/gid, uname/gname, mode) and
members are written in sample order, member names sorted, so the same samples give the same bytes.
A shard is streamed into a temporary file beside its final name and renamed when complete
(`pipeline.files.atomic_path`); index.json (wids-readable) is written last by the stage's finalize.
"""

from __future__ import annotations

import dataclasses
import io
import logging
import re
import tarfile
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from pipeline.files import atomic_path, atomic_write_json, sha256_file
from pipeline.shards.format import SCHEMA_VERSION

log = logging.getLogger(__name__)

TAR_MTIME = 1_546_300_800          # 2019-01-01T00:00:00Z, fixed for every member
TAR_MODE = 0o444
TAR_USER = ("", "", 0, 0)           # uname, gname, uid, gid
INDEX_NAME = "index.json"
INDEX_KIND = "wids-shard-index-v1"
_KEY_RE = re.compile(r"^[A-Za-z0-9_-]+$")
_MEMBER_RE = re.compile(r"^[a-z0-9_]+\.[a-z0-9]+$")


@dataclasses.dataclass(frozen=True)
class ShardInfo:
    """One written shard: file name (relative to its set dir), byte size, sample count, sha256."""

    url: str
    nsamples: int
    size: int
    sha256: str
    keys: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"url": self.url, "nsamples": self.nsamples, "size": self.size, "sha256": self.sha256}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ShardInfo":
        return cls(url=d["url"], nsamples=int(d["nsamples"]), size=int(d["size"]), sha256=d["sha256"],
                   keys=tuple(d.get("keys", ())))


def shard_name(set_name: str, index: int) -> str:
    return f"{set_name}-{index:06d}.tar"


def check_key(key: str) -> None:
    if not _KEY_RE.match(key):
        raise ValueError(f"invalid sample key {key!r}: only letters, digits, '_' and '-' (no dots)")


def _tarinfo(name: str, size: int) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.size = size
    info.mtime = TAR_MTIME
    info.mode = TAR_MODE
    info.uname, info.gname, info.uid, info.gid = TAR_USER
    info.type = tarfile.REGTYPE
    return info


def add_sample(tar: tarfile.TarFile, key: str, members: Mapping[str, bytes]) -> int:
    """Append one sample (members sorted by name); returns the bytes of payload written."""
    check_key(key)
    total = 0
    for name in sorted(members):
        if not _MEMBER_RE.match(name):
            raise ValueError(f"invalid member name {name!r} for sample {key}: lower case, one dot")
        data = members[name]
        tar.addfile(_tarinfo(f"{key}.{name}", len(data)), io.BytesIO(data))
        total += len(data)
    return total


def write_shard(path: Path, samples: Iterable[tuple[str, Mapping[str, bytes]]]) -> ShardInfo:
    """Stream samples into `path` atomically (temp name + rename); returns its ShardInfo."""
    path = Path(path)
    keys: list[str] = []
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f, tarfile.open(fileobj=f, mode="w", format=tarfile.USTAR_FORMAT) as tar:
            for key, members in samples:
                add_sample(tar, key, members)
                keys.append(key)
    return ShardInfo(url=path.name, nsamples=len(keys), size=path.stat().st_size, sha256=sha256_file(path),
                     keys=tuple(keys))


def read_shard(path: Path) -> list[tuple[str, dict[str, bytes]]]:
    """All samples of a shard in order: [(key, {member name: bytes})]; strict about grouping."""
    out: list[tuple[str, dict[str, bytes]]] = []
    with tarfile.open(path, mode="r:") as tar:
        for info in tar:
            if not info.isfile():
                raise ValueError(f"{path.name}: non-file member {info.name!r}")
            key, _, member = info.name.partition(".")
            if not out or out[-1][0] != key:
                out.append((key, {}))
            f = tar.extractfile(info)
            assert f is not None
            out[-1][1][member] = f.read()
    return out


# --------------------------------------------------------------------------------------------- assignment
def assign_shards(tokens: Sequence[str], sizes: Sequence[int], *, seed: int, max_samples: int,
                  max_bytes: int) -> list[list[str]]:
    """Cut a seeded permutation of the sorted tokens into shards by count and estimated bytes.

    The permutation (numpy PCG64 seeded with `seed`) mixes scenes; a shard closes when adding the
    next sample would exceed `max_samples` or `max_bytes` (a single oversized sample gets its own).
    """
    if max_samples < 1 or max_bytes < 1:
        raise ValueError("max_samples_per_shard and max_bytes_per_shard must be positive")
    size_of = dict(zip(tokens, sizes))
    ordered = sorted(size_of)
    perm = np.random.Generator(np.random.PCG64(seed)).permutation(len(ordered))
    shards: list[list[str]] = []
    current: list[str] = []
    current_bytes = 0
    for i in perm:
        tok = ordered[int(i)]
        est = int(size_of[tok])
        if current and (len(current) >= max_samples or current_bytes + est > max_bytes):
            shards.append(current)
            current, current_bytes = [], 0
        current.append(tok)
        current_bytes += est
    if current:
        shards.append(current)
    return shards


# --------------------------------------------------------------------------------------------- index.json
def index_dict(set_name: str, split: str, shards: Sequence[ShardInfo], *, config_hash: str,
               extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The wids shard index plus our fields (schema version, config hash, totals)."""
    body: dict[str, Any] = {
        "__kind__": INDEX_KIND,
        "wids_version": 1,
        "name": f"{split}-{set_name}",
        "set": set_name,
        "split": split,
        "schema_version": SCHEMA_VERSION,
        "config_hash": config_hash,
        "nsamples": sum(s.nsamples for s in shards),
        "shardlist": [s.to_dict() for s in shards],
    }
    if extra:
        body.update(dict(extra))
    return body


def write_index(set_dir: Path, body: Mapping[str, Any]) -> Path:
    path = Path(set_dir) / INDEX_NAME
    atomic_write_json(path, dict(body))
    return path
