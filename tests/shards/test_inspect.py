"""inspect: one PNG per sample with the camera grid, the BEV and the text panel."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pipeline.cli import main
from pipeline.shards.format import decode_sample
from pipeline.shards.inspect import BEV_PX, TILE_W, project, render_sample

from .conftest import keyframe_members, token


def test_inspect_writes_png_for_key(shard_set: Path, tmp_path: Path, capsys):
    out = tmp_path / "s.png"
    assert main(["inspect", str(shard_set), "--key", token(3), "--out", str(out)]) == 0
    assert token(3) in capsys.readouterr().out
    img = cv2.imread(str(out))
    assert img.shape[1] == 3 * TILE_W and img.shape[0] > BEV_PX
    assert main(["inspect", str(shard_set), "--key", "nope", "--out", str(out)]) == 2


def test_first_sample_by_default(shard_set: Path, tmp_path: Path, capsys):
    assert main(["inspect", str(shard_set.parent), "--out", str(tmp_path / "f.png")]) == 0
    assert token(0) in capsys.readouterr().out


def test_projection_matches_lidar2img():
    xyz = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, -5.0]], np.float32)   # one in front, one behind
    K = np.array([[100.0, 0, 32], [0, 100.0, 18], [0, 0, 1]])
    l2i = np.eye(4)
    l2i[:3, :3] = K
    uv, depth = project(xyz, l2i)
    np.testing.assert_allclose(uv, [[32.0, 18.0]])
    np.testing.assert_allclose(depth, [10.0])


def test_render_draws_points_and_text():
    sample = decode_sample(keyframe_members(1))
    picture = render_sample(sample)
    bev = picture[-BEV_PX:, :BEV_PX]
    assert (bev.reshape(-1, 3) == (0, 0, 255)).all(axis=1).sum() > 0    # red plan trajectory drawn
    text = picture[-BEV_PX:, BEV_PX:]
    assert text.max() > 200                                             # some text drawn


def test_render_sweep_sample_without_ego_or_text():
    from .conftest import sweep_members

    picture = render_sample(decode_sample(sweep_members(2)))
    assert picture.shape[1] == 3 * TILE_W
    bev = picture[-BEV_PX:, :BEV_PX]
    assert (bev.reshape(-1, 3) == (255, 255, 255)).all(axis=1).sum() > 10   # frame-0 points drawn white
