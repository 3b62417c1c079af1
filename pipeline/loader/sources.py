"""Where shards come from: a build dir, an index.json, or a list of shard URLs.

Every shard is read as ONE sequential stream (local file, `http://`/`https://` via urllib, anything
else via fsspec): `python -m http.server` does not answer Range requests, so nothing here seeks.
`iter_tar_samples` groups a tar stream's members into samples (WebDataset convention: the key is
the member name up to the first dot of its basename) and checks, when asked, the sample count and
the sha256 of the whole stream against index.json.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import urllib.parse
import urllib.request
from pathlib import Path
from typing import IO, Any, Iterator, Sequence

from pipeline.errors import DataError, PipelineError
from pipeline.loader.tarstream import HashingReader, TarProblem, iter_members

log = logging.getLogger(__name__)

INDEX_NAME = "index.json"
HTTP_TIMEOUT_S = 60.0


@dataclasses.dataclass(frozen=True)
class ShardInfo:
    """One shard of a set: absolute URL (or path), sample count, optional sha256 and byte size."""

    url: str
    nsamples: int
    sha256: str | None = None
    size: int | None = None

    @property
    def name(self) -> str:
        return self.url.rstrip("/").rsplit("/", 1)[-1]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ShardInfo":
        return cls(url=str(d["url"]), nsamples=int(d["nsamples"]), sha256=d.get("sha256"), size=d.get("size"))


@dataclasses.dataclass(frozen=True)
class ShardSet:
    """An ordered list of shards plus what index.json says about the set (when there is one)."""

    shards: tuple[ShardInfo, ...]
    set: str | None = None
    schema_version: str | None = None
    config_hash: str | None = None
    index_url: str | None = None

    @property
    def counts(self) -> list[int]:
        return [s.nsamples for s in self.shards]

    @property
    def total(self) -> int:
        return sum(self.counts)

    def to_dict(self) -> dict[str, Any]:
        return {"shards": [s.to_dict() for s in self.shards], "set": self.set,
                "schema_version": self.schema_version, "config_hash": self.config_hash,
                "index_url": self.index_url}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ShardSet":
        return cls(shards=tuple(ShardInfo.from_dict(s) for s in d["shards"]), set=d.get("set"),
                   schema_version=d.get("schema_version"), config_hash=d.get("config_hash"),
                   index_url=d.get("index_url"))


def is_url(source: str) -> bool:
    """True for `scheme://...` (http, s3, gs, memory, file, ...); False for plain paths."""
    return "://" in source


def open_stream(url: str) -> IO[bytes]:
    """Open a whole shard (or index.json) as a sequential binary stream."""
    try:
        if not is_url(url):
            return open(url, "rb")
        scheme = url.split("://", 1)[0].lower()
        if scheme in ("http", "https"):
            return urllib.request.urlopen(url, timeout=HTTP_TIMEOUT_S)  # noqa: S310 (http(s) only)
        import fsspec

        return fsspec.open(url, "rb").open()
    except FileNotFoundError as err:
        raise DataError("shard or index not found", file=url, detail=str(err)) from None
    except OSError as err:  # urllib's HTTPError/URLError are OSErrors too
        raise DataError("cannot open", file=url, detail=str(err)) from None


def read_json(url: str) -> Any:
    with open_stream(url) as f:
        data = f.read()
    try:
        return json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DataError("not valid JSON", file=url, detail=str(err)) from None


def join_url(base: str, rel: str) -> str:
    """Resolve a shard URL from index.json against the index's own location."""
    if is_url(rel) or Path(rel).is_absolute():
        return rel
    if is_url(base):
        scheme = base.split("://", 1)[0].lower()
        if scheme in ("http", "https"):
            return urllib.parse.urljoin(base, rel)
        return base.rsplit("/", 1)[0] + "/" + rel
    return str(Path(base).parent / rel)


def check_version(version: str | None, where: str) -> None:
    """Refuse a shard set whose schema major version this loader does not know."""
    from pipeline.shards.format import check_schema_version

    if version is None:
        raise DataError("index.json has no schema_version", file=where)
    try:
        check_schema_version(version)
    except PipelineError as err:
        raise PipelineError(f"cannot load shard set {where}: {err}") from None


def index_from_json(url: str, *, check_schema: bool = True) -> ShardSet:
    data = read_json(url)
    if not isinstance(data, dict) or not isinstance(data.get("shardlist"), list):
        raise DataError("index.json has no shardlist", file=url)
    if check_schema:
        check_version(data.get("schema_version"), url)
    shards = []
    for i, entry in enumerate(data["shardlist"]):
        try:
            info = ShardInfo.from_dict(entry)
        except (KeyError, TypeError, ValueError) as err:
            raise DataError("bad shardlist entry", file=url, record=str(i), detail=str(err)) from None
        shards.append(dataclasses.replace(info, url=join_url(url, info.url)))
    return ShardSet(tuple(shards), set=data.get("set"), schema_version=data.get("schema_version"),
                    config_hash=data.get("config_hash"), index_url=url)


