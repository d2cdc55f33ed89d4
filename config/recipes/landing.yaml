# A candidate recipe for policies that land by themselves (issue 32), built from the landing ablations
# (docs/experiments/2026-12-landing-ablations.md): `uav-harvest train --map MAP --recipe landing --out
# runs/MAP-landing`, resumed with --resume. Not run to its end yet: nothing it makes ships until it beats
# the shipped policy on 1000 scenarios without the return and is not worse with it.
config: ../landing.yaml       # dqfd.yaml + battery inputs + the return as a blocker that teaches

phases:
  # 1. DQfD as in the shipped recipe, without the return (the network sees its spare steps from the start).
  - name: demonstrations
    run: dqfd
    steps: 60000
    by_map: {urban50: {steps: 20000}}
  # 2. On from its best held weights with the return on as a blocker: a UAV is still flown home, but its
  #    transition stores its own request and a penalty where the return overrode it.
  - name: blocker
    run: blocker
    init_from: dqfd/policy_best.safetensors
    return_reserve: 1
    pretrain_updates: 0
    learning_rate: 1.0e-4
    keep_policies: true
    steps: 120000
  # 3. The same run at the paper's lower learning rate.
  - name: low-learning-rate
    run: blocker
    learning_rate: 3.0e-5
    keep_policies: true
    steps: 200000

average:
  run: blocker
  last: 8
ship:
  episodes: 1000
  seed: 0
