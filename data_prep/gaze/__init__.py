"""Gaze raw material → episodes and shards: tables, importers, RTTM speech (`rttm`), simulator,
statistics, splits, table → episodes, the TFDS builder; a lab's own recordings → a checked
corpus (`recordings`, its CLI `import_cli`, the sign check `signs`, the worked example
`example_recordings`)."""
