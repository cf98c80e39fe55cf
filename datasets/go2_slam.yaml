# Topic map for a Unitree Go2 recorded with go2_ros2_sdk and slam_toolbox running: the SLAM pose (/pose,
# in slam_toolbox's map frame) is the pose source and the odometry gives the body velocity. A SLAM pose is
# one consistent frame already: map such bags with --map-odometry exact.
# lspe-offline convert BAG --topic-map datasets/go2_slam.yaml --out data/go2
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
pose:
  - /pose                          # geometry_msgs/msg/PoseWithCovarianceStamped (slam_toolbox)
truth:
  - /lspe/truth/odom               # nav_msgs/msg/Odometry, ground truth for measurement only (the simulator's; optional)
required: [camera, odometry, command]
