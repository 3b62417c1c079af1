name: hermes_pp
version: 1
description: >
  HERMES++ defaults as the released code trains them: LiDAR keyframe only, ROI x,y in (-51.2, 51.2),
  z in (-5, 3), ego-body removal, frames in their own LiDAR frame, BEVFormer can_bus message choice,
  original 1600x900 JPEGs, 7x masked captions in the BEVFormer camera order.
  Loader side: 180x180 BEV (2,025 image tokens), max length 8,192.
config: {}
