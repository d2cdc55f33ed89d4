# State of one IoT device.
uint16 id
int32 cell_x
int32 cell_y
# Ground position in the map frame (REP-103 ENU, metres).
geometry_msgs/Point position
# Data units: one unit of rate over one communication slot.
float64 data_initial
float64 data_remaining
