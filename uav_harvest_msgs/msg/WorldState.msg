# The mission state at the start of step `step`, published by world_sim (or telemetry_bridge).
std_msgs/Header header
string mission_id
uint32 step
UavState[] uavs
DeviceState[] devices
# True once every UAV has landed or crashed.
bool done
