# The scalar-input agent of the paper's map-vs-scalar comparison (Fig. 4): the paper's DDQN settings
# (config/learning.yaml) with observation.kind scalar, i.e. no maps, the concatenated values of
# paper §VI-B, Eq. (46) into a dense-only network of the map agent's hidden layers (paper "small").
# uav-harvest train --map manhattan32 --config config/scalar.yaml --out runs/m32-scalar
# Every difference from learning.yaml is marked "# scalar".
double_dqn: true              # Double DQN target (false: plain DQN with max over the target net)
loss: mse                     # mse (paper) or huber
learning_rate: 3.0e-5         # Adam
amsgrad: true
batch_size: 128               # minibatch size m
target_update_tau: 0.005      # soft target update after every gradient update
discount: 0.95                # gamma
n_step: 1                     # rewards summed per transition before bootstrapping (1: the paper)
softmax_temperature: 0.1      # beta of the softmax exploration policy (evaluation is greedy)
replay_capacity: 50000        # |D|
replay_prefill: 25000         # transitions from uniformly random actions before learning
combined_experience_replay: true  # the newest transition is always in the minibatch
updates_per_step: 1           # gradient updates per mission step
training_steps: null          # null: the paper's (3,000,000 manhattan32, 4,000,000 urban50)

# Training loop (not in the paper). M missions step together; each batched step is M mission steps
# and gets M x updates_per_step gradient updates, so updates per mission step do not depend on M.
parallel_missions: 1          # M
checkpoint_every: 25000       # mission steps between checkpoints (one is also written at the end)
eval_every: 25000             # mission steps between greedy evaluations on the held seeds (0: end only)
eval_episodes: 100            # held scenarios per evaluation
keep_policies: false          # true: also OUT/policies/policy_<step>.safetensors at every checkpoint
balance_uav_counts: false     # true: draw training missions with I UAVs with probability 1/I (equal transitions per I)
return_reserve: null          # not in the paper: train and evaluate with the low-battery return (spare steps); null: off

observation:
  local_size: null            # l: side of the local (uncompressed) crop; null: the map's (17)
  global_pool: null           # g: average-pooling cell of the global map; null: the map's (3 / 5)
  # The paper feeds raw values; we divide them so the inputs are O(1). 1.0 gives the raw inputs.
  flight_time_divisor: 100.0  # flight-time channel and scalar flight time (steps)
  data_divisor: 20.0          # device-data channel (data units)
  flight_time_map: all        # UAVs drawn in the flight-time channel: all (paper) or active
  # What the network sees: maps (the paper's agent) or scalar (the concatenated values of the paper's
  # map-vs-scalar comparison, Fig. 4: ego cell and flight time, every UAV's cell, flight time and
  # status, every device's cell and data, into a dense-only network); config/scalar.yaml uses it.
  kind: scalar                # scalar
  scalar_positions: absolute  # scalar only: absolute cells or relative (offsets from the ego UAV)
  scalar_hidden: 256          # scalar only: width of the dense layers (paper "small": as the map agent)
  scalar_hidden_layers: 3     # scalar only: number of dense hidden layers

# Learning from demonstrations (DQfD, Hester et al. 2018; not in the paper). A permanent second
# replay memory holds a planner's missions (or, with `train --from-bags DIR --demonstrations`, the
# recorded bags); each minibatch mixes them in, and a large-margin loss makes the demonstrated action
# the greedy one. policy none switches all of it off (the paper's learner).
demonstrations:
  policy: none                # none | greedy | greedy-los: the planner flying the demonstration missions
  transitions: 50000          # size of the demonstration memory
  batch_fraction: 0.25        # share of each minibatch drawn from the demonstrations
  margin: 0.8                 # l(a_E, a) for a != a_E
  margin_weight: 1.0          # lambda of the margin loss
  pretrain_updates: 0         # updates on the demonstrations alone before the agent acts
