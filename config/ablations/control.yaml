# Ablation arm (docs/experiments/2026-12-landing-ablations.md): the shipped recipe's phase 2 as it is,
# fine-tuning the shipped policy with the low-battery return on, storing the return's actions.
base: ../dqfd.yaml
learning_rate: 1.0e-4
return_reserve: 1
checkpoint_every: 5000
eval_every: 5000
demonstrations: {pretrain_updates: 0}
