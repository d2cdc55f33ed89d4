# One mission step for the learner: state before and after, the actions and per-UAV rewards.
std_msgs/Header header
string mission_id
uint32 step
WorldState state
WorldState next_state
# Indexed by UAV id.
uint8[] requested_actions
uint8[] executed_actions
# Per UAV: why it executed what it did (uav_harvest SafetyReason values, e.g. 9 = low_battery).
# Empty in bags recorded before the field existed.
uint8[] reasons
float32[] rewards
float32[] data_collected
# Per UAV: the device it collected most from in this step, -1 if none (trajectory plots).
int16[] served_device
# Per UAV: the UAV became terminal in this step (landed or crashed).
bool[] terminal
bool done
