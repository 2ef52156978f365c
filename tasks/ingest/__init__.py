"""Ingest stage: real fleet logs (CAN, MCAP, ROS1/ROS2 bags, CSV) in, one versioned drive database out.

Modules
-------
readers/   one reader per format behind a registry (``readers.READERS``), each returning a RawTrace
profile    the source profile (YAML/JSON, JSON Schema ``schemas/source_profile.json``)
normalise  monotonic time, 1 Hz resampling, drive splitting, quality flags
warehouse  the Delta Lake warehouse (samples, drives, quarantine tables)
ingest     the ingest loop: hash, dedupe, read, normalise, quarantine, commit
"""
