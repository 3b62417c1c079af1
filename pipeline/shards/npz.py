"""Fast reading of the shards' deterministic .npz members (ZIP_STORED `.npy` files, no pickle).

`np.load` of a zip opens every member through `zipfile` (several Python-level reads per member) and
parses each `.npy` header with `ast.literal_eval`; for the ~20 small arrays of a keyframe sample
that costs more than copying its 1.6 MB of points. `arrays_from_npz` walks the local file headers
of a stored zip directly, checks each member's CRC-32 and size, parses the `.npy` header once per
distinct header (the fixed-shape members repeat from sample to sample) and copies each array out
of the member bytes (the result is writable and does not keep the shard bytes alive).
Anything it does not handle (deflated members, zip64, data descriptors, Fortran order, object
dtypes) goes to `np.load(..., allow_pickle=False)` unchanged, so the result is always the same.
"""

from __future__ import annotations

import ast
import functools
import io
import struct
import zlib
from typing import Any

import numpy as np

_LOCAL = struct.Struct("<4sHHHHHIIIHH")     # local file header (30 bytes)
_LOCAL_SIG = b"PK\x03\x04"
_NPY_MAGIC = b"\x93NUMPY"


class _Unusual(Exception):
    """This member layout is not the plain stored one: use np.load."""


def arrays_from_npz(data: bytes) -> dict[str, np.ndarray]:
    """{name: array} of an .npz (allow_pickle=False semantics); raises what np.load raises on bad bytes."""
    try:
        return _stored_members(data)
    except _Unusual:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}


def _stored_members(data: bytes) -> dict[str, np.ndarray]:
    view = memoryview(data)
    out: dict[str, np.ndarray] = {}
    pos = 0
    while data.startswith(_LOCAL_SIG, pos):
        if pos + _LOCAL.size > len(data):
            raise _Unusual
        (_, _, flags, method, _, _, crc, csize, usize, nlen, xlen) = _LOCAL.unpack_from(data, pos)
        if method != 0 or flags & 0x08 or csize != usize or csize == 0xFFFFFFFF:
            raise _Unusual
        start = pos + _LOCAL.size + nlen + xlen
        end = start + csize
        if end > len(data):
            raise _Unusual
        name = bytes(view[pos + _LOCAL.size:pos + _LOCAL.size + nlen]).decode("utf-8")
        member = view[start:end]
        if zlib.crc32(member) != crc:
            raise _Unusual                  # np.load reports the bad CRC in its own words
        key = name[:-4] if name.endswith(".npy") else name
        out[key] = _array_from_npy(member)
        pos = end
    if not out or not data.startswith(b"PK\x01\x02", pos):   # then the central directory
        raise _Unusual
    return out


def _array_from_npy(member: memoryview) -> np.ndarray:
    if bytes(member[:6]) != _NPY_MAGIC or len(member) < 10:
        raise _Unusual
    major = member[6]
    if major == 1:
        hlen, hstart = struct.unpack_from("<H", member, 8)[0], 10
    elif major in (2, 3):
        hlen, hstart = struct.unpack_from("<I", member, 8)[0], 12
    else:
        raise _Unusual
    dtype, shape = _header(bytes(member[hstart:hstart + hlen]))
    count = int(np.prod(shape, dtype=np.int64))
    body = member[hstart + hlen:]
    if len(body) != count * dtype.itemsize:
        raise _Unusual
    return np.frombuffer(body, dtype=dtype, count=count).reshape(shape).copy()


@functools.lru_cache(maxsize=256)
def _header(text: bytes) -> tuple[np.dtype, tuple[int, ...]]:
    """(dtype, shape) of a C-order, non-object `.npy` header; cached per distinct header."""
    try:
        d: Any = ast.literal_eval(text.decode("latin1"))
    except (ValueError, SyntaxError):
        raise _Unusual from None
    if not isinstance(d, dict) or d.get("fortran_order") is not False or not isinstance(d.get("shape"), tuple):
        raise _Unusual
    try:
        dtype = np.lib.format.descr_to_dtype(d["descr"])
    except (KeyError, TypeError, ValueError):
        raise _Unusual from None
    if dtype.hasobject or not all(isinstance(n, int) and n >= 0 for n in d["shape"]):
        raise _Unusual
    return dtype, d["shape"]
