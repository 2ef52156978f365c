format: rosbag2
vehicle_id: autoware-ego
speed: {topic: /localization/kinematic_state, field: twist.twist.linear.x}
