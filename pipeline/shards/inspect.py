"""Draw one shard sample as a PNG (opencv/numpy only).

Top: the six cameras (front row FRONT_LEFT, FRONT, FRONT_RIGHT; back row BACK_LEFT, BACK, BACK_RIGHT)
with frame-0 LiDAR points projected through `lidar2img`, coloured by depth. Bottom left: a bird's-eye
view of the ray targets of every frame mapped into frame 0 (`lidar0_from_lidark`) and the future ego
trajectory (plan waypoints, ego frame -> LiDAR frame 0). Bottom right: the text (conversation,
captions, masked variants) drawn with cv2.putText.
"""

from __future__ import annotations

import json
import logging
import textwrap
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pipeline.constants import CAMERAS
from pipeline.errors import PipelineError
from pipeline.files import atomic_write_bytes
from pipeline.shards.format import decode_sample, frame_points
from pipeline.shards.images import decode_jpeg
from pipeline.shards.verify import iter_samples, set_dirs_of

log = logging.getLogger(__name__)

TILE_W = 480
BEV_PX = 640
BEV_RANGE = 51.2
GRID = (("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"), ("CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"))
FRAME_COLOURS = ((255, 255, 255), (0, 200, 255), (0, 255, 0), (255, 80, 255))  # BGR, frames 0..3


def find_sample(path: Path, key: str | None = None) -> tuple[str, str, dict[str, bytes]]:
    """(shard name, key, members) of sample `key` (or the first sample) under a set or split dir."""
    for set_dir in set_dirs_of(Path(path)):
        index = json.loads((set_dir / "index.json").read_text())
        for entry in index.get("shardlist", []):
            for k, members in iter_samples(set_dir / entry["url"]):
                if key is None or k == key:
                    return entry["url"], k, members
    raise PipelineError(f"sample {key!r} not found under {path}" if key else f"no sample under {path}")


def depth_colours(depth: np.ndarray, max_depth: float = 60.0) -> np.ndarray:
    """(N, 3) uint8 BGR colours from a jet map of depth (near red, far blue)."""
    import cv2

    if len(depth) == 0:
        return np.zeros((0, 3), np.uint8)
    v = np.clip(255 - depth / max_depth * 255, 0, 255).astype(np.uint8).reshape(-1, 1)
    return cv2.applyColorMap(v, cv2.COLORMAP_JET).reshape(-1, 3)


