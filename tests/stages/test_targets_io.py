"""points.bin: the writer's running sha256 and the reader's positioned reads (no memory map)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import DataError
from pipeline.files import sha256_file
from pipeline.lidar_io import Points
from pipeline.stages.targets import POINT_DTYPE, SCHEMA_VERSION, PointWriter, TargetsReader


def _frames(rng: np.random.Generator) -> dict[str, Points]:
    out = {}
    for i, n in enumerate([1000, 0, 1, 34_000]):
        out[f"sd{i}"] = Points(rng.normal(scale=30, size=(n, 3)).astype(np.float32),
                               rng.integers(0, 256, n, dtype=np.uint8), rng.integers(0, 32, n, dtype=np.uint8))
    return out


def _write_partition(part: Path, frames: dict[str, Points]) -> str:
    part.mkdir(parents=True)
    with open(part / "points.bin", "wb") as f:
        w = PointWriter(f)
        for tok, pts in frames.items():
            w.add(tok, pts, own=max(0, len(pts) // 2))
    (part / "index.json").write_text(json.dumps({"schema_version": SCHEMA_VERSION, "frames": w.frames,
                                                 "quarantined": {"sdbad": "lidar file empty"},
                                                 "future_frame": "own"}))
    return w.hash.hexdigest()


def test_point_writer_hashes_the_bytes_it_writes_and_reader_returns_them(tmp_path: Path):
    frames = _frames(np.random.default_rng(1))
    digest = _write_partition(tmp_path / "p0000", frames)
    assert digest == sha256_file(tmp_path / "p0000" / "points.bin")
    assert (tmp_path / "p0000" / "points.bin").stat().st_size == POINT_DTYPE.itemsize * sum(map(len, frames.values()))
    reader = TargetsReader(tmp_path, "p0000")
    for tok, pts in frames.items():
        xyz, inten, ring = reader.points(tok)
        assert xyz.flags.c_contiguous and xyz.dtype == np.float32 and xyz.shape == (len(pts), 3)
        np.testing.assert_array_equal(xyz, pts.xyz)
        np.testing.assert_array_equal(inten, pts.intensity)
        np.testing.assert_array_equal(ring, pts.ring)
        own = reader.points(tok, current_only=True)[0]
        np.testing.assert_array_equal(own, pts.xyz[:len(pts) // 2])
    with pytest.raises(KeyError, match="quarantined"):
        reader.points("sdbad")


def test_reader_names_a_points_file_shorter_than_its_index(tmp_path: Path):
    _write_partition(tmp_path / "p0000", _frames(np.random.default_rng(2)))
    path = tmp_path / "p0000" / "points.bin"
    path.write_bytes(path.read_bytes()[:-14])
    with pytest.raises(DataError, match="shorter than its index"):
        TargetsReader(tmp_path, "p0000").points("sd3")
