"""File primitives: atomic writes (temp name, fsync, rename), hashing, and dataroot-confined paths."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator
from contextlib import contextmanager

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
    naming the table, record and field.
    """
    root_resolved = Path(root).resolve()
    if not isinstance(relpath, str) or not relpath:
        raise DataError("empty or non-string path", table=table, record=record, field=field)
    if os.path.isabs(relpath):
        raise DataError("absolute path in table", detail=relpath, table=table, record=record, field=field)
    candidate = (root_resolved / relpath).resolve()
    try:
        candidate.relative_to(root_resolved)
    except ValueError:
        raise DataError("path escapes the dataroot", detail=relpath, table=table, record=record,
                        field=field) from None
    return candidate
