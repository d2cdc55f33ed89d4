# The recipe of the shipped policies: `uav-harvest train --map MAP --recipe shipped --out runs/MAP`
# runs every phase below in order, one training run folder per `run` under OUT, and ends with the
# mean of the last snapshots (model average) shipped as the map's policy (model ship).
# `--resume` continues wherever it stopped: inside a phase from the run's checkpoint_last.pt, and a
# finished phase is never run twice. A phase's `steps` count mission steps of its run from that run's
# start; `by_map` sets other values for one map (any map name: a map file's own `name`).
config: ../dqfd.yaml          # the learning config of every run (relative to this file, or bundled)

phases:
  # 1. DQfD: the greedy planner's missions fill the demonstration memory, 50,000 updates learn from
  #    them alone (pre-training), then online DDQN with a quarter of each minibatch demonstrated.
  - name: demonstrations
    run: dqfd
    steps: 60000
    by_map: {urban50: {steps: 20000}}
  # 2. On from its best held weights in a new run with the low-battery return (the product's safety
  #    controller), a fresh replay memory and no further pre-training.
  - name: return
    run: return
    init_from: dqfd/policy_best.safetensors
    return_reserve: 1
    pretrain_updates: 0
    learning_rate: 1.0e-4
    keep_policies: true
    steps: 120000
    by_map: {urban50: {steps: 150000}}
  # 3. The same run at the paper's lower learning rate, keeping its replay memory and Adam moments.
  - name: low-learning-rate
    run: return
    learning_rate: 3.0e-5
    keep_policies: true
    steps: 200000

# 4. The mean weights of the last snapshots of the final run (stochastic weight averaging), evaluated
#    against greedy on `ship.episodes` scenarios and shipped as OUT/ship/<map>.safetensors + .json.
average:
  run: return
  last: 8
ship:
  episodes: 1000
  seed: 0
