format: csv
speed: {time_column: time_s, time_unit: s, speed_column: mps, speed_unit: mps}
extras: {grade: {column: grade}}
