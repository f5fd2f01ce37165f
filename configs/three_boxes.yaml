# ThreeBoxes, 3 -> 1: a three-picker teacher moves all boxes at once; the student has one picker.
# The whole MAIL pipeline at CPU scale: data, dynamics, conversion, DMfD, evaluation.
name: three_boxes
description: MAIL on ThreeBoxes, teacher with 3 pickers, student with 1 (CPU scale)
seed: 0
env:
  task: three_boxes
  horizon: 3
stages:
  teacher_demos:
    episodes: 20
    episodes_per_shard: 10
  random_data:
    episodes: 2000
    episodes_per_shard: 500
    variant_offset: 1000
    images: false
    pick_jitter: 1.2      # box picks around the grasp radius, some just missing: where the planner looks
  demo1p:
    episodes: 20
    episodes_per_shard: 10
  dynamics:
    epochs: 200
  convert:
    demos_per_shard: 10
  dmfd:
    env_steps: 1500
    share_conv: false
    pretrain_updates: 500
  evaluate:
    inputs: {datasets: [teacher_demos, random_data, demo1p, convert]}
  deploy:
    episodes: 5
