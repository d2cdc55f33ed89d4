# Parameters of the mission graph on urban50 (ROS 2 params-file format: one section per node, any
# namespace). Override one with --ros-args -p name:=value; unknown names are refused with the list of
# valid ones. `ros2 run uav_harvest <node> --ros-args --params-file config/urban50.yaml`.
/**/world_sim:
  ros__parameters:
    map: urban50
    seed: 1                 # scenario seed (also keys the fading); 0 = a fresh random seed
    uavs: 0                 # 0 = sampled from the map's range
    devices: 0              # 0 = sampled from the map's range
    data: 0.0               # data per device; 0 = sampled per device
    flight_time: 0          # steps per UAV; 0 = sampled per UAV
    mode: lockstep          # lockstep (as fast as the graph answers) or realtime (rate_hz)
    rate_hz: 2.0
    step_duration_s: 2.0    # mission time of one step: /clock and every stamp read t * this at step t
    autostart: true         # start a mission when world_sim starts (else: the start_mission service)
    start_after_readers: 0  # > 0: step 0 waits for this many /world_state readers (the mission graph sets it)
    start_wait_s: 30.0      # the longest that wait, then the mission starts with a warning
    mission_timeout_s: 0.0  # 0 = no wall-clock limit
    policy: ""              # label stored in the mission description and the bag
    publish_viewer: true    # map_grid, map_markers, markers for RViz / Foxglove
    markers_max_hz: 10.0    # most /markers per second (first and final state always); 0 = every state
    learner_backlog_limit: 0  # training: hold a step while the learner owes more updates (0 = off)
    repeat: false           # true: start the next mission as soon as one ends (training)

/**/safety_controller:
  ros__parameters:
    timeout_s: 1.0          # a UAV without an action request by then hovers (reason timeout)
    first_step_timeout_s: 30.0  # the same at step 0, while the policy nodes build their networks
    return_reserve: -1      # >= 0: fly a UAV home and land it once its flight time left is its way home + 1 + this (off: -1)

/**/policy:
  ros__parameters:
    kind: greedy            # dqn, greedy or random
    checkpoint: ""          # kind dqn: .safetensors, .pt or run folder ('' = the shipped policy)
    seed: 0                 # random policy seed
    uav_id: -1              # -1 = from the namespace /uav<i>
    map: urban50            # kind dqn: the map it flies (another map's weights are refused)
    wait_for_weights: false # kind dqn: fly the learner's weights (/learner/policy_weights)
    softmax_temperature: 0.0  # kind dqn: 0 = greedy; > 0 = softmax exploration (training)
    precision: int8_block     # kind dqn with a fixed policy: int8_block (int8 blocks, first dense layer), int8_first, fp32 or int8
    request_readers: 0      # > 0: read /world_state once this many readers matched the requests (the graph sets it)
    request_wait_s: 30.0    # the longest that wait, then it reads /world_state with a warning

/**/recorder:
  ros__parameters:
    path: bags              # one rosbag2 bag <mission_id>/ (metadata.yaml + MCAP) per mission
    chunk_size: 65536       # bytes of messages per MCAP chunk
    flush_period_s: 1.0     # write the open chunk this often: a killed recorder loses at most this much
    min_free_mb: 64.0       # refuse to start (or to open a bag) with less free space
    fsync: false            # true: also fsync after each flush (power loss)
    viewer_frames: true     # draw /markers from every world state into the bag: one viewer frame per step
    record_logs: true       # also /diagnostics and /rosout; false: the mission's topics only

# --telemetry fake / bag:PATH: telemetry_bridge replaces world_sim. These values suit the fast fake
# vehicles below (the node defaults suit real drones: max_speed_mps 15, min_step_s 2.0, ...;
# docs/real-drones.md).
/**/telemetry_bridge:
  ros__parameters:
    max_speed_mps: 60.0     # faster apparent motion between two poses is a jump (unhealthy)
    jump_slack_m: 2.0
    stale_after_s: 3.0      # no fresh valid pose for this long: unhealthy
    recover_after_s: 0.5    # valid again for this long: healthy (then it returns and lands)
    snap_hysteresis: 0.2    # change cell within 0.3 cells of the new centre
    arrival_tolerance_m: 2.0
    min_step_s: 0.0         # real drones: the time one step stands for in the channel model
    step_timeout_s: 10.0
    start_timeout_s: 30.0
    start_after_readers: 0  # > 0: and until this many /world_state readers matched (the mission graph sets it)
    start_wait_s: 30.0      # the longest that wait, then the mission starts with a warning
    setpoint_rate_hz: 20.0
    full_flight_time_s: 1200.0  # battery -> flight time: endurance on a full battery
    battery_reserve: 0.15       # ... minus this reserve
    step_duration_s: 2.0        # ... in steps of this many seconds

/**/fake_vehicle:
  ros__parameters:
    speed_mps: 40.0         # a fast fake: a cell in a quarter of a second
    lag_s: 0.0
    descent_mps: 5.0
    noise_m: 0.0
    drain_per_s: 0.000833   # a full battery in 20 minutes
    faults: ""              # e.g. dropout@3+2,nan@8+0.5 (seconds after the first setpoint)
    rate_hz: 25.0
