# DryCloth, 2 -> 1 at CPU scale (16x16 cloth): hang a cloth over the rail.
name: dry_cloth
description: MAIL on DryCloth, teacher with 2 pickers, student with 1 (CPU scale)
seed: 0
env:
  task: dry_cloth
  horizon: 3
  cloth: {resolution: 16}
stages:
  teacher_demos: {episodes: 20, episodes_per_shard: 10}
  random_data: {episodes: 400, episodes_per_shard: 50, variant_offset: 1000, images: false}
  demo1p: {episodes: 20, episodes_per_shard: 10}
  dynamics:
    epochs: 150
    architecture: lstm   # converts 11 of 20 demos, the paper's cnn_lstm 3 (configs/ablations/dynamics_architecture.yaml)
  convert:
    demos_per_shard: 5
    planner:
      warm_start: teacher  # search around the teacher's edge: the policy 0.680 vs 0.125 from scratch (docs/results.md)
  dmfd:
    env_steps: 3000
    shift_actions: true   # labels move with the augmented image: far variants fail 1, 0, 3 of 16 vs 9, 5, 10 (docs/results.md)
    reward_scale: 10      # advantages that rank actions against lambda = 2: no seed collapses (docs/results.md)
    actor_polyak: 0.995   # the policy is the actor's running average: 0.806, 0.809, 0.833 vs 0.711, 0.640, 0.782 (docs/results.md)
  evaluate:
    inputs: {datasets: [teacher_demos, random_data, demo1p, convert]}
