# The learning config of the landing recipe (config/recipes/landing.yaml; issue 32): the shipped recipe's
# (config/dqfd.yaml) with what the landing ablations found to help alone
# (docs/experiments/2026-12-landing-ablations.md): the spare steps and steps home as inputs, and the
# low-battery return, where a phase turns it on, as a blocker that teaches instead of a crutch.
base: dqfd.yaml
return_transitions: requested
return_penalty: -5.0
observation: {battery_inputs: true}
