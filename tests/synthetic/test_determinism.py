"""Same arguments -> byte-identical output; realistic mode sizes; the CLI verb."""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np

from pipeline.synthetic import generate


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_arguments_give_identical_bytes(tmp_path):
    kw = dict(scenes=3, keyframes=2, image_size=(160, 90), seed=7, text=False)
    a = generate(tmp_path / "a", **kw)
    b = generate(tmp_path / "b", **kw)
    ha, hb = _hashes(tmp_path / "a"), _hashes(tmp_path / "b")
    assert len(ha) > 100 and ha == hb
    assert not any(Path(k).name.startswith(".") for k in ha)  # no temp files left
    assert a["sample_tokens"] == b["sample_tokens"]
    assert all(len(t) == 32 and int(t, 16) >= 0 for t in a["sample_tokens"])
    c = generate(tmp_path / "c", **{**kw, "seed": 8})
    assert c["sample_tokens"] != a["sample_tokens"]
    assert _hashes(tmp_path / "c") != ha


def test_realistic_mode_full_size_jpegs_and_dense_sweeps(tmp_path):
    res = generate(tmp_path, scenes=1, keyframes=1, realistic=True, text=False)
    root = Path(res["dataroot"])
    jpgs = sorted((root / "samples").glob("CAM_*/*.jpg"))
    assert len(jpgs) == 6
    import cv2

    for p in jpgs:
        assert 100_000 <= p.stat().st_size <= 220_000, (p.name, p.stat().st_size)
        assert cv2.imread(str(p)).shape == (900, 1600, 3)
    (lidar,) = (root / "samples" / "LIDAR_TOP").glob("*.pcd.bin")
    pts = np.fromfile(lidar, dtype=np.float32).reshape(-1, 5)
    assert 30_000 <= len(pts) <= 40_000
    # like the real keyframe (8,526 of 34,688): about a quarter are ego-body returns inside the ego box
    x, y = pts[:, 0], pts[:, 1]
    ego = (np.abs(x) <= 0.8) & (y >= -1.5) & (y <= 2.5)
    assert 0.2 <= ego.mean() <= 0.3


def test_fixture_cli_writes_and_prints(tmp_path, capsys):
    from pipeline.commands import fixture

    parser = argparse.ArgumentParser()
    fixture.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["fixture", str(tmp_path / "w"), "--scenes", "2", "--keyframes", "2",
                              "--image-size", "64x36", "--no-text", "--no-blobs", "--seed", "3"])
    assert args.image_size == (64, 36)
    assert fixture.run(args) == 0
    out = capsys.readouterr().out
    assert "2 scenes" in out and "4 keyframes" in out and str(tmp_path / "w" / "nuscenes") in out
    assert (tmp_path / "w" / "nuscenes" / "v1.0-mini" / "sample_data.json").is_file()
    assert not (tmp_path / "w" / "nuscenes" / "samples").exists()
    bad = parser.parse_known_args(["fixture", "x", "--image-size", "64x36"])[0]
    assert bad.image_size == (64, 36)
    try:
        parser.parse_args(["fixture", "x", "--image-size", "huge"])
    except SystemExit as exc:
        assert exc.code == 2
    else:
        raise AssertionError("a bad --image-size was accepted")


def test_fixture_help_documents_every_option():
    from pipeline.commands import fixture

    parser = argparse.ArgumentParser()
    sub = fixture.add_parser(parser.add_subparsers(dest="command"))
    text = sub.format_help()
    for flag in ("--version", "--scenes", "--keyframes", "--image-size", "--seed", "--realistic", "--no-blobs",
                 "--no-text"):
        assert flag in text
    helps = {a.dest: a.help for a in sub._actions}
    assert all(helps[d] for d in ("out", "version", "scenes", "keyframes", "image_size", "seed", "realistic",
                                  "no_blobs", "no_text"))
