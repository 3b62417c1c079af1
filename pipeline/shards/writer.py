"""Byte-reproducible WebDataset tar shards, the sample-to-shard assignment, and index.json.

Every tar member gets the same fixed header fields (mtime, uid/gid, uname/gname, mode) and
members are written in sample order, member names sorted, so the same samples give the same bytes.
A shard is streamed into a temporary file beside its final name and renamed when complete
(`pipeline.files.atomic_path`); index.json (wids-readable) is written last by the stage's finalize.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import logging
import re
import tarfile
from pathlib import Path
from typing import Any, BinaryIO, Iterable, Mapping, Sequence

import numpy as np

from pipeline.files import atomic_path, atomic_write_json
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


class TarStream:
    """A ustar archive streamed into an open binary file, sha256 computed over the bytes as written.

    Byte-identical to `tarfile.open(fileobj=f, mode="w", format=tarfile.USTAR_FORMAT)` fed with
    `addfile(_tarinfo(name, len(data)), BytesIO(data))` and closed (header, payload, NUL padding to
    512-byte blocks, two NUL end blocks, padding to a 10240-byte record), but without tarfile's
    16 KiB copy loop and without reading the finished shard back to hash it.
    """

    def __init__(self, f: BinaryIO) -> None:
        self.f = f
        self.offset = 0
        self._hash = hashlib.sha256()

    def _write(self, data: bytes | memoryview) -> None:
        self.f.write(data)
        self._hash.update(data)
        self.offset += len(data)

    def add(self, name: str, data: bytes) -> None:
        """One regular file member (fixed header fields, see `_tarinfo`)."""
        self._write(_tarinfo(name, len(data)).tobuf(tarfile.USTAR_FORMAT, tarfile.ENCODING, "surrogateescape"))
        self._write(data)
        remainder = len(data) % tarfile.BLOCKSIZE
        if remainder:
            self._write(tarfile.NUL * (tarfile.BLOCKSIZE - remainder))

    def close(self) -> str:
        """Write the end-of-archive blocks and the record padding; returns the sha256 hex digest."""
        self._write(tarfile.NUL * (2 * tarfile.BLOCKSIZE))
        remainder = self.offset % tarfile.RECORDSIZE
        if remainder:
            self._write(tarfile.NUL * (tarfile.RECORDSIZE - remainder))
        return self._hash.hexdigest()


def add_sample(tar: tarfile.TarFile | TarStream, key: str, members: Mapping[str, bytes]) -> int:
    """Append one sample (members sorted by name); returns the bytes of payload written."""
    check_key(key)
    total = 0
    for name in sorted(members):
        if not _MEMBER_RE.match(name):
            raise ValueError(f"invalid member name {name!r} for sample {key}: lower case, one dot")
        data = members[name]
        if isinstance(tar, TarStream):
            tar.add(f"{key}.{name}", data)
        else:
            tar.addfile(_tarinfo(f"{key}.{name}", len(data)), io.BytesIO(data))
        total += len(data)
    return total


def write_shard(path: Path, samples: Iterable[tuple[str, Mapping[str, bytes]]]) -> ShardInfo:
    """Stream samples into `path` atomically (temp name + fsync + rename); returns its ShardInfo.

    The sha256 is computed while the bytes are written (no second read of the shard)."""
    path = Path(path)
    keys: list[str] = []
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            tar = TarStream(f)
            for key, members in samples:
                add_sample(tar, key, members)
                keys.append(key)
            digest = tar.close()
            size = tar.offset
    return ShardInfo(url=path.name, nsamples=len(keys), size=size, sha256=digest, keys=tuple(keys))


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
    """Cut a seeded permutation of the sorted tokens into shards of near-equal count, within the limits.

    The permutation (numpy PCG64 seeded with `seed`) mixes scenes. The number of shards is the least
    that the limits allow (`ceil(n / max_samples)`, or more when the estimated bytes need it), and the
    samples are spread evenly over them (200 samples at max 64 -> 4 x 50, not 64/64/64/8), so the
    shard tasks of a block take about the same time. A shard also closes early when adding the next
    sample would exceed `max_bytes` (a single oversized sample gets its own shard).
    """
    if max_samples < 1 or max_bytes < 1:
        raise ValueError("max_samples_per_shard and max_bytes_per_shard must be positive")
    size_of = dict(zip(tokens, sizes))
    ordered = sorted(size_of)
    perm = np.random.Generator(np.random.PCG64(seed)).permutation(len(ordered))
    total = sum(int(size_of[t]) for t in ordered)
    planned = max(_ceil_div(len(ordered), max_samples), _ceil_div(total, max_bytes), 1)
    shards: list[list[str]] = []
    current: list[str] = []
    current_bytes = 0
    limit = _even_limit(len(ordered), planned, max_samples)
    for n_done, i in enumerate(perm):
        tok = ordered[int(i)]
        est = int(size_of[tok])
        if current and (len(current) >= limit or current_bytes + est > max_bytes):
            shards.append(current)
            current, current_bytes = [], 0
            limit = _even_limit(len(ordered) - n_done, planned - len(shards), max_samples)
        current.append(tok)
        current_bytes += est
    if current:
        shards.append(current)
    return shards


def _ceil_div(a: int, b: int) -> int:
    return -(-int(a) // int(b))


def _even_limit(remaining: int, shards_left: int, max_samples: int) -> int:
    """Samples for the next shard so that the remaining ones spread evenly over the shards left."""
    return min(max_samples, _ceil_div(remaining, max(1, shards_left)))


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
