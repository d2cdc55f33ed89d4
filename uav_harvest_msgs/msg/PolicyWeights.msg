# A new version of the shared Q-network, published by the learner (reliable, transient-local).
std_msgs/Header header
uint32 version
uint64 updates
string map_hash
# "safetensors" (the payload is a safetensors file of the network's state dict).
string format
uint8[] payload
