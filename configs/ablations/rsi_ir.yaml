# RSI-IR (reset to demonstration states with an imitation reward): off for MAIL, on for the
# paper's ablation.
extends: ../three_boxes.yaml
name: ablation_rsi_ir
stages:
  # The sweep's dmfd jobs run side by side on the local workers: with two torch threads each on
  # two cores, a pretraining that takes 4 min alone took 45 (execution only: fingerprints stay).
  dmfd: {torch_threads: 1}
sweep:
  stages.dmfd.rsi_probability: [0.0, 0.5]
