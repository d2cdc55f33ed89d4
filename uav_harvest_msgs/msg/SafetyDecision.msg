# What the safety controller did with one UAV's request.
string REASON_ACCEPTED="accepted"
string REASON_OFF_GRID="off_grid"
string REASON_NO_FLY_ZONE="no_fly_zone"
string REASON_BUILDING="building"
string REASON_COLLISION="collision"
string REASON_LANDING_OUTSIDE_ZONE="landing_outside_zone"
string REASON_TIMEOUT="timeout"
string REASON_UNHEALTHY="unhealthy"
string REASON_INACTIVE="inactive"

uint16 uav_id
uint8 requested_action
uint8 executed_action
string reason
