name: demo
version: 1
description: The embedded demo on the synthetic world (small shards so several are written).
config:
  index:
    scenes_per_partition: 2
  shards:
    max_samples_per_shard: 16
