"""The loader's fast paths give exactly what the plain ones give: tar stream parsing, .npz reading,
member decoding, RGB JPEG decoding, float32 rays, and the lazily built align variants."""

from __future__ import annotations

import hashlib
import io
import tarfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

from pipeline.constants import CAMERAS
from pipeline.loader import ShardDataset
from pipeline.shards.npz import arrays_from_npz
from pipeline.loader.recipes import RecipeOptions, frame_from_lidar, images_from_jpegs
from pipeline.loader.sources import iter_tar_samples, resolve
from pipeline.loader.tarstream import HashingReader, TarProblem, iter_members
from pipeline.shards.format import decode_sample


def _same(a, b) -> None:
    assert type(a) is type(b)
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    else:
        assert a == b


def _np_load(data: bytes) -> dict:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_fast_npz_decoding_equals_np_load(shard_dir, monkeypatch):
    import pipeline.shards.format as fmt

    shardset = resolve(str(shard_dir))
    n = 0
    for info in shardset.shards:
        for _, raw in iter_tar_samples(info):
            fast = decode_sample(raw)
            with monkeypatch.context() as m:
                m.setattr(fmt, "load_npz", _np_load)
                plain = decode_sample(raw)
            _same(fast, plain)
            assert all(a.flags.writeable for a in fast["lidar"].values())
            n += 1
    assert n == shardset.total == 46


def _npz(compressed: bool = False, **arrays) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


def test_npz_reader_matches_np_load_and_falls_back():
    arrays = {"xyz": np.arange(30, dtype=np.float32).reshape(10, 3), "mask": np.array([True, False]),
              "command": np.array(2, np.int64), "empty": np.zeros((0, 3), np.float32),
              "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3))}
    for compressed in (False, True):
        got = arrays_from_npz(_npz(compressed, **arrays))
        assert got.keys() == arrays.keys()
        for k, v in arrays.items():
            assert got[k].dtype == v.dtype and got[k].shape == v.shape and np.array_equal(got[k], v)


def test_npz_reader_refuses_what_np_load_refuses():
    data = bytearray(_npz(xyz=np.arange(300, dtype=np.float32)))
    data[200] ^= 0xFF                                   # inside the member: CRC-32 mismatch
    with pytest.raises(zipfile.BadZipFile):
        arrays_from_npz(bytes(data))
    with pytest.raises(ValueError, match="pickle"):
        arrays_from_npz(_npz(obj=np.array([{"a": 1}], dtype=object)))
    with pytest.raises((zipfile.BadZipFile, ValueError, OSError, EOFError)):
        arrays_from_npz(_npz(xyz=np.arange(300, dtype=np.float32))[:100])


def _tar(members: list[tuple[str, bytes]], fmt: int, with_dir: bool = True) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=fmt) as tar:
        if with_dir:
            d = tarfile.TarInfo("some/dir")
            d.type = tarfile.DIRTYPE
            tar.addfile(d)
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


@pytest.mark.parametrize("fmt", [tarfile.USTAR_FORMAT, tarfile.GNU_FORMAT, tarfile.PAX_FORMAT])
def test_tar_stream_reader_matches_tarfile(fmt):
    long = "d" * 120 + "/" if fmt != tarfile.USTAR_FORMAT else "dir/"
    members = [(f"{long}k{i:03d}.{ext}", bytes([i]) * (i * 700 + 3)) for i in range(5) for ext in ("a.npz", "b.json")]
    members.append(("plain.txt", b""))
    data = _tar(members, fmt)
    reader = HashingReader(io.BytesIO(data))
    assert list(iter_members(reader)) == members
    reader.drain()
    assert reader.nbytes == len(data) and reader.sha.hexdigest() == hashlib.sha256(data).hexdigest()


