name: hermes_v1
version: 1
description: >
  HERMES (ICCV 2025) v1 defaults. The stored data is identical to hermes_pp (the versions differ in the
  model: 200x200 BEV = 2,500 image tokens, max length 4,096, image normalisation), so the build config is
  the same; pass --image-tokens 2500 --max-length 4096 to `pipeline tokens` and to the loader recipe.
config: {}
