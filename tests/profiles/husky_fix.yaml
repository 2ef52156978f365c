format: rosbag1
vehicle_id: husky-gps
speed: {topic: /fix, kind: navsatfix}
