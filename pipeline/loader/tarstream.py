"""A lean sequential tar reader for shard streams, hashing the bytes it reads as it goes.

`tarfile`'s stream mode reads in 10 KiB records and copies every member through its own buffer;
for 1-2.5 MB samples that is hundreds of small reads and hash updates per sample. `iter_members`
reads each 512-byte header and then each member's payload with ONE exact-size read, so the sha256
of the whole stream (the index.json check) is computed on the chunks already read, in a few large
`update` calls. Headers are parsed and checksum-verified by `tarfile.TarInfo.frombuf` (ustar,
GNU and v7), GNU long names (`L`) and pax path records (`x`) are honoured, global pax headers and
non-file entries are skipped. Compressed tars are refused (the shard sets are plain tars). A short read, a bad header checksum or a stream that ends without
the two end blocks raises `TarProblem` (the caller turns it into a `DataError` naming the shard).
"""

from __future__ import annotations

import hashlib
import tarfile
from typing import IO, Iterator

BLOCK = tarfile.BLOCKSIZE
CHUNK = 1 << 20
_COMPRESSED = (b"\x1f\x8b", b"BZh", b"\xfd7zXZ")


class TarProblem(ValueError):
    """The stream is not a whole, well-formed tar (truncated, bad header)."""


class HashingReader:
    """A read-only stream wrapper that hashes and counts every byte read through it."""

    def __init__(self, raw: IO[bytes]) -> None:
        self.raw = raw
        self.sha = hashlib.sha256()
        self.nbytes = 0

    def read(self, n: int = -1) -> bytes:
        data = self.raw.read(n)
        self.sha.update(data)
        self.nbytes += len(data)
        return data

    def read_exact(self, n: int) -> bytes:
        """Exactly `n` bytes (looping over short reads of sockets/fsspec); fewer only at end of stream."""
        data = self.read(n)
        if len(data) >= n or not data:
            return data
        parts = [data]
        got = len(data)
        while got < n:
            more = self.read(n - got)
            if not more:
                break
            parts.append(more)
            got += len(more)
        return b"".join(parts)

    def drain(self) -> None:
        while self.read(CHUNK):
            pass


def _pax_path(data: bytes) -> str | None:
    """The `path` record of a pax extended header ("<len> path=<value>\\n" records)."""
    pos = 0
    while pos < len(data):
        space = data.find(b" ", pos)
        if space < 0:
            break
        length = int(data[pos:space])
        record = data[space + 1:pos + length - 1]
        key, _, value = record.partition(b"=")
        if key == b"path":
            return value.decode("utf-8", "surrogateescape")
        pos += length
    return None


def _payload(reader: HashingReader, size: int) -> bytes:
    data = reader.read_exact(size)
    if len(data) != size:
        raise TarProblem(f"truncated tar member ({len(data)} of {size} bytes)")
    pad = -size % BLOCK
    if pad and len(reader.read_exact(pad)) != pad:
        raise TarProblem("truncated tar (member padding)")
    return data


def _is_header(block: bytes) -> bool:
    try:
        tarfile.TarInfo.frombuf(block, tarfile.ENCODING, "surrogateescape")
    except tarfile.HeaderError:
        return False
    return True


def iter_members(reader: HashingReader) -> Iterator[tuple[str, bytes]]:
    """(name, payload) of every regular file in the tar stream, in order; stops at the end blocks."""
    long_name: str | None = None
    first = True
    while True:
        header = reader.read_exact(BLOCK)
        if first and header.startswith(_COMPRESSED) and not _is_header(header):
            raise TarProblem("compressed tar stream (gzip/bzip2/xz): shards are plain tars")
        first = False
        if len(header) < BLOCK:
            raise TarProblem("truncated tar (stream ends without the end-of-archive blocks)")
        if header.count(0) == BLOCK:
            return
        try:
            info = tarfile.TarInfo.frombuf(header, tarfile.ENCODING, "surrogateescape")
        except tarfile.HeaderError as err:
            raise TarProblem(f"bad tar header: {err}") from None
        if info.type in (tarfile.GNUTYPE_LONGNAME, tarfile.XHDTYPE):
            data = _payload(reader, info.size)
            long_name = (data.rstrip(b"\0").decode(tarfile.ENCODING, "surrogateescape")
                         if info.type == tarfile.GNUTYPE_LONGNAME else _pax_path(data))
            continue
        data = _payload(reader, info.size)
        if info.type not in tarfile.REGULAR_TYPES:
            long_name = None
            continue
        name, long_name = (long_name or info.name), None
        yield name, data
