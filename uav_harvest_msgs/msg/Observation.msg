# One agent's observation (debug/viewer topic and learner input): channel-first float maps.
std_msgs/Header header
string mission_id
uint32 step
uint16 uav_id
# [channels, rows, cols] of each map.
uint32[3] local_shape
float32[] local_map
uint32[3] global_shape
float32[] global_map
float32 flight_time
