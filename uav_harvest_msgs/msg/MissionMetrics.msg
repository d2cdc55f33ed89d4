# Final metrics of a finished mission (paper §VI).
std_msgs/Header header
string mission_id
uint32 steps
float64 collection_ratio
bool all_landed
# Collection ratio and landed: collection_ratio if all_landed else 0.
float64 cral
float64 data_initial
float64 data_collected
# Indexed by UAV id.
float64[] data_per_uav
uint32[] safety_replacements
uint8[] final_status
