format: rosbag1
vehicle_id: ghost
speed: {topic: /ghost/vehicle/vel, field: twist.linear.x, time_source: auto}
