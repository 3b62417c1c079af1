"""The copy-free write paths (TarStream, npz_bytes, balanced assignment) give the bytes of the plain ones."""

from __future__ import annotations

import hashlib
import io
import tarfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

from pipeline.files import sha256_file
from pipeline.shards import format as fmt
from pipeline.shards import writer


def _tarfile_reference(samples: list[tuple[str, dict[str, bytes]]]) -> bytes:
    """What write_shard wrote before TarStream: tarfile's own ustar writer."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for key, members in samples:
            for name in sorted(members):
                tar.addfile(writer._tarinfo(f"{key}.{name}", len(members[name])), io.BytesIO(members[name]))
    return buf.getvalue()


def _npz_reference(arrays: dict[str, np.ndarray]) -> bytes:
    """What npz_bytes wrote before streaming: write_array into a buffer, then ZipFile.writestr."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            arr = np.array(arrays[name], order="C", copy=False)
            body = io.BytesIO()
            np.lib.format.write_array(body, arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            zf.writestr(info, body.getvalue())
    return buf.getvalue()


def _samples(rng: np.random.Generator) -> list[tuple[str, dict[str, bytes]]]:
    sizes = [0, 1, 511, 512, 513, 10240, 70_001]
    out = []
    for i in range(6):
        members = {f"m{j}.bin": rng.integers(0, 256, int(rng.choice(sizes)), dtype=np.uint8).tobytes()
                   for j in range(3)}
        members["meta.json"] = b'{"i":%d}' % i
        out.append(("k" * (30 + 10 * i) + str(i), members))      # keys up to the ustar name limit
    return out


def test_tar_stream_is_byte_identical_to_tarfile_and_hashes_what_it_wrote(tmp_path: Path):
    samples = _samples(np.random.default_rng(3))
    info = writer.write_shard(tmp_path / "s.tar", samples)
    data = (tmp_path / "s.tar").read_bytes()
    assert data == _tarfile_reference(samples)
    assert info.sha256 == sha256_file(tmp_path / "s.tar") == hashlib.sha256(data).hexdigest()
    assert info.size == len(data) and len(data) % tarfile.RECORDSIZE == 0
    assert info.nsamples == len(samples) and writer.read_shard(tmp_path / "s.tar") == \
        [(k, dict(sorted(m.items()))) for k, m in samples]


def test_tar_stream_of_a_single_tiny_sample_is_one_record(tmp_path: Path):
    samples = [("a", {"meta.json": b"{}"})]
    info = writer.write_shard(tmp_path / "t.tar", samples)
    assert (tmp_path / "t.tar").read_bytes() == _tarfile_reference(samples)
    assert info.size == tarfile.RECORDSIZE


@pytest.mark.parametrize("arrays", [
    {"xyz": np.random.default_rng(0).normal(size=(1000, 3)).astype(np.float32),
     "intensity": np.arange(1000, dtype=np.uint8), "offsets": np.array([0, 400, 1000], np.int64)},
    {"command": np.asarray(2, dtype=np.int64), "mask": np.array([True, False, True]),
     "empty": np.zeros((0, 3), np.float32)},
    {"fortran": np.asfortranarray(np.arange(12.0).reshape(3, 4)), "strided": np.arange(20.0)[::3],
     "big_endian": np.arange(5, dtype=">i4"), "list": [[1.0, 2.0], [3.0, 4.0]]},
])
def test_npz_bytes_are_the_bytes_of_write_array_and_writestr(arrays):
    data = fmt.npz_bytes(arrays)
    assert data == _npz_reference(arrays)
    back = fmt.load_npz(data)
    assert sorted(back) == sorted(arrays)
    for k, v in arrays.items():
        np.testing.assert_array_equal(back[k], np.asarray(v))


def test_assignment_spreads_samples_evenly_within_the_limits():
    tokens = [f"{i:032x}" for i in range(200)]
    cut = writer.assign_shards(tokens, [10] * 200, seed=0, max_samples=64, max_bytes=10**9)
    assert [len(s) for s in cut] == [50, 50, 50, 50]          # not 64/64/64/8
    assert sorted(t for s in cut for t in s) == tokens
    odd = writer.assign_shards(tokens[:101], [10] * 101, seed=0, max_samples=8, max_bytes=10**9)
    assert len(odd) == 13 and max(map(len, odd)) == 8 and min(map(len, odd)) == 7
    by_bytes = writer.assign_shards(tokens[:30], [10] * 30, seed=0, max_samples=64, max_bytes=100)
    assert len(by_bytes) == 3 and all(len(s) == 10 for s in by_bytes)   # bytes decide the count, spread evenly
    uneven = writer.assign_shards(tokens[:20], [10] * 10 + [60] * 10, seed=0, max_samples=64, max_bytes=100)
    assert sorted(t for s in uneven for t in s) == tokens[:20]
    assert all(sum(10 if t in tokens[:10] else 60 for t in s) <= 100 or len(s) == 1 for s in uneven)
