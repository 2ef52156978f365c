# Source profile for the derived CAN sample in this folder (see README.md): speed from the Toyota
# Prius SPEED message (0xB4, unit mph in the DBC). Works for the .log, .blf, .asc and .trc files.
format: can
name: derived-cmap-prius-can
vehicle_id: cmap_4033363_3_can
tags: {region: chicago, vehicle_type: car, source: derived-can}
speed:
  dbc: opendbc_toyota_prius_2010_pt.dbc
  message: SPEED
  signal: SPEED