def project(xyz: np.ndarray, lidar2img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) and depths (N,) of the points in front of the camera."""
    hom = np.concatenate([xyz.astype(np.float64), np.ones((len(xyz), 1))], axis=1) @ lidar2img.T
    depth = hom[:, 2]
    front = depth > 0.1
    uv = hom[front, :2] / depth[front, None]
    return uv, depth[front]


def camera_tile(jpeg: bytes, xyz: np.ndarray, lidar2img: np.ndarray, name: str) -> np.ndarray:
    import cv2

    img = decode_jpeg(jpeg)
    h, w = img.shape[:2]
    scale = TILE_W / w
    tile = cv2.resize(img, (TILE_W, max(1, int(round(h * scale)))), interpolation=cv2.INTER_AREA)
    uv, depth = project(xyz, lidar2img)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    colours = depth_colours(depth[inside])
    for (u, v), c in zip((uv[inside] * scale).astype(int), colours):
        cv2.circle(tile, (int(u), int(v)), 1, tuple(int(x) for x in c), -1)
    label = f"{name} ({int(inside.sum())} pts)"
    (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    cv2.rectangle(tile, (2, 2), (10 + tw, 10 + th), (0, 0, 0), -1)
    cv2.putText(tile, label, (6, 6 + th), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def _bev_pixels(xy: np.ndarray) -> np.ndarray:
    s = BEV_PX / (2 * BEV_RANGE)
    return np.stack([BEV_PX / 2 + xy[:, 0] * s, BEV_PX / 2 - xy[:, 1] * s], axis=1).astype(int)


def bev_panel(sample: Mapping[str, Any]) -> np.ndarray:
    """Bird's-eye view in LiDAR frame 0 (x right, y up = forward): every frame's points + the plan."""
    import cv2

    img = np.zeros((BEV_PX, BEV_PX, 3), np.uint8)
    lidar, ego = sample["lidar"], sample.get("ego")
    slots = len(lidar["frame_of_slot"])
    for k in reversed(range(slots)):
        xyz = frame_points(lidar, k).astype(np.float64)
        if ego is not None:
            xyz = xyz @ ego["lidar0_from_lidark"][k][:3, :3].T + ego["lidar0_from_lidark"][k][:3, 3]
        px = _bev_pixels(xyz[:, :2])
        ok = (px[:, 0] >= 0) & (px[:, 0] < BEV_PX) & (px[:, 1] >= 0) & (px[:, 1] < BEV_PX)
        img[px[ok, 1], px[ok, 0]] = FRAME_COLOURS[k % len(FRAME_COLOURS)]
    if ego is not None and "plan" in sample:
        _draw_plan(img, sample["plan"], np.linalg.inv(ego["lidar2ego"][0]))
    cv2.drawMarker(img, (BEV_PX // 2, BEV_PX // 2), (0, 0, 255), cv2.MARKER_TRIANGLE_UP, 12, 2)
    legend = "BEV frame 0: " + " ".join(f"f{k}" for k in range(slots))
    cv2.putText(img, legend, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _draw_plan(img: np.ndarray, plan: Mapping[str, np.ndarray], lidar_from_ego: np.ndarray) -> None:
    import cv2

    wp = np.asarray(plan["waypoints"], np.float64)
    mask = np.asarray(plan["mask"], bool)
    ego_xyz = np.concatenate([np.zeros((1, 3)), np.c_[wp[mask, :2], np.zeros(int(mask.sum()))]])
    lid = ego_xyz @ lidar_from_ego[:3, :3].T + lidar_from_ego[:3, 3]
    px = _bev_pixels(lid[:, :2])
    cv2.polylines(img, [px.reshape(-1, 1, 2).astype(np.int32)], False, (0, 0, 255), 2, cv2.LINE_AA)
    for p in px[1:]:
        cv2.circle(img, (int(p[0]), int(p[1])), 4, (0, 0, 255), -1)
    cmd = {0: "LEFT", 1: "RIGHT", 2: "FORWARD"}.get(int(plan["command"]), "?")
    cv2.putText(img, f"plan: {cmd}", (6, BEV_PX - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 255), 1, cv2.LINE_AA)


def text_lines(sample: Mapping[str, Any], width: int = 110) -> list[str]:
    meta = sample["meta"]
    lines = [f"{meta.get('set')} {meta.get('token')}  scene {meta.get('scene_name')}  t={meta.get('timestamp')}",
             f"frames valid {meta.get('frame_valid', '-')}  src {meta.get('frame_src', '-')}", ""]
    text = sample.get("text") or {}
    for r in text.get("records", []):
        head = f"[{r.get('source')}/{r.get('kind')}{'/' + r['view'] if r.get('view') else ''}] "
        body = (f"Q: {r['question']}  A: {r['answer']}" if r.get("question") else r.get("answer", ""))
        lines += textwrap.wrap(head + body, width) or [head]
    for m in text.get("masked", []):
        lines += textwrap.wrap(f"[masked {m.get('masked_cam')}] {m.get('answer', '')}", width)
    return [ln.encode("ascii", "replace").decode() for ln in lines]


def text_panel(sample: Mapping[str, Any], width_px: int, height_px: int) -> np.ndarray:
    import cv2

    img = np.full((height_px, width_px, 3), 24, np.uint8)
    lines = text_lines(sample, width=max(20, width_px // 8))
    step = 16
    shown = lines[: max(1, height_px // step - 1)]
    for i, line in enumerate(shown):
        cv2.putText(img, line, (8, 16 + i * step), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (230, 230, 230), 1, cv2.LINE_AA)
    if len(lines) > len(shown):
        cv2.putText(img, f"... {len(lines) - len(shown)} more lines", (8, height_px - 6),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.42, (120, 200, 255), 1, cv2.LINE_AA)
    return img


def render_sample(sample: Mapping[str, Any]) -> np.ndarray:
    """The whole picture (BGR uint8) of a decoded sample."""
    xyz0 = frame_points(sample["lidar"], 0)
    l2i = sample["calib"]["lidar2img"]
    rows = []
    for row in GRID:
        tiles = [camera_tile(sample["images"][c], xyz0, l2i[CAMERAS.index(c)], c) for c in row]
        h = max(t.shape[0] for t in tiles)
        rows.append(np.concatenate([_pad(t, h, TILE_W) for t in tiles], axis=1))
    cams = np.concatenate(rows, axis=0)
    bev = bev_panel(sample)
    text = text_panel(sample, cams.shape[1] - BEV_PX, BEV_PX)
    return np.concatenate([cams, np.concatenate([bev, text], axis=1)], axis=0)


def _pad(img: np.ndarray, h: int, w: int) -> np.ndarray:
    out = np.zeros((h, w, 3), np.uint8)
    out[: img.shape[0], : img.shape[1]] = img[:h, :w]
    return out


def inspect(path: Path | str, out: Path | str, key: str | None = None) -> tuple[str, str]:
    """Render sample `key` (default: the first) under `path` to the PNG `out`; returns (shard, key)."""
    import cv2

    shard, k, members = find_sample(Path(path), key)
    picture = render_sample(decode_sample(members))
    ok, buf = cv2.imencode(".png", picture)
    if not ok:
        raise RuntimeError("opencv failed to encode the PNG")
    atomic_write_bytes(out, buf.tobytes())
    return shard, k
