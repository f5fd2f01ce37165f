# RSI-IR (reset to demonstration states with an imitation reward): off for MAIL, on for the
# paper's ablation.
extends: ../three_boxes.yaml
name: ablation_rsi_ir
stages:
  # The sweep's dmfd jobs run side by side on the local workers: two torch threads each on two
  # cores made them ten times slower than one each (execution only: the fingerprints stay).
  dmfd: {torch_threads: 1}
sweep:
  stages.dmfd.rsi_probability: [0.0, 0.5]
