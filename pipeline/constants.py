"""Names fixed by nuScenes and by the HERMES training code."""

from __future__ import annotations

#: Camera order of the HERMES/BEVFormer training code (index k of MASKED_CAM refers to this order).
CAMERAS: tuple[str, ...] = (
    "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT",
)
LIDAR = "LIDAR_TOP"
CHANNELS: tuple[str, ...] = CAMERAS + (LIDAR,)
NUSCENES_TABLES: tuple[str, ...] = (
    "attribute", "calibrated_sensor", "category", "ego_pose", "instance", "log", "map", "sample",
    "sample_annotation", "sample_data", "scene", "sensor", "visibility",
)
VERSIONS: tuple[str, ...] = ("v1.0-mini", "v1.0-trainval", "v1.0-test")
TEXT_SOURCES: tuple[str, ...] = ("omnidrive", "nuinteract", "nuscenes_qa", "drivelm")
#: Bytes of one LIDAR_TOP point in a .pcd.bin: float32 x, y, z, intensity, ring.
PCD_POINT_BYTES = 20
