# Latched (transient-local) description of the current mission and its map.
uint8 CELL_FREE=0
uint8 CELL_LANDING=1
uint8 CELL_NFZ=2
uint8 CELL_TALL=3
uint8 CELL_SMALL=4

std_msgs/Header header
string mission_id
string map_name
# sha256 of the map content (layers, cell size, cell-edge SNR).
string map_hash
uint32 width
uint32 height
float64 cell_size
float64 altitude
float64 cell_edge_snr_db
# width * height cell codes, row-major with index = y * width + x (x east, y north).
uint8[] cells
Scenario scenario
string package_version
string policy
uint32 policy_version
builtin_interfaces/Time started
