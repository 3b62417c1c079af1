"""Recipes: one per training stage, turning a decoded shard sample into model-ready sample dicts.

| recipe   | set       | split | frames | text                                   | out per sample |
|----------|-----------|-------|--------|----------------------------------------|----------------|
| joint    | keyframes | train | 4      | assembled conversation (stage 3)       | 1              |
| align    | keyframes | train | 1      | masked caption (stage 2-1)             | 0 or 7         |
| refine   | keyframes | train | 1      | refinement conversation (stage 2-2)    | 1              |
| pretrain | sweeps    | train | 1      | none (stage 1, 12 Hz)                  | 1              |
| eval     | keyframes | val   | 4      | assembled conversation, in order       | 1              |
| raw      | any       | train | -      | the decoded members as they are        | 1              |

Images are uint8 (6, H, W, 3) RGB in HERMES camera order, never normalised. Points are each frame's
own LiDAR frame, (N, 5) float32 x, y, z, intensity, ring; rays start at the origin and are recovered
exactly from the points (depth = |p|, dir = p / depth), depth optionally scaled by 1/51.2.
The sample dict contract is `schemas/loader_sample.json`.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import logging
import zlib
from collections.abc import Sequence
from typing import Any, Callable, Mapping

import numpy as np

from pipeline.config import Config
from pipeline.constants import CAMERAS
from pipeline.errors import DataError, PipelineError

log = logging.getLogger(__name__)

HERMES_DEPTH_SCALE = 1.0 / 51.2
CAPTION_QUESTION = "Can you provide a summary of the current driving scenario based on the input images?"


#: image_reduce -> the opencv decode flag (JPEG DCT scaling is exact for these factors)
REDUCE_FLAGS: dict[int, str] = {1: "IMREAD_COLOR", 2: "IMREAD_REDUCED_COLOR_2", 4: "IMREAD_REDUCED_COLOR_4",
                                8: "IMREAD_REDUCED_COLOR_8"}


def _rgb_flag() -> int:
    """`cv2.IMREAD_COLOR_RGB` (opencv >= 4.10: libjpeg writes RGB directly), else 0 (BGR + cvtColor)."""
    try:
        import cv2
    except ImportError:
        return 0
    return int(getattr(cv2, "IMREAD_COLOR_RGB", 0))


_RGB_FLAG = _rgb_flag()


@dataclasses.dataclass(frozen=True)
class RecipeOptions(Config):
    """Loader options shared by every recipe (frozen; to_dict/from_dict from `pipeline.config.Config`)."""

    scale_depth: bool = False        # ray_depth (and ray_origin) multiplied by 1/51.2 (HERMES units)
    points: bool = True              # include frames[k]["points"] (N, 5)
    rays: bool = True                # include ray_origin / ray_dir / ray_depth
    images: bool = True              # decode the six JPEGs
    conversation: bool = True        # assemble text (needs pipeline.conversation)
    mask_value: int = 0              # the align recipe's mask image (constant, camera-sized)
    frames: int | None = None        # override the recipe's frame count (1 or 4)
    image_reduce: int = 1            # 1, 2, 4 or 8: decode at 1/k size with JPEG DCT scaling (intrinsics scaled)

    def __post_init__(self) -> None:
        if self.image_reduce not in REDUCE_FLAGS:
            raise ValueError(f"image_reduce must be one of {sorted(REDUCE_FLAGS)}, got {self.image_reduce}")


@dataclasses.dataclass(frozen=True)
class Recipe:
    name: str
    set: str
    split: str
    frames: int
    build: Callable[[dict[str, Any], RecipeOptions, int], Sequence[dict[str, Any]]]
    shuffle: bool = True             # False: the recipe always reads in order (eval)


# --------------------------------------------------------------------------------------------- pieces
def images_from_jpegs(jpegs: Mapping[str, bytes], token: str, reduce: int = 1) -> np.ndarray:
    """(6, H, W, 3) uint8 RGB in HERMES order (H, W divided by `reduce` with JPEG DCT scaling);
    DataError naming the camera when one fails. libjpeg decodes straight to RGB (`IMREAD_COLOR_RGB`,
    same pixels as BGR + cvtColor) and each image is copied once into its slot of one array."""
    import cv2

    flag = getattr(cv2, REDUCE_FLAGS[reduce]) | _RGB_FLAG
    out: np.ndarray | None = None
    for k, cam in enumerate(CAMERAS):
        img = cv2.imdecode(np.frombuffer(jpegs[cam], np.uint8), flag)
        if img is None:
            raise DataError("camera JPEG does not decode", record=token, field=f"{cam.lower()}.jpg")
        if out is None:
            out = np.empty((len(CAMERAS), *img.shape), np.uint8)
        elif img.shape != out.shape[1:]:
            raise DataError("camera images differ in size", record=token, field=f"{cam.lower()}.jpg",
                            detail=f"{img.shape[1]}x{img.shape[0]} vs {out.shape[2]}x{out.shape[1]}")
        if _RGB_FLAG:
            out[k] = img
        else:
            cv2.cvtColor(img, cv2.COLOR_BGR2RGB, dst=out[k])
    assert out is not None
    return out


def frame_from_lidar(lidar: Mapping[str, np.ndarray], slot: int, opts: RecipeOptions) -> dict[str, Any]:
    """Points and rays of one frame slot (hold-last slots share their source frame's points).
    Rays are computed in float32 (depth = sqrt(x^2 + y^2 + z^2), dir = p * (1 / depth); within a few ulp
    of the float64 norm; a zero point gets dir 0)."""
    f = int(lidar["frame_of_slot"][slot])
    a, b = int(lidar["offsets"][f]), int(lidar["offsets"][f + 1])
    xyz = np.asarray(lidar["xyz"][a:b], dtype=np.float32)
    out: dict[str, Any] = {}
    if opts.points:
        pts = np.empty((b - a, 5), np.float32)
        pts[:, :3] = xyz
        pts[:, 3] = lidar["intensity"][a:b]
        pts[:, 4] = lidar["ring"][a:b]
        out["points"] = pts
    if opts.rays:
        depth = depth_from_xyz(xyz)
        inv = np.divide(np.float32(1.0), depth, out=np.zeros_like(depth), where=depth > 0)
        out["ray_origin"] = np.zeros(3, dtype=np.float32)
        out["ray_dir"] = xyz * inv[:, None]
        out["ray_depth"] = depth * np.float32(HERMES_DEPTH_SCALE) if opts.scale_depth else depth
    return out


def depth_from_xyz(xyz: np.ndarray) -> np.ndarray:
    """|p| of (N, 3) float32 points, in float32 (x*x + y*y + z*z, then sqrt in place)."""
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    d2 = x * x
    d2 += y * y
    d2 += z * z
    return np.sqrt(d2, out=d2)


def keyframe_frames(d: dict[str, Any], n: int, opts: RecipeOptions) -> list[dict[str, Any]]:
    meta, ego, lidar = d["meta"], d["ego"], d["lidar"]
    frames = []
    for k in range(n):
        fr = {"valid": bool(ego["valid"][k]), "token": str(meta["frame_tokens"][k]),
              "src": int(meta["frame_src"][k]), "timestamp": int(ego["timestamp"][k]),
              "can_bus": np.asarray(ego["can_bus"][k], np.float64),
              "lidar0_from_lidark": np.asarray(ego["lidar0_from_lidark"][k], np.float64),
              "ego2global": np.asarray(ego["ego2global"][k], np.float64),
              "lidar2ego": np.asarray(ego["lidar2ego"][k], np.float64)}
        fr.update(frame_from_lidar(lidar, k, opts))
        frames.append(fr)
    return frames


def sweep_frames(d: dict[str, Any], opts: RecipeOptions) -> list[dict[str, Any]]:
    meta, calib = d["meta"], d["calib"]
    fr = {"valid": True, "token": str(meta.get("lidar_sd_token", meta.get("token", d.get("__key__", "")))),
          "src": 0, "timestamp": int(meta.get("timestamp", 0)), "can_bus": np.zeros(18, np.float64),
          "lidar0_from_lidark": np.eye(4), "ego2global": np.asarray(calib["ego2global"], np.float64),
          "lidar2ego": np.asarray(calib["lidar2ego"], np.float64)}
    fr.update(frame_from_lidar(d["lidar"], 0, opts))
    return [fr]


def base_sample(d: dict[str, Any], opts: RecipeOptions) -> dict[str, Any]:
    meta, calib = d["meta"], d["calib"]
    token = str(meta.get("token", d.get("__key__", "")))
    out: dict[str, Any] = {
        "token": token, "scene_name": meta.get("scene_name"), "timestamp": meta.get("timestamp"),
        "cams": list(CAMERAS),
        "lidar2img": np.asarray(calib["lidar2img"], np.float64),
        "lidar2cam": np.asarray(calib["lidar2cam"], np.float64),
        "cam_intrinsic": np.asarray(calib["cam_intrinsic"], np.float64),
        "lidar2ego": np.asarray(calib["lidar2ego"], np.float64),
        "ego2global": np.asarray(calib["ego2global"], np.float64),
    }
    if opts.images:
        out["images"] = images_from_jpegs(d["images"], token, opts.image_reduce)
    if opts.image_reduce != 1:
        out["cam_intrinsic"], out["lidar2img"] = reduced_calibration(out["cam_intrinsic"], out["lidar2cam"],
                                                                     opts.image_reduce)
    return out


def reduced_calibration(cam_intrinsic: np.ndarray, lidar2cam: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Intrinsics (6, 3, 3) and lidar2img (6, 4, 4) for images decoded at 1/k size (pixel u' = u / k)."""
    scale = np.diag([1.0 / k, 1.0 / k, 1.0])
    K = scale @ cam_intrinsic
    pad = np.tile(np.eye(4), (K.shape[0], 1, 1))
    pad[:, :3, :3] = K
    return K, pad @ lidar2cam


def plan_of(d: dict[str, Any]) -> dict[str, Any]:
    p = d["plan"]
    return {"waypoints": np.asarray(p["waypoints"], np.float64), "mask": np.asarray(p["mask"], bool),
            "command": int(p["command"])}


def text_seed(seed: int, token: str) -> int:
    """Per-sample conversation seed: stable across processes (no Python hash randomisation)."""
    return (int(seed) * 1_000_003 + zlib.crc32(token.encode())) & 0x7FFFFFFF


def _conversation(name: str) -> Callable[..., Any]:
    if importlib.util.find_spec("pipeline.conversation") is None:
        raise PipelineError(f"this recipe needs pipeline.conversation.{name} (not installed); "
                            "pass conversation=False to load without text")
    return getattr(importlib.import_module("pipeline.conversation"), name)


def _records(d: dict[str, Any]) -> list[Any]:
    """text.json records as `TextRecord`s (what pipeline.conversation consumes)."""
    from pipeline.sources.records import TextRecord

    out = []
    for i, r in enumerate(d.get("text", {}).get("records", [])):
        try:
            out.append(TextRecord.from_dict(r))
        except (KeyError, TypeError, ValueError) as err:
            raise DataError("bad text record", record=str(d["meta"].get("token")), field=f"text.json:records[{i}]",
                            detail=f"{type(err).__name__}: {err}") from None
    return out


def caption_turns(masked: Mapping[str, Any]) -> list[dict[str, str]]:
    """The align example's two turns (via pipeline.conversation.caption_example when present)."""
    if importlib.util.find_spec("pipeline.conversation") is not None:
        module = importlib.import_module("pipeline.conversation")
        if hasattr(module, "caption_example"):
            return list(module.caption_example(dict(masked), None))
    question = masked.get("question") or CAPTION_QUESTION
    return [{"from": "human", "value": "<image>\n" + question}, {"from": "gpt", "value": masked["answer"]}]


# --------------------------------------------------------------------------------------------- recipes
def joint(d: dict[str, Any], opts: RecipeOptions, seed: int) -> list[dict[str, Any]]:
    out = base_sample(d, opts)
    out["frames"] = keyframe_frames(d, opts.frames or 4, opts)
    out["plan"] = plan_of(d)
    out["all_futures_valid"] = bool(d["meta"].get("all_futures_valid", False))
    out["can_available"] = bool(d["meta"].get("can_available", False))
    if opts.conversation:
        out["conversation"] = _conversation("assemble_conversation")(_records(d), seed=text_seed(seed, out["token"]))
    return [out]


def eval_(d: dict[str, Any], opts: RecipeOptions, seed: int) -> list[dict[str, Any]]:
    return joint(d, opts, seed)


def refine(d: dict[str, Any], opts: RecipeOptions, seed: int) -> list[dict[str, Any]]:
    out = base_sample(d, opts)
    out["frames"] = keyframe_frames(d, opts.frames or 1, opts)
    out["plan"] = plan_of(d)
    if opts.conversation:
        out["conversation"] = _conversation("refine_conversation")(_records(d), seed=text_seed(seed, out["token"]))
    return [out]


class AlignVariants(Sequence):
    """The masked variants of one keyframe, each built when it is taken (iteration or indexing).

    The six JPEGs are decoded once. Variant -1 (all views) carries that decoded array itself, made
    read-only (`images.flags.writeable` is False: copy it to modify it); every masked variant k gets
    its own writable array (five camera copies + the mask image), so at most one variant's images
    are materialised at a time when the caller consumes them in order. The other keys are shared
    by the variants as before (calibration, frames: treat them as read-only)."""

    def __init__(self, base: dict[str, Any], variants: list[dict[str, Any]], opts: RecipeOptions) -> None:
        self.base, self.variants, self.opts = base, variants, opts
        self.cams = [_masked_cam(v, base["token"]) for v in variants]
        images = base.get("images")
        if images is not None:
            images.flags.writeable = False

    def __len__(self) -> int:
        return len(self.variants)

    def __getitem__(self, i: int) -> dict[str, Any]:  # type: ignore[override]
        if not isinstance(i, int):
            raise TypeError("AlignVariants index must be an int")
        v, k = self.variants[i], self.cams[i]
        sample = dict(self.base)
        if self.opts.images and k >= 0:
            sample["images"] = masked_images(self.base["images"], k, self.opts.mask_value)
        sample["masked_cam"] = k
        sample["caption_views"] = list(v.get("views", []))
        sample["conversation"] = caption_turns(v)
        return sample


def masked_images(images: np.ndarray, k: int, value: int) -> np.ndarray:
    """A new (6, H, W, 3) array: `images` with camera k replaced by the constant mask image."""
    out = np.empty_like(images)
    out[:k] = images[:k]
    out[k] = value
    out[k + 1:] = images[k + 1:]
    return out


def _masked_cam(v: Mapping[str, Any], token: str) -> int:
    k = int(v["masked_cam"])
    if not -1 <= k < len(CAMERAS):
        raise DataError("masked_cam outside -1..5", record=token, field="text.json:masked", detail=str(k))
    return k


def align(d: dict[str, Any], opts: RecipeOptions, seed: int) -> Sequence[dict[str, Any]]:
    """Each captioned keyframe -> its masked variants (masked_cam -1..5; image k = the mask image),
    as a lazy `AlignVariants` sequence (empty list when the keyframe has no caption)."""
    variants = list(d.get("text", {}).get("masked", []))
    if not variants:
        return []
    base = base_sample(d, opts)
    base["frames"] = keyframe_frames(d, opts.frames or 1, opts)
    return AlignVariants(base, variants, opts)


def pretrain(d: dict[str, Any], opts: RecipeOptions, seed: int) -> list[dict[str, Any]]:
    out = base_sample(d, opts)
    out["frames"] = sweep_frames(d, opts)
    return [out]


def raw(d: dict[str, Any], opts: RecipeOptions, seed: int) -> list[dict[str, Any]]:
    out = {k: v for k, v in d.items() if not k.startswith("__")}
    out["token"] = str(d["meta"].get("token", d.get("__key__", "")))
    return [out]


RECIPES: dict[str, Recipe] = {
    "joint": Recipe("joint", "keyframes", "train", 4, joint),
    "align": Recipe("align", "keyframes", "train", 1, align),
    "refine": Recipe("refine", "keyframes", "train", 1, refine),
    "pretrain": Recipe("pretrain", "sweeps", "train", 1, pretrain),
    "eval": Recipe("eval", "keyframes", "val", 4, eval_, shuffle=False),
    "raw": Recipe("raw", "keyframes", "train", 0, raw),
}


def get_recipe(name: str) -> Recipe:
    try:
        return RECIPES[name]
    except KeyError:
        raise PipelineError(f"unknown recipe {name!r}; known: {', '.join(RECIPES)}") from None
