# Ablation arm: no crutch, and a longer horizon (discount 0.99 instead of the paper's 0.95).
base: no-return.yaml
discount: 0.99
