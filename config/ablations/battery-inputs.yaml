# Ablation arm: no crutch, and the spare steps and steps home as scalar inputs beside the flight time.
base: no-return.yaml
observation: {battery_inputs: true}
