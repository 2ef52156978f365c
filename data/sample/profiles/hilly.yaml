# Synthetic hilly fleet (data/sample/hilly, issue 16): real CMAP speed traces on generated roads with
# GPS-like altitude (σ = 3 m, rare 15-m jumps); made by data/sample/tools/make_hilly.py
name: hilly-synthetic
format: csv
exclude: [manifest.csv]        # the generator's truth per drive, not a trace
tags: {region: synthetic-hills, vehicle_type: car, source: cmap-2007+generated-altitude}
speed:
  time_column: t_s
  time_unit: s
  speed_column: speed_mps
  speed_unit: mps
extras:
  elevation_m: {column: altitude_m, unit: m}
