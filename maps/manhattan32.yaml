# manhattan32: benchmark map of the paper (Table 3), numbers from the reference implementation.
name: manhattan32
description: Manhattan-like grid city, 2 landing zones, NFZs in the centre
cell_size: 10.0            # m
cell_edge_snr_db: -25.0    # SNR (LoS exponent) at sqrt(2) * 0.5 * 32 * 10 m, fixes the link budget
layout: manhattan32.txt
scenario:                  # inclusive ranges, drawn anew per episode
  uavs: [1, 3]
  devices: [3, 10]
  data: [5.0, 20.0]        # initial data per device, uniform
  flight_time: [50, 150]   # steps, drawn per UAV
observation:
  global_pool: 3           # 63 x 63 centered map -> 21 x 21 global map
  local_size: 17           # central 17 x 17 crop
