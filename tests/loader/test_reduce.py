"""Reduced-size decoding (JPEG DCT scaling): images at 1/k size, calibration scaled to match."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.loader import ShardDataset


def _project(lidar2img: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    h = np.c_[xyz, np.ones(len(xyz))] @ lidar2img.T
    return h[:, :2] / h[:, 2:3]


@pytest.mark.parametrize("k", [2, 4])
def test_reduced_images_and_calibration_agree(built, k):
    split = Path(built.ctx.out)
    full = next(iter(ShardDataset(split, recipe="joint", conversation=False)))
    small = next(iter(ShardDataset(split, recipe="joint", conversation=False, image_reduce=k)))
    n, h, w, _ = full["images"].shape
    assert small["images"].shape == (n, -(-h // k), -(-w // k), 3)
    xyz = full["frames"][0]["points"][:, :3].astype(np.float64)
    for cam in range(6):
        uv_full = _project(full["lidar2img"][cam], xyz)
        uv_small = _project(small["lidar2img"][cam], xyz)
        np.testing.assert_allclose(uv_small, uv_full / k, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(small["lidar2cam"], full["lidar2cam"])
    # the reduced image is the full one downscaled: mean colours agree
    assert abs(float(small["images"].mean()) - float(full["images"].mean())) < 3.0


def test_unsupported_reduce_factor_is_refused(built):
    with pytest.raises(ValueError, match="image_reduce"):
        ShardDataset(Path(built.ctx.out), recipe="joint", image_reduce=3)
