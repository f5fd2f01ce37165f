# RSI-IR (reset to demonstration states with an imitation reward): off for MAIL, on for the
# paper's ablation.
extends: ../three_boxes.yaml
name: ablation_rsi_ir
sweep:
  stages.dmfd.rsi_probability: [0.0, 0.5]
