# CMAP 2007 Chicago travel-tracker GPS day files (data/sample/cmap/<household>_<vehicle>/<day>.csv.zst)
name: cmap-gps-day
format: csv
exclude: [trips.csv*]          # per-trip summaries, not speed traces
tags: {region: chicago, vehicle_type: car, source: cmap-2007}
speed:
  time_column: timestamp
  time_unit: datetime
  timezone: America/Chicago    # the survey logged local time
  speed_column: speed_mph
  speed_unit: mph
segmentation:
  gap_s: 30
  standstill_split_s: 300
