# Clearpath Husky, ROS1 bag with bz2 chunks: wheel odometry forward speed
name: husky-odom
format: rosbag1
vehicle_id: husky
tags: {vehicle_type: ugv, site: cambridge-ma}
speed: {topic: /husky_velocity_controller/odom, field: twist.twist.linear.x, abs: true}
