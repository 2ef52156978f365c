format: csv
speed: {time_column: 0, time_unit: s, speed_column: 1, speed_unit: mph, skip_rows: 2, header: false}
segmentation: {standstill_split_s: null}
