# State of the applied map->odom correction (onboard/mapping/correction.py), on change and at 1 Hz.
std_msgs/Header header
string state                            # "odometry" (no correction yet), "correcting", "holding" (map not trusted)
uint32 reset_count                      # declared resets since start: each one bumps the MAVLink reset_counter
builtin_interfaces/Time reset_stamp     # measurement time of the first nav/corrected pose after the newest reset
uint32 gate_enter_count                 # consistency gate: times the map became trusted
uint32 gate_leave_count                 # times it stopped being trusted
float64 gate_statistic                  # newest consistency statistic (chi-square, 3 dof)
float64 gap_m                           # |estimated - applied correction| at the vehicle's position, m
float64 gap_yaw                         # estimated - applied correction yaw, rad
geometry_msgs/Vector3 applied_translation   # m, world NED
float64 applied_yaw                     # rad, about world down
