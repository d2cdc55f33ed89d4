# A device's own report of its remaining data (telemetry bridge input).
std_msgs/Header header
uint16 device_id
float64 data_remaining
