# ThreeBoxes, 3 -> 2: the same teacher, a student with two pickers (random data, dynamics,
# conversion and policy in the two-picker morphology). No deploy stage: the Panda has one gripper.
# The rest is three_boxes.yaml's (not `extends`: an extending file cannot drop a stage).
name: three_boxes_3to2
description: MAIL on ThreeBoxes, teacher with 3 pickers, student with 2 (CPU scale)
seed: 0
env:
  task: three_boxes
  horizon: 3
stages:
  teacher_demos:
    episodes: 800         # the paper has 100; the image policy gains from more (parked: 400 0.885, 800 0.904; docs/results.md)
    episodes_per_shard: 100
  random_data:
    pickers: 2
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
    park_idle_pickers: true   # spare pickers logged at one idle point, not where the planner left them (see README)
    planner:
      budget: 30000         # 8 CEM iterations place each box to ~1 cm (2 iterations: ~1.6 cm)
      iterations: 8
      cost: {place_height_weight: 0.3}   # set boxes down: one place height for the policy to learn
  dmfd:
    pickers: 2
    pretrain_updates: 2000   # learn D_student first (the buffer holds only demonstrations)
    env_steps: 1500
    validate_every: 500
    demo_batch_fraction: 0.9 # exploration helps once 90% of each batch is demonstrations (see docs/results.md)
    validation_episodes: 20  # picks the checkpoint: 6 easy variants overrate it
    share_conv: false
    actor: {components: 4}   # which box next is often a near tie: one Gaussian averages the two (see docs/results.md)
    torch_threads: 2         # it runs alone: every other stage before it has finished
  evaluate:
    inputs: {datasets: [teacher_demos, random_data, demo1p, convert]}
