# Ablation arm: the two that helped alone, together: the return as a blocker that teaches, and the spare
# steps and steps home as inputs.
base: teaching-blocker.yaml
observation: {battery_inputs: true}
