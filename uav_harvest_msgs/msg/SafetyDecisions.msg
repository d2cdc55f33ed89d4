# The arbitrated (executed) actions of all UAVs for one step: the only input world_sim executes.
std_msgs/Header header
string mission_id
uint32 step
SafetyDecision[] decisions
