# The optimizer ablation (the paper's DryCloth table: Random 0.003, CMA-ES 0.270, MPPI 0.289,
# CEM 0.502): the same demos and dynamics (dry_cloth.yaml's LSTM, told the grasp rule), four
# optimizers at the same budget. Run the conversions only:
# `mail-lfd run configs/ablations/optimizer.yaml --only convert`. DryCloth's budget is one
# iteration, so they differ little; ClothFold's 8 iterations separate them (docs/results.md).
extends: ../dry_cloth.yaml
name: ablation_optimizer
stages:
  convert:
    planner: {warm_start: none}   # every optimizer searches from the middle of the action space, as the paper's
sweep:
  stages.convert.planner.optimizer.name: [random, cmaes, mppi, cem]