def test_tar_stream_reader_reports_truncation_and_bad_headers():
    data = _tar([("k.a.bin", b"x" * 5000), ("k.b.bin", b"y" * 10)], tarfile.USTAR_FORMAT, with_dir=False)
    for cut in (100, 512 + 2000, 512 + 5120 + 512):     # in a header, in a payload, before the end blocks
        with pytest.raises(TarProblem, match="truncated"):
            list(iter_members(HashingReader(io.BytesIO(data[:cut]))))
    import gzip

    with pytest.raises(TarProblem, match="compressed"):
        list(iter_members(HashingReader(io.BytesIO(gzip.compress(data)))))
    bad = bytearray(data)
    bad[0] ^= 0x20                                       # name byte: header checksum no longer matches
    with pytest.raises(TarProblem, match="bad tar header"):
        list(iter_members(HashingReader(io.BytesIO(bytes(bad)))))


def _real_jpegs(real_root: Path) -> dict[str, bytes]:
    found = {}
    for cam in CAMERAS:
        files = sorted((real_root / "nuscenes" / "samples" / cam).glob("*.jpg"))
        if not files:
            pytest.skip(f"no real {cam} JPEG under {real_root}/nuscenes/samples")
        found[cam] = files[0].read_bytes()
    return found


@pytest.mark.parametrize("reduce", [1, 4])
def test_rgb_decode_equals_bgr_plus_cvtcolor_on_real_images(real_root, reduce):
    import cv2

    from pipeline.loader.recipes import REDUCE_FLAGS

    jpegs = _real_jpegs(real_root)
    got = images_from_jpegs(jpegs, "tok", reduce)
    flag = getattr(cv2, REDUCE_FLAGS[reduce])
    want = np.stack([cv2.cvtColor(cv2.imdecode(np.frombuffer(jpegs[c], np.uint8), flag), cv2.COLOR_BGR2RGB)
                     for c in CAMERAS])
    assert got.shape == want.shape and got.shape[1:] == (900 // reduce, 1600 // reduce, 3)
    assert np.array_equal(got, want)


def test_float32_rays_agree_with_the_float64_norm():
    rng = np.random.default_rng(0)
    xyz = (rng.normal(size=(5000, 3)) * rng.uniform(0.5, 80, size=(5000, 1))).astype(np.float32)
    xyz[7] = 0.0
    lidar = {"xyz": xyz, "intensity": rng.integers(0, 256, 5000).astype(np.uint8),
             "ring": rng.integers(0, 32, 5000).astype(np.uint8), "offsets": np.array([0, 5000]),
             "frame_of_slot": np.array([0, 0, 0, 0])}
    fr = frame_from_lidar(lidar, 2, RecipeOptions())
    depth64 = np.linalg.norm(xyz.astype(np.float64), axis=1)
    assert fr["ray_depth"].dtype == np.float32 and fr["ray_dir"].dtype == np.float32
    assert np.allclose(fr["ray_depth"], depth64, rtol=3e-7, atol=0)
    assert np.array_equal(fr["ray_dir"][7], np.zeros(3, np.float32)) and fr["ray_depth"][7] == 0
    ok = depth64 > 0
    assert np.allclose(fr["ray_dir"][ok], xyz[ok] / depth64[ok, None], rtol=0, atol=1e-6)
    assert np.array_equal(fr["points"][:, 3], lidar["intensity"]) and np.array_equal(fr["points"][:, 4], lidar["ring"])
    scaled = frame_from_lidar(lidar, 0, RecipeOptions(scale_depth=True))
    assert np.allclose(scaled["ray_depth"], depth64 / 51.2, rtol=1e-6)


def test_align_variants_share_the_decode_read_only_and_own_their_masked_copy(shard_dir):
    group = [s for s in ShardDataset(shard_dir, recipe="align") if s["token"] == "s01k002"]
    assert sorted(s["masked_cam"] for s in group) == list(range(-1, 6))
    full = next(s for s in group if s["masked_cam"] == -1)
    assert not full["images"].flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        full["images"][0, 0, 0, 0] = 1
    masked = [s for s in group if s["masked_cam"] >= 0]
    assert all(s["images"].flags.writeable for s in masked)
    assert len({id(s["images"]) for s in masked}) == 6                   # one array per variant
    before = [s["images"].copy() for s in masked]
    full_before = full["images"].copy()
    masked[0]["images"][:] = 77                                          # a consumer writes in place
    for s, b in zip(masked[1:], before[1:]):
        assert np.array_equal(s["images"], b)                            # its siblings are untouched
    assert np.array_equal(full["images"], full_before)
