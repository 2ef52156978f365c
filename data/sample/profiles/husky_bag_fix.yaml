# Husky speed from successive GPS fixes (sensor_msgs/NavSatFix, 2.5 Hz)
name: husky-navsatfix
format: rosbag1
vehicle_id: husky-gps
tags: {vehicle_type: ugv, site: cambridge-ma}
speed: {topic: /fix, kind: navsatfix}
