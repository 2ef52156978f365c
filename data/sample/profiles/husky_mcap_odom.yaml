# the same Husky run as MCAP (ROS 2 CDR, zstd chunks; derived from the ROS1 bag)
name: husky-odom-mcap
format: mcap
vehicle_id: husky
tags: {vehicle_type: ugv, site: cambridge-ma}
speed: {topic: /husky_velocity_controller/odom, field: twist.twist.linear.x, abs: true}