def find_index(directory: Path, split: str, set_name: str) -> Path:
    """A build dir (OUT or OUT/<split>) or a shard-set dir -> its index.json."""
    for cand in (directory / INDEX_NAME, directory / set_name / INDEX_NAME,
                 directory / split / set_name / INDEX_NAME):
        if cand.exists():
            return cand
    raise PipelineError(f"no {INDEX_NAME} for split {split!r}, set {set_name!r} under {directory} "
                        f"(looked for ./, {set_name}/, {split}/{set_name}/)")


def resolve(source: str | Path | Sequence[str], *, split: str = "train", set_name: str = "keyframes",
            counts: Sequence[int] | None = None, check_schema: bool = True) -> ShardSet:
    """Turn a build dir, an index.json (path or URL) or a list of shard URLs into a `ShardSet`.

    A bare list has no index.json: pass `counts` (samples per shard), or each shard is read once
    here to count its samples (no sha check is then possible).
    """
    if isinstance(source, ShardSet):
        return source
    if isinstance(source, (list, tuple)):
        urls = [str(u) for u in source]
        if counts is None:
            counts = [count_samples(u) for u in urls]
        if len(counts) != len(urls):
            raise PipelineError(f"{len(urls)} shard URLs but {len(counts)} counts")
        return ShardSet(tuple(ShardInfo(u, int(n)) for u, n in zip(urls, counts)))
    text = str(source)
    if text.endswith(".json"):
        return index_from_json(text, check_schema=check_schema)
    if is_url(text):
        if text.endswith(".tar"):
            return resolve([text], counts=counts)
        return index_from_json(text.rstrip("/") + "/" + INDEX_NAME, check_schema=check_schema)
    path = Path(text)
    if path.is_dir():
        return index_from_json(str(find_index(path, split, set_name)), check_schema=check_schema)
    if path.suffix == ".tar":
        return resolve([text], counts=counts)
    raise PipelineError(f"cannot load shards from {text!r}: not a directory, index.json or .tar")


def _key_of(name: str) -> tuple[str, str]:
    dirname, _, base = name.rpartition("/")
    stem, dot, ext = base.partition(".")
    if not dot:
        raise DataError("tar member without an extension", record=name)
    return (f"{dirname}/{stem}" if dirname else stem), ext


def _members(reader: HashingReader, url: str) -> Iterator[tuple[str, str, bytes]]:
    try:
        for name, data in iter_members(reader):
            key, ext = _key_of(name)
            yield key, ext, data
    except TarProblem as err:
        raise DataError("corrupt or truncated tar", file=url, detail=str(err)) from None


def iter_tar_samples(info: ShardInfo, *, verify: bool = True) -> Iterator[tuple[int, dict[str, Any]]]:
    """Yield (index within shard, {"__key__", "__shard__", ext: bytes}) for every sample of a shard.

    With `verify`, the stream is read to its end after the last sample and its sample count and
    sha256 (when index.json has one) are compared with the index: a mismatch raises `DataError`
    naming the shard. The caller may stop early (closing the generator skips the check).
    """
    stream = open_stream(info.url)
    reader = HashingReader(stream)
    n = 0
    try:
        current: dict[str, Any] | None = None
        for key, ext, data in _members(reader, info.url):
            if current is not None and current["__key__"] != key:
                yield n, current
                n += 1
                current = None
            if current is None:
                current = {"__key__": key, "__shard__": info.name, "__url__": info.url}
            if ext in current:
                raise DataError("duplicate member in sample", file=info.url, record=key, field=ext)
            current[ext] = data
        if current is not None:
            yield n, current
            n += 1
        if verify:
            reader.drain()
            _verify(info, n, reader)
    finally:
        stream.close()


def _verify(info: ShardInfo, n: int, reader: HashingReader) -> None:
    if n != info.nsamples:
        raise DataError("shard sample count disagrees with index.json", file=info.url,
                        detail=f"index says {info.nsamples}, shard has {n}")
    if info.size is not None and reader.nbytes != info.size:
        raise DataError("shard size disagrees with index.json", file=info.url,
                        detail=f"index says {info.size} bytes, read {reader.nbytes}")
    if info.sha256 and reader.sha.hexdigest() != info.sha256:
        raise DataError("shard sha256 disagrees with index.json", file=info.url,
                        detail=f"index {info.sha256[:12]}..., shard {reader.sha.hexdigest()[:12]}...")


def count_samples(url: str) -> int:
    """Read a shard once and count its samples (for bare URL lists without an index)."""
    return sum(1 for _ in iter_tar_samples(ShardInfo(url, -1), verify=False))
