"""Arrow schema of a driving-cycle file (Parquet)."""

from __future__ import annotations

import pyarrow as pa

from schemas import field

CYCLE_SCHEMA = pa.schema(
    [
        field("t_s", pa.float64(), "s", "time since the start of the cycle", nullable=False),
        field("speed_mps", pa.float64(), "m/s", "vehicle speed", nullable=False),
    ],
    metadata={"equicycle.kind": "cycle"},
)
