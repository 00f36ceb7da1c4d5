"""Source / replayer service: recorded files (and live camera plug-ins) -> event batches."""
