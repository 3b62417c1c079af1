"""Camera JPEG checks (structure and size, without a full decode), decoding and optional re-encoding.

`jpeg_size(data)` walks the JPEG markers from SOI to the first SOF and requires an EOI at the end,
so a zero-byte, truncated or non-JPEG file is a `DataError` naming file, channel and sample.
Re-encoding (ShardsConfig.image_size) uses opencv with fixed parameters, so it is reproducible
for a given opencv build; the intrinsics are scaled to match (`scale_intrinsics`).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

import numpy as np

from pipeline.errors import DataError

log = logging.getLogger(__name__)

_SOF_MARKERS = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})
_TAIL_SLACK = 64  # bytes after EOI tolerated (some encoders pad)


class JpegProblem(ValueError):
    """A structural JPEG problem (turned into DataError by `check_jpeg`)."""


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from the SOF header; raises JpegProblem when the bytes are not a whole JPEG."""
    if len(data) == 0:
        raise JpegProblem("zero-byte JPEG")
    if data[:2] != b"\xff\xd8":
        raise JpegProblem("not a JPEG (no SOI marker)")
    if b"\xff\xd9" not in data[-(_TAIL_SLACK + 2):]:
        raise JpegProblem("truncated JPEG (no EOI marker at the end)")
    pos, n = 2, len(data)
    while pos + 4 <= n:
        if data[pos] != 0xFF:
            raise JpegProblem(f"corrupt JPEG marker at byte {pos}")
        marker = data[pos + 1]
        if marker == 0xFF:
            pos += 1
            continue
        if marker in _STANDALONE:
            pos += 2
            continue
        length = int.from_bytes(data[pos + 2:pos + 4], "big")
        if length < 2 or pos + 2 + length > n:
            raise JpegProblem(f"truncated JPEG segment at byte {pos}")
        if marker in _SOF_MARKERS:
            if length < 7:
                raise JpegProblem("short SOF segment")
            height = int.from_bytes(data[pos + 5:pos + 7], "big")
            width = int.from_bytes(data[pos + 7:pos + 9], "big")
            if width == 0 or height == 0:
                raise JpegProblem(f"JPEG with zero size {width}x{height}")
            return width, height
        if marker == 0xDA:
            break
        pos += 2 + length
    raise JpegProblem("JPEG without a frame header (SOF)")


def check_jpeg(data: bytes, *, file: str, channel: str, token: str,
               expected: tuple[int, int] | None = None) -> tuple[int, int]:
    """Structural check of one camera JPEG; DataError names the file, the channel and the sample."""
    try:
        size = jpeg_size(data)
    except JpegProblem as err:
        raise DataError(f"bad camera JPEG: {err}", file=file, record=token, field=channel) from None
    if expected is not None and tuple(expected) != size:
        raise DataError("camera JPEG size differs from the table", file=file, record=token, field=channel,
                        detail=f"{size[0]}x{size[1]} on disk, {expected[0]}x{expected[1]} in the table")
    return size


def read_camera(path: Path, *, rel: str, channel: str, token: str,
                expected: tuple[int, int] | None = None) -> tuple[bytes, tuple[int, int]]:
    """Read and check one camera file: (bytes, (W, H))."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise DataError("camera JPEG missing", file=rel, record=token, field=channel) from None
    except OSError as err:
        raise DataError("camera JPEG unreadable", file=rel, record=token, field=channel, detail=str(err)) from None
    return data, check_jpeg(data, file=rel, channel=channel, token=token, expected=expected)


def check_same_size(sizes: Sequence[tuple[int, int]], channels: Sequence[str], files: Sequence[str],
                    token: str) -> None:
    """All six cameras must share one size (HERMES stacks them); names the odd camera(s)."""
    sizes = [tuple(s) for s in sizes]
    common = max(sorted(set(sizes)), key=sizes.count)   # the majority size is the reference
    ref = channels[sizes.index(common)]
    for size, channel, file in zip(sizes, channels, files):
        if size != common:
            raise DataError("camera JPEG size differs from the other cameras", file=file, record=token,
                            field=channel, detail=f"{size[0]}x{size[1]} vs {common[0]}x{common[1]} ({ref})")


def decode_jpeg(data: bytes) -> np.ndarray:
    """Full decode (BGR uint8 HxWx3); JpegProblem when opencv cannot decode it."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise JpegProblem("opencv cannot decode the JPEG")
    return img


def reencode_jpeg(data: bytes, size: tuple[int, int], quality: int) -> bytes:
    """Resize to (W, H) with INTER_AREA and encode as baseline JPEG at `quality`."""
    import cv2

    img = decode_jpeg(data)
    if (img.shape[1], img.shape[0]) != tuple(size):
        img = cv2.resize(img, tuple(int(v) for v in size), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality),
                                         int(cv2.IMWRITE_JPEG_OPTIMIZE), 0,
                                         int(cv2.IMWRITE_JPEG_PROGRESSIVE), 0])
    if not ok:
        raise RuntimeError("opencv failed to encode a JPEG")
    return buf.tobytes()


def scale_intrinsics(K: np.ndarray, src: tuple[int, int], dst: tuple[int, int]) -> np.ndarray:
    """Scale (..., 3, 3) intrinsics for a resize from src (W, H) to dst (W, H)."""
    K = np.array(K, dtype=np.float64, copy=True)
    sx, sy = dst[0] / src[0], dst[1] / src[1]
    K[..., 0, :] *= sx
    K[..., 1, :] *= sy
    return K


def lidar2img_from_intrinsics(K: np.ndarray, lidar2cam: np.ndarray) -> np.ndarray:
    """pad4(K) @ lidar2cam for (..., 3, 3) K and (..., 4, 4) lidar2cam."""
    pad = np.zeros(K.shape[:-2] + (4, 4), dtype=np.float64)
    pad[..., :3, :3] = K
    pad[..., 3, 3] = 1.0
    return pad @ np.asarray(lidar2cam, np.float64)
