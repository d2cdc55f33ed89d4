# The action a policy asks for its UAV at one step; the safety controller decides what is executed.
uint8 HOVER=0
uint8 EAST=1
uint8 NORTH=2
uint8 WEST=3
uint8 SOUTH=4
uint8 LAND=5

std_msgs/Header header
string mission_id
uint32 step
uint16 uav_id
uint8 action
# Q-values of the six actions in the order above (NaN where the policy has none, e.g. random).
float32[6] q_values
# Version of the weights that produced the decision (0 for baselines).
uint32 policy_version
# "dqn", "greedy" or "random".
string policy_kind
