# The optimizer ablation (the paper's DryCloth table: Random 0.003, CMA-ES 0.270, MPPI 0.289,
# CEM 0.502): the same demos and dynamics, four optimizers at the same budget. Run the
# conversions only: `mail-lfd run configs/ablations/optimizer.yaml --only convert`.
extends: ../dry_cloth.yaml
name: ablation_optimizer
stages:
  dynamics: {architecture: cnn_lstm, grasp_input: false}   # the model these optimizers were compared on (README)
sweep:
  stages.convert.planner.optimizer.name: [random, cmaes, mppi, cem]
