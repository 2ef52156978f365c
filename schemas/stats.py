"""Arrow schemas of the categorise/TPM stage's Delta tables: drive_stats, categories, tpm_index.

``drive_stats`` holds one row per (drive_id, ingest_id, vehicle_hash): every statistic and measure
of :func:`tasks.measures.measure` for a reference vehicle. Column names are the measure keys, with
the two unit-less keys renamed to carry their units: ``alpha`` → ``alpha_m2ps2`` [m²/s²] and
``gamma`` → ``gamma_mps2`` [m/s²] (``beta`` is dimensionless), and ``delta`` → ``delta_mps2``
[m/s²]. The grade columns (:data:`GRADE_STAT_COLUMNS`) are null for flat drives.
"""

from __future__ import annotations

import pyarrow as pa

from schemas import field

UTC_US = pa.timestamp("us", tz="UTC")

#: measure() key → drive_stats column, with its unit and description
STAT_COLUMNS: dict[str, tuple[str, pa.DataType, str, str]] = {
    "alpha": ("alpha_m2ps2", pa.float64(), "m2/s2", "α = Σ_T v³ Δt / x_tot"),
    "beta": ("beta", pa.float64(), "1", "β = Σ_T v Δt / x_tot"),
    "gamma": ("gamma_mps2", pa.float64(), "m/s2", "γ = Σ_T Δ(v²/2) / x_tot"),
    "mtf_air_n": ("mtf_air_n", pa.float64(), "N", "mean tractive force, air drag part"),
    "mtf_roll_n": ("mtf_roll_n", pa.float64(), "N", "mean tractive force, rolling part"),
    "mtf_m_n": ("mtf_m_n", pa.float64(), "N", "mean tractive force, inertial part"),
    "mtf_total_n": ("mtf_total_n", pa.float64(), "N", "mean tractive force, total"),
    "p_avg_w": ("p_avg_w", pa.float64(), "W", "mean tractive power over the drive"),
    "p_max_w": ("p_max_w", pa.float64(), "W", "maximum tractive power"),
    "e_recup_j": ("e_recup_j", pa.float64(), "J", "energy dissipated in braking"),
    "duration_s": ("duration_s", pa.float64(), "s", "n_samples · Δt"),
    "distance_m": ("distance_m", pa.float64(), "m", "Σ v Δt"),
    "mean_speed_mps": ("mean_speed_mps", pa.float64(), "m/s", "mean speed"),
    "mean_pos_speed_mps": ("mean_pos_speed_mps", pa.float64(), "m/s", "mean speed over v > 0"),
    "std_speed_mps": ("std_speed_mps", pa.float64(), "m/s", "standard deviation of speed"),
    "mean_pos_accel_mps2": ("mean_pos_accel_mps2", pa.float64(), "m/s2", "mean positive acceleration"),
    "std_accel_mps2": ("std_accel_mps2", pa.float64(), "m/s2", "standard deviation of acceleration"),
    "idle_share": ("idle_share", pa.float64(), "1", "share of samples at standstill"),
    "accel_share": ("accel_share", pa.float64(), "1", "share of samples accelerating"),
    "cruise_share": ("cruise_share", pa.float64(), "1", "share of samples cruising"),
    "decel_share": ("decel_share", pa.float64(), "1", "share of samples decelerating"),
    "max_speed_mps": ("max_speed_mps", pa.float64(), "m/s", "maximum speed"),
    "max_accel_mps2": ("max_accel_mps2", pa.float64(), "m/s2", "maximum acceleration"),
    "min_accel_mps2": ("min_accel_mps2", pa.float64(), "m/s2", "minimum acceleration"),
    "stops": ("stops", pa.int64(), "1", "moving → standstill transitions"),
    "stops_per_km": ("stops_per_km", pa.float64(), "1/km", "stops per km"),
    "rpa_mps2": ("rpa_mps2", pa.float64(), "m/s2", "relative positive acceleration"),
    "traction_share": ("traction_share", pa.float64(), "1", "share of samples in traction"),
    "idle_samples": ("idle_samples", pa.int64(), "1", "samples in idle mode"),
}

#: the grade's measures (tasks.measures.GRADE_KEYS) → drive_stats column: null for a flat drive
#: (no grade known); for a drive with a grade the MTF columns above are the ones on its slope
GRADE_STAT_COLUMNS: dict[str, tuple[str, pa.DataType, str, str]] = {
    "delta": ("delta_mps2", pa.float64(), "m/s2", "δ = Σ_T g sin θ v Δt / x_tot (work against gravity in traction per "
              "metre and kg)"),
    "mtf_grade_n": ("mtf_grade_n", pa.float64(), "N", "mean tractive force, grade part m δ (in mtf_total_n)"),
    "elevation_gain_m": ("elevation_gain_m", pa.float64(), "m", "cumulative positive elevation gain Σ max(v Δt sin θ, 0)"),
    "elevation_loss_m": ("elevation_loss_m", pa.float64(), "m", "cumulative elevation loss"),
    "elevation_gain_m_per_100km": ("elevation_gain_m_per_100km", pa.float64(), "m/100km",
                                   "elevation gain per 100 km (RDE: below 1200)"),
    "mean_grade": ("mean_grade", pa.float64(), "1", "distance-weighted mean grade (rise over run)"),
    "max_grade": ("max_grade", pa.float64(), "1", "maximum grade"),
    "min_grade": ("min_grade", pa.float64(), "1", "minimum grade (steepest descent)"),
}
#: every measure column (the grade's last, so an older table gains them by schema evolution in place)
STAT_COLUMNS.update(GRADE_STAT_COLUMNS)

