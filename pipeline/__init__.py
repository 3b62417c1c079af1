"""hermes-shards: build HERMES++-style driving world-model training shards.

Stages: index -> targets, poses, text -> augment -> shards (see README.md).
"""

__version__ = "0.1.0"
SCHEMA_MAJOR = 1
