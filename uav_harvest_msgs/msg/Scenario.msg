# A fully specified mission scenario (what was flown), also carried by bags for re-simulation.
uint64 seed
uint16 num_uavs
uint16 num_devices
int32[] start_cell_x
int32[] start_cell_y
int32[] flight_time
int32[] device_cell_x
int32[] device_cell_y
float64[] device_data
