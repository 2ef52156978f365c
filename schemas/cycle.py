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

#: optional columns of a cycle with a grade (tasks.grade): grade_frac, and distance_m when the grade is by distance
CYCLE_GRADE_FIELDS = {
    "grade_frac": field("grade_frac", pa.float64(), "1", "road grade under the sample, rise over run (tan θ)",
                        nullable=False),
    "distance_m": field("distance_m", pa.float64(), "m",
                        "travelled distance at the end of the sample: the grade belongs to the road at this distance",
                        nullable=False),
}
