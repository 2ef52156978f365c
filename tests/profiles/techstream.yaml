format: csv
vehicle_id: rav4-techstream
speed: {time_column: Sample Time, time_unit: "mm:ss", speed_column: Vehicle Speed, speed_unit: kmh}
