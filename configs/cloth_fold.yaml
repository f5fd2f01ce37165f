# ClothFold, 2 -> 1 at CPU scale (16x16 cloth): a two-picker teacher folds in one step; the
# student has one picker and three steps.
name: cloth_fold
description: MAIL on ClothFold, teacher with 2 pickers, student with 1 (CPU scale)
seed: 0
env:
  task: cloth_fold
  horizon: 3
  cloth: {resolution: 16}
stages:
  teacher_demos: {episodes: 20, episodes_per_shard: 10}
  random_data: {episodes: 400, episodes_per_shard: 50, variant_offset: 1000, images: false, pick_jitter: 1.2}
  demo1p: {episodes: 20, episodes_per_shard: 10}
  dynamics:
    epochs: 150
    grasp_input: false   # told the grasp rule, fewer demos converted: all 20 attempts 0.311 vs 0.424 (docs/results.md)
  convert:
    demos_per_shard: 5
    planner:
      iterations: 8          # the paper's 15,000 interactions in 8 CEM iterations, not 2 (docs/results.md: kept 0.51 vs 0.43)
      cost: {pick_weight: 1.0}   # else the first step picks in the air, where the model wrongly sees a fold (docs/results.md)
      verify_candidates: 32  # 20 demos: 0.623 with 32, 0.574 with the default 8
  dmfd:
    env_steps: 3000
    demo_turns: 4          # 4 turned copies of each demo: policy 0.456 vs 0.387 over 3 seeds (docs/results.md)
  evaluate:
    inputs: {datasets: [teacher_demos, random_data, demo1p, convert]}
  deploy:
    episodes: 3
    calibration: {position: [0.0, 0.5, 0.0], yaw_deg: -90.0}   # the Panda base beside the cloth
