"""File primitives: atomic writes and dataroot-confined paths."""

from __future__ import annotations

import os

import pytest

from pipeline.errors import DataError
from pipeline.files import atomic_path, atomic_write_bytes, resolve_inside


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "a.bin"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"partial")
            raise RuntimeError("crash mid-write")
    assert not target.exists() and list(tmp_path.iterdir()) == []
    atomic_write_bytes(target, b"done")
    assert target.read_bytes() == b"done" and [p.name for p in tmp_path.iterdir()] == ["a.bin"]


def test_resolve_inside_refuses_escapes(tmp_path):
    root = tmp_path / "root"
    (root / "samples").mkdir(parents=True)
    (root / "samples" / "ok.jpg").write_bytes(b"x")
    assert resolve_inside(root, "samples/ok.jpg") == (root / "samples" / "ok.jpg").resolve()
    with pytest.raises(DataError, match="escapes the dataroot.*record tok.*field filename"):
        resolve_inside(root, "../../etc/passwd", table="sample_data", record="tok", field="filename")
    with pytest.raises(DataError, match="absolute path"):
        resolve_inside(root, "/etc/passwd", table="sample_data", record="tok", field="filename")
    os.symlink("/etc/passwd", root / "samples" / "link.jpg")
    with pytest.raises(DataError, match="escapes the dataroot"):
        resolve_inside(root, "samples/link.jpg", table="sample_data", record="tok", field="filename")


def test_atomic_files_get_normal_permissions(tmp_path):
    atomic_write_bytes(tmp_path / "f", b"x")
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "f").stat().st_mode & 0o777 == 0o666 & ~umask
