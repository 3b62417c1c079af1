"""The configuration of every stage and of a whole build (the contract between stages).

Defaults follow the released HERMES++ code; the options record where the paper or another setup
differs (see jobs/ for named presets). A stage's config hash is recorded in its manifest.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, ClassVar

import yaml

from pipeline.config import Config, stable_hash
from pipeline.constants import CAMERAS

HERMES_ROI = (-51.2, -51.2, -5.0, 51.2, 51.2, 3.0)
PAPER_ROI = (-51.2, -51.2, -3.0, 51.2, 51.2, 5.0)


@dataclasses.dataclass(frozen=True)
class IndexConfig(Config):
    """Stage `index`: nuScenes tables -> plain Parquet tables for one split."""

    max_prev_sweeps: int = 10          # previous LIDAR_TOP sweeps listed per keyframe
    scenes_per_partition: int = 4      # scenes per task in the downstream stages


@dataclasses.dataclass(frozen=True)
class TargetsConfig(Config):
    """Stage `targets`: LiDAR points (ROI, ego removal) -> ray targets, per LiDAR frame."""

    roi: tuple[float, ...] = HERMES_ROI          # xmin, ymin, zmin, xmax, ymax, zmax (strict bounds)
    ego_box: tuple[float, ...] = (-0.8, -1.5, 0.8, 2.5)  # xmin, ymin, xmax, ymax (inclusive, no z test)
    sweeps: int = 0                               # N previous sweeps aggregated (ViDAR style); 0 = keyframe only
    max_range: float | None = None                # drop points farther than this (m) from the sensor
    future_frame: str = "own"                     # "own" (each frame in its own LiDAR frame) | "frame0"
    pretrain: bool = True                         # also compute the 12 Hz sweep set (stage 1)
    max_abs_coord: float = 1000.0                 # |coordinate| above this (m) is corrupt input


@dataclasses.dataclass(frozen=True)
class PosesConfig(Config):
    """Stage `poses`: future frames, calibration, can_bus, planning labels."""

    offsets: tuple[int, ...] = (0, 2, 4, 6)     # keyframe steps along sample['next'] for 0, +1, +2, +3 s
    can_bus_rule: str = "bevformer"              # "bevformer" | "last_at_or_before"
    plan_steps: int = 6                          # future waypoints at one keyframe (0.5 s) each
    command_threshold_m: float = 2.0             # LEFT if y >= t, RIGHT if y <= -t, else FORWARD


@dataclasses.dataclass(frozen=True)
class TextConfig(Config):
    """Stage `text`: read the four language sources and join them onto the split's keyframes."""

    sources: tuple[str, ...] = ("omnidrive", "nuinteract", "nuscenes_qa", "drivelm")
    max_text_chars: int = 100_000                # longer text fields are quarantined
    drivelm_check_image_paths: bool = True


@dataclasses.dataclass(frozen=True)
class AugmentConfig(Config):
    """Stage `augment`: the 7x masked caption augmentation (MASKED_CAM -1..5)."""

    camera_order: tuple[str, ...] = CAMERAS      # the order k = 0..5 indexes
    stitch_separator: str = " "                  # joins the five unmasked views' captions
    stitch_with_view_names: bool = False         # prefix each caption with "CAM_X: "
    mask_value: int = 0                          # the mask image is constant (0 = black), camera-sized


@dataclasses.dataclass(frozen=True)
class ShardsConfig(Config):
    """Stage `shards`: WebDataset tar shards with index.json, per shard set."""

    max_samples_per_shard: int = 64
    max_bytes_per_shard: int = 256 * 1024 * 1024
    assignment_seed: int = 0                     # fixed, recorded assignment of samples to shards
    mix_partitions: int = 8                      # a shard mixes the scenes of up to this many scene partitions
    image_size: tuple[int, ...] | None = None    # (W, H): re-encode JPEGs with opencv; None = original bytes
    jpeg_quality: int = 90
    sets: tuple[str, ...] = ("keyframes", "sweeps")


@dataclasses.dataclass(frozen=True)
class RunConfig(Config):
    """How a build runs (never changes its output, so never hashed into a stage)."""

    on_error: str = "quarantine"                 # "strict" | "quarantine"
    retries: int = 2
    workers: int | None = None                   # LocalCluster size; None = cores
    scheduler: str | None = None                 # tcp://HOST:PORT of an existing cluster
    progress: bool = True


@dataclasses.dataclass(frozen=True)
class BuildConfig(Config):
    """A whole build: one config per stage plus how to run it."""

    STAGE_FIELDS: ClassVar[tuple[str, ...]] = ("index", "targets", "poses", "text", "augment", "shards")
    NOT_HASHED: ClassVar[tuple[str, ...]] = ("run",)

    index: IndexConfig = IndexConfig()
    targets: TargetsConfig = TargetsConfig()
    poses: PosesConfig = PosesConfig()
    text: TextConfig = TextConfig()
    augment: AugmentConfig = AugmentConfig()
    shards: ShardsConfig = ShardsConfig()
    run: RunConfig = RunConfig()

    def stage(self, name: str) -> Config:
        return getattr(self, name)

    def merged(self, overrides: dict[str, Any]) -> "BuildConfig":
        """A copy with nested overrides ({"targets": {"sweeps": 3}}) applied."""
        d = self.to_dict()
        for section, values in overrides.items():
            if section not in d:
                raise ValueError(f"unknown config section {section!r}; known: {sorted(d)}")
            if not isinstance(values, dict):
                raise ValueError(f"config section {section!r} must be a mapping")
            d[section].update(values)
        return BuildConfig.from_dict(d)


def load_job(name_or_path: str) -> tuple[dict[str, Any], BuildConfig]:
    """Load a named job from the packaged jobs/ folder (or a YAML path): (job metadata, config)."""
    from pipeline.resources import job_path

    path = Path(name_or_path) if name_or_path.endswith((".yaml", ".yml")) else job_path(name_or_path)
    data = yaml.safe_load(path.read_text()) or {}
    meta = {k: data[k] for k in ("name", "version", "description") if k in data}
    return meta, BuildConfig().merged(data.get("config", {}))


__all__ = [
    "IndexConfig", "TargetsConfig", "PosesConfig", "TextConfig", "AugmentConfig", "ShardsConfig",
    "RunConfig", "BuildConfig", "load_job", "stable_hash", "HERMES_ROI", "PAPER_ROI",
]
