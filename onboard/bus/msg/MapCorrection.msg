# The map->odom correction the mapper estimates (ROS REP-105), published after each keyframe update.
# world_T_map = correction * world_T_odom, with the correction restricted to a translation (world NED) and a
# rotation about world down (yaw): roll and pitch stay the autopilot's own.
std_msgs/Header header                  # stamp = measurement time of the keyframe the correction is taken at
bool valid                              # the map fixes the pose (mapper.min_landmarks_for_correction landmarks)
uint32 landmarks                        # promoted landmarks in the map
uint32 keyframe                         # index of that keyframe
geometry_msgs/Vector3 translation       # m, world NED
float64 yaw                             # rad, about world down (z)
float64[16] covariance                  # 4x4 row-major (x, y, z, yaw) of the map's pose of that keyframe, m^2 / rad^2
geometry_msgs/Point odometry_position   # the odometry's position at that keyframe, m, world NED
float64[16] odometry_covariance         # 4x4 row-major (x, y, z, yaw) of the odometry there, m^2 / rad^2
