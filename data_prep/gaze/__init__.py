"""Gaze raw material → episodes and shards: tables, importers, simulator, statistics, splits,
table → episodes, the TFDS builder."""
