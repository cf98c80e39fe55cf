# Topic map for a Unitree Go2 recorded with go2_ros2_sdk (and for lspe-offline's simulator).
# Each role lists the topics that may carry it, first match wins.
robot_type: unitree_go2
camera:
  - /camera/image_raw/compressed   # sensor_msgs/msg/CompressedImage (JPEG)
  - /camera/image_raw              # sensor_msgs/msg/Image (bgr8 / rgb8)
odometry:
  - /odom                          # nav_msgs/msg/Odometry
  - /utlidar/robot_odom
command:
  - /cmd_vel                       # geometry_msgs/msg/Twist
  - /cmd_vel_out
goal:
  - /goal_pose                     # geometry_msgs/msg/PoseStamped (optional)
episode:
  - /lspe/episode                  # std_msgs/msg/String, JSON {"event": "start"|"end", ...} (optional)
truth:
  - /lspe/truth/odom               # nav_msgs/msg/Odometry, ground truth for measurement only (the simulator's; optional)
required: [camera, odometry, command]
