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
    autostart: true         # start a mission when world_sim starts (else: the start_mission service)
    mission_timeout_s: 0.0  # 0 = no wall-clock limit
    policy: ""              # label stored in the mission description and the bag
    publish_viewer: true    # map_grid, map_markers, markers for RViz / Foxglove

/**/safety_controller:
  ros__parameters:
    timeout_s: 1.0          # a UAV without an action request by then hovers (reason timeout)

/**/policy:
  ros__parameters:
    kind: greedy            # dqn, greedy or random
    checkpoint: ""          # Q-network checkpoint (kind dqn)
    seed: 0                 # random policy seed
    uav_id: -1              # -1 = from the namespace /uav<i>

/**/recorder:
  ros__parameters:
    path: bags              # one <mission_id>.mcap per mission
