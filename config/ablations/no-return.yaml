# Ablation arm: no crutch in training; the UAVs must turn back by themselves (the paper's setting).
base: control.yaml
return_reserve: null
