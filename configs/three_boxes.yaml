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
    episodes: 400         # the paper has 100; the image policy gains from more (20: ~0.5, 100: ~0.7, 400: ~0.8)
    episodes_per_shard: 100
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
    demos_per_shard: 100
    planner:
      budget: 30000         # 8 CEM iterations place each box to ~1 cm (2 iterations: ~1.6 cm)
      iterations: 8
      cost: {place_height_weight: 0.3}   # set boxes down: one place height for the policy to learn
  dmfd:
    pretrain_updates: 2000   # learn D_student first (the buffer holds only demonstrations)
    env_steps: 1500
    validate_every: 500
    demo_batch_fraction: 0.9 # exploration helps once 90% of each batch is demonstrations (see docs/results.md)
    validation_episodes: 20  # picks the checkpoint: 6 easy variants overrate it
    share_conv: false
    actor: {components: 4}   # which box next is often a near tie: one Gaussian averages the two (see docs/results.md)
    torch_threads: 2         # it runs alone here; a sweep running dmfd jobs side by side gives each 1 (ablations/)
  evaluate:
    inputs: {datasets: [teacher_demos, random_data, demo1p, convert]}
  deploy:
    episodes: 5
