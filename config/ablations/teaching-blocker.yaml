# Ablation arm: the return stays on as a blocker, but a transition stores the policy's own request and
# a penalty where the return replaced it (Saunders et al., "Trial without Error", 2018).
base: control.yaml
return_transitions: requested
return_penalty: -5.0
