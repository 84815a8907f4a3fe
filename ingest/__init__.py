"""Recordings in and out: MCAP reading/writing, alignment, the Parquet lake, importers."""
