# Ablation arm (docs/experiments/2026-12-landing-ablations.md): the shipped recipe's phase 3 as it is,
# fine-tuning the shipped policy with the low-battery return on, storing the return's actions. A small
# random pre-fill and the paper's learning rate: the pilot's 25,000 random transitions at 1e-4 made
# every arm worse than its start within 8,000 steps.
base: ../dqfd.yaml
learning_rate: 3.0e-5
replay_prefill: 2000
return_reserve: 1
checkpoint_every: 5000
eval_every: 5000
demonstrations: {pretrain_updates: 0}
