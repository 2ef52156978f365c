format: auto
vehicle_id: husky
speed: {topic: /husky_velocity_controller/odom, field: twist.twist.linear.x, abs: true}
