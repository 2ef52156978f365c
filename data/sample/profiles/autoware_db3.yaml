# Autoware ego trajectory, bare ROS 2 sqlite3 bag (.db3 without metadata.yaml)
name: autoware-kinematic-state
format: rosbag2
vehicle_id: autoware-ego
tags: {vehicle_type: car, origin: planning-simulator}
speed: {topic: /localization/kinematic_state, field: twist.twist.linear.x, abs: true}
segmentation: {gap_s: 30}
