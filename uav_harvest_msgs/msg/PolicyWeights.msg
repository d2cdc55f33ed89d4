# A new version of the shared Q-network, published by the learner (reliable, transient-local).
std_msgs/Header header
uint32 version
uint64 updates
string map_hash
# "safetensors" (the payload is a safetensors policy file of the network's state dict, on
# /learner/policy_weights) or "onnx" (an ONNX policy file, float32, on /learner/policy_weights_onnx).
string format
uint8[] payload
