# urban50: benchmark map of the paper (Table 3), numbers from the reference implementation.
name: urban50
description: larger urban city with mixed building heights
cell_size: 10.0            # m
cell_edge_snr_db: -30.0    # SNR (LoS exponent) at sqrt(2) * 0.5 * 50 * 10 m, fixes the link budget
layout: urban50.txt
scenario:                  # inclusive ranges, drawn anew per episode
  uavs: [1, 3]
  devices: [5, 10]
  data: [5.0, 20.0]        # initial data per device, uniform
  flight_time: [100, 200]  # steps, drawn per UAV
observation:
  global_pool: 5           # 99 x 99 centered map -> 19 x 19 global map
  local_size: 17           # central 17 x 17 crop
