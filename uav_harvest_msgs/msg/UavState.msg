# State of one UAV at the start of a mission step.
uint8 STATUS_FLYING=0
uint8 STATUS_LANDED=1
uint8 STATUS_CRASHED=2

uint16 id
# Grid cell: x east, y north (cell indices, 0-based, south-west corner is (0, 0)).
int32 cell_x
int32 cell_y
# Position in the map frame (REP-103 ENU, metres): x east, y north, z = altitude above ground.
geometry_msgs/Point position
# Remaining flight time in mission steps (b_i in the paper).
int32 flight_time_left
uint8 status
# False when telemetry for this UAV is invalid or stale (the safety controller then holds it).
bool healthy
