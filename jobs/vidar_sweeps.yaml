name: vidar_sweeps
version: 1
description: >
  ViDAR-style dense targets: each LiDAR keyframe aggregated with its 3 previous sweeps, motion-compensated
  into the keyframe's LiDAR frame; natural "last message at or before" CAN choice.
config:
  targets:
    sweeps: 3
  poses:
    can_bus_rule: last_at_or_before
