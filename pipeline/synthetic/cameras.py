"""Camera images rendered from the analytic world with the tables' own intrinsics and extrinsics.

Flat colours: grey ground (z=0 plane) below the horizon, pale sky above, each box filled with its own
colour. A box is convex, so its image is the convex hull of its projected corners after clipping the
box by the camera's near plane (exact); boxes are painted far to near. `realistic` adds texture and
sensor noise so 1600x900 JPEGs have real-world byte sizes.
"""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.synthetic.world import SceneWorld

GROUND_RGB = (96, 96, 96)
SKY_RGB = (178, 204, 232)
NEAR = 0.1
_SHIFT = 4
_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))


def render(world: SceneWorld, cam2global: tuple[np.ndarray, np.ndarray], intrinsic: np.ndarray,
           size: tuple[int, int], t_us: int) -> np.ndarray:
    """RGB uint8 image (H, W, 3) of the world at `t_us`; cam2global = (R (3,3), t (3,))."""
    rot, trans = cam2global
    width, height = size
    img = _background(rot, intrinsic, width, height)
    if not world.boxes:
        return img
    corners = world.box_corners(t_us)  # (B, 8, 3)
    centres = corners.mean(axis=1)
    for i in np.argsort(-np.linalg.norm(centres - trans, axis=1), kind="stable"):
        poly = _silhouette((corners[i] - trans) @ rot, intrinsic, width, height)
        if poly is not None:
            colour = tuple(int(c) for c in world.boxes[i].colour)
            cv2.fillConvexPoly(img, np.round(poly * (1 << _SHIFT)).astype(np.int32), colour,
                               lineType=cv2.LINE_8, shift=_SHIFT)
    return img


_BACKGROUNDS: dict[bytes, np.ndarray] = {}


def _background(rot: np.ndarray, intrinsic: np.ndarray, width: int, height: int) -> np.ndarray:
    """Ground where the pixel ray points down in global, sky elsewhere (cached: the ego only yaws)."""
    key = np.concatenate([rot[2], intrinsic.ravel(), [width, height]]).tobytes()
    cached = _BACKGROUNDS.get(key)
    if cached is not None:
        return cached.copy()
    if len(_BACKGROUNDS) > 256:
        _BACKGROUNDS.clear()
    a, b, c = rot[2] @ np.linalg.inv(intrinsic)
    u = np.arange(width, dtype=np.float64)[None, :]
    v = np.arange(height, dtype=np.float64)[:, None]
    ground = (a * u + b * v + c) < 0
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[ground] = GROUND_RGB
    img[~ground] = SKY_RGB
    _BACKGROUNDS[key] = img
    return img.copy()


def _silhouette(corners_cam: np.ndarray, intrinsic: np.ndarray, width: int, height: int) -> np.ndarray | None:
    """Projected convex hull (M, 2) of the box clipped by z >= NEAR, clipped to a margin around the image."""
    z = corners_cam[:, 2]
    pts = [corners_cam[z >= NEAR]]
    for i, j in _EDGES:
        if (z[i] - NEAR) * (z[j] - NEAR) < 0:
            f = (NEAR - z[i]) / (z[j] - z[i])
            pts.append((corners_cam[i] + f * (corners_cam[j] - corners_cam[i]))[None])
    cloud = np.concatenate(pts)
    if len(cloud) < 3:
        return None
    uv = (cloud[:, :2] / cloud[:, 2:3]) * [intrinsic[0, 0], intrinsic[1, 1]] + [intrinsic[0, 2], intrinsic[1, 2]]
    hull = cv2.convexHull(uv.astype(np.float64).astype(np.float32)).reshape(-1, 2).astype(np.float64)
    margin = 4.0
    hull = _clip_rect(hull, -margin, -margin, width - 1 + margin, height - 1 + margin)
    return hull if len(hull) >= 3 else None


def _clip_rect(poly: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex polygon (M, 2) to a rectangle."""
    for axis, bound, keep_below in ((0, x0, False), (0, x1, True), (1, y0, False), (1, y1, True)):
        if len(poly) == 0:
            break
        out = []
        for k in range(len(poly)):
            p, q = poly[k], poly[(k + 1) % len(poly)]
            p_in = p[axis] <= bound if keep_below else p[axis] >= bound
            q_in = q[axis] <= bound if keep_below else q[axis] >= bound
            if p_in:
                out.append(p)
            if p_in != q_in:
                f = (bound - p[axis]) / (q[axis] - p[axis])
                out.append(p + f * (q - p))
        poly = np.array(out).reshape(-1, 2)
    return poly


def add_texture(img: np.ndarray, rng: np.random.Generator, amplitude: int = 12, fine: int = 2) -> np.ndarray:
    """A soft texture plus sensor-like noise; 1600x900 JPEGs come out at ~150 KB (real mean ~178 KB)."""
    h, w = img.shape[:2]
    coarse = rng.integers(-amplitude, amplitude + 1, size=(h // 8 + 1, w // 8 + 1, 1)).astype(np.int16)
    tex = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR).reshape(h, w, 1)
    noise = rng.integers(-fine, fine + 1, size=(h, w, 1), dtype=np.int16)
    return np.clip(img.astype(np.int16) + tex + noise, 0, 255).astype(np.uint8)


def encode_jpeg(rgb: np.ndarray, realistic: bool) -> bytes:
    """Fixed JPEG parameters (deterministic bytes); 4:4:4 at quality 95 unless realistic."""
    params = [cv2.IMWRITE_JPEG_QUALITY, 90 if realistic else 95]
    if not realistic and hasattr(cv2, "IMWRITE_JPEG_SAMPLING_FACTOR"):
        params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise RuntimeError("cv2.imencode failed")
    return buf.tobytes()
