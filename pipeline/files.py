"""File primitives: atomic writes (temp name, fsync, rename), hashing, and dataroot-confined paths."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator
from contextlib import contextmanager
from functools import lru_cache

from pipeline.errors import DataError

CHUNK = 1 << 20
_UMASK = os.umask(0)
os.umask(_UMASK)


@contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success fsync it and rename it onto `path`.

    No partially written file is ever visible under the final name; on error the temp is removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp_path, 0o666 & ~_UMASK)   # mkstemp makes 0600; final files get the usual mode
        os.replace(tmp_path, path)
        _fsync_dir(path.parent)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_json(path: Path | str, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


def atomic_write_jsonl(path: Path | str, rows: Iterable[Any], *, ensure_ascii: bool = True) -> None:
    """One JSON object per line (sorted keys), written atomically."""
    body = "".join(json.dumps(r, sort_keys=True, ensure_ascii=ensure_ascii) + "\n" for r in rows)
    atomic_write_bytes(path, body.encode())


def sha256_file(path: Path | str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            block = f.read(CHUNK)
            if not block:
                break
            h.update(block)
    return h.hexdigest()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def resolve_inside(root: Path | str, relpath: str, *, table: str | None = None,
                   record: str | None = None, field: str | None = None) -> Path:
    """Resolve `relpath` (from a table) under `root`; refuse anything that escapes it.

    Absolute paths, `..` components and symlinks that lead outside the (resolved) root are errors
    naming the table, record and field. Directories are resolved once per process (cached), so a
    path costs one `lstat` of its last component (a symlink there is followed and checked).
    """
    where = {"table": table, "record": record, "field": field}
    if not isinstance(relpath, str) or not relpath:
        raise DataError("empty or non-string path", **where)
    if os.path.isabs(relpath):
        raise DataError("absolute path in table", detail=relpath, **where)
    root_real = _real_dir(os.fspath(root))
    parent, name = os.path.split(os.path.normpath(relpath))
    if name in ("", ".", ".."):
        raise DataError("path escapes the dataroot", detail=relpath, **where)
    parent_real = _real_dir(os.path.join(root_real, parent)) if parent else root_real
    candidate = os.path.join(parent_real, name)
    if os.path.islink(candidate):
        target = os.path.realpath(candidate)
        if not _inside(root_real, target):
            raise DataError("path escapes the dataroot", detail=f"{relpath} is a symlink to {target}",
                            **where) from None
        candidate = target
    if not _inside(root_real, candidate):
        raise DataError("path escapes the dataroot", detail=relpath, **where)
    return Path(candidate)


@lru_cache(maxsize=65536)
def _real_dir(path: str) -> str:
    return os.path.realpath(path)


def _inside(root_real: str, path: str) -> bool:
    return path == root_real or path.startswith(root_real.rstrip(os.sep) + os.sep)
