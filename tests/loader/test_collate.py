"""collate: fixed-size arrays stacked, variable point sets as offsets or padding + mask."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.loader import ShardDataset, collate


@pytest.fixture(scope="module")
def samples(shard_dir):
    return list(ShardDataset(shard_dir, recipe="joint", conversation=False))[:3]


def test_offsets_mode_concatenates_points(samples):
    b = collate(samples)
    assert b["batch_size"] == 3 and b["images"].shape == (3, 6, 8, 16, 3) and b["lidar2img"].shape == (3, 6, 4, 4)
    assert b["__key__"] == [s["__key__"] for s in samples] and b["cams"][0][0] == "CAM_FRONT"
    assert len(b["frames"]) == 4
    for k, fr in enumerate(b["frames"]):
        assert fr["can_bus"].shape == (3, 18) and fr["valid"].dtype == bool
        lengths = [len(s["frames"][k]["points"]) for s in samples]
        assert fr["offsets"].tolist() == np.concatenate([[0], np.cumsum(lengths)]).tolist()
        for i, s in enumerate(samples):
            rows = slice(fr["offsets"][i], fr["offsets"][i + 1])
            assert np.array_equal(fr["points"][rows], s["frames"][k]["points"])
            assert np.array_equal(fr["ray_depth"][rows], s["frames"][k]["ray_depth"])
    assert b["plan"]["waypoints"].shape == (3, 6, 3) and b["plan"]["command"].tolist() == [2, 2, 2]


def test_pad_mode_pads_with_a_mask(samples):
    b = collate(samples, points="pad")
    fr = b["frames"][0]
    lengths = [len(s["frames"][0]["points"]) for s in samples]
    assert fr["points"].shape == (3, max(lengths), 5) and fr["point_mask"].sum(axis=1).tolist() == lengths
    for i, s in enumerate(samples):
        assert np.array_equal(fr["points"][i, :lengths[i]], s["frames"][0]["points"])
        assert not fr["points"][i, lengths[i]:].any()
    with pytest.raises(ValueError, match="points mode"):
        collate(samples, points="ragged")


def test_as_torch_gives_tensors(samples):
    torch = pytest.importorskip("torch", reason="torch is optional")
    b = collate(samples, as_torch=True)
    assert isinstance(b["images"], torch.Tensor) and b["images"].dtype == torch.uint8
    assert isinstance(b["frames"][1]["points"], torch.Tensor) and isinstance(b["__key__"], list)
