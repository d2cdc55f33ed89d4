# Ablation arm: no crutch, and greedy's labels on the agent's own states (DAgger-style margin loss),
# weight 1 decaying to 0 over the arm's 20,000 steps.
base: no-return.yaml
greedy_labels: {weight: 1.0, decay_steps: 20000}