DRIVE_STATS_SCHEMA = pa.schema(
    [
        field("drive_id", pa.string(), None, "drive (warehouse drives table)", nullable=False),
        field("ingest_id", pa.string(), None, "ingest run of the samples the stats were computed from",
              nullable=False),
        field("vehicle", pa.string(), None, "reference vehicle (preset or file name)", nullable=False),
        field("vehicle_hash", pa.string(), None, "sha256[:16] of the vehicle parameters", nullable=False),
        field("dataset_version", pa.int64(), "1", "dataset version the row was computed at", nullable=False),
        field("computed_at", UTC_US, None, "time of computation (UTC)", nullable=False),
        field("n_samples", pa.int64(), "1", "1 Hz samples of the drive", nullable=False),
        field("measures_ok", pa.bool_(), None, "false if the MTF measures are undefined (drive never moves)",
              nullable=False),
        *[field(col, typ, unit, doc) for col, typ, unit, doc in STAT_COLUMNS.values()],
    ],
    metadata={"equicycle.kind": "categorise.drive_stats"},
)

CATEGORIES_SCHEMA = pa.schema(
    [
        field("category", pa.string(), None, "category name", nullable=False),
        field("drive_id", pa.string(), None, "member drive", nullable=False),
        field("dataset_version", pa.int64(), "1", "dataset version categorised", nullable=False),
        field("rules_hash", pa.string(), None, "hash of the category's resolved definition", nullable=False),
        field("computed_at", UTC_US, None, "time of computation (UTC)", nullable=False),
    ],
    metadata={"equicycle.kind": "categorise.categories"},
)

TPM_INDEX_SCHEMA = pa.schema(
    [
        field("tpm_id", pa.string(), None, "sha256[:16] of the key (category hash, dataset version, bins)",
              nullable=False),
        field("category", pa.string(), None, "category name", nullable=False),
        field("category_hash", pa.string(), None, "hash of the category's resolved definition", nullable=False),
        field("definition", pa.string(), None, "resolved category definition (JSON)", nullable=False),
        field("dataset_version", pa.int64(), "1", "dataset version the TPM was built from", nullable=False),
        field("speed_bin_kmh", pa.float64(), "km/h", "speed bin width", nullable=False),
        field("accel_bin_mps2", pa.float64(), "m/s2", "acceleration bin width", nullable=False),
        field("n_drives", pa.int64(), "1", "drives in the category", nullable=False),
        field("n_samples", pa.int64(), "1", "samples of those drives", nullable=False),
        field("n_transitions", pa.int64(), "1", "observed transitions (= samples − drives)", nullable=False),
        field("n_states", pa.int64(), "1", "visited states", nullable=False),
        field("path", pa.string(), None, "TPM Parquet file", nullable=False),
        field("built_at", UTC_US, None, "time of the build (UTC)", nullable=False),
    ],
    metadata={"equicycle.kind": "categorise.tpm_index"},
)

#: a category TPM's transition counts on the absolute state grid (speed bin i = ⌊v/w + ½⌋, acceleration
#: bin j = ⌊a/b + ½⌋, not shifted by the TPM's m0), stored beside the TPM as ``tpm/<tpm_id>.counts.parquet``
#: (:mod:`tasks.categorise.tpm_counts`): the counts of two sets of drives add up row by row, so a category's
#: next TPM is its last one's counts plus those of its new drives. A row with null ``*_to`` and count 0 is a
#: visited state (every state a sample is in, one-sample drives' included: they set the grid).
TPM_COUNTS_SCHEMA = pa.schema(
    [
        field("speed_bin_from", pa.int32(), "1", "speed bin i of the source state (value i·w)", nullable=False),
        field("accel_bin_from", pa.int32(), "1", "acceleration bin j of the source state (value j·b)",
              nullable=False),
        field("speed_bin_to", pa.int32(), "1", "speed bin of the next state (null: a visited-state row)"),
        field("accel_bin_to", pa.int32(), "1", "acceleration bin of the next state (null: a visited-state row)"),
        field("count", pa.int64(), "1", "observed transitions (0 for a visited-state row)", nullable=False),
    ],
    metadata={"equicycle.kind": "categorise.tpm_counts"},
)
