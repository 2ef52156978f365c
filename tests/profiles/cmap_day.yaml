format: csv
speed: {time_column: timestamp, time_unit: datetime, timezone: America/Chicago, speed_column: speed_mph, speed_unit: mph}
