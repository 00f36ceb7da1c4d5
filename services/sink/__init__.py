"""Sink / logger service: track streams -> CSV (the tracks.csv contract) and Parquet files."""
