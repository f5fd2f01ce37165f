# ThreeBoxes, 1 -> 2 (n <= m): the student has more pickers than the teacher, so conversion
# pads the teacher's actions with idle pickers; no random data or dynamics are needed.
name: three_boxes_1to2
description: MAIL on ThreeBoxes, teacher with 1 picker, student with 2 (padding, CPU scale)
seed: 0
env:
  task: three_boxes
  horizon: 3
stages:
  teacher_demos: {episodes: 100, episodes_per_shard: 50, pickers: 1, horizon: 3}
  convert: {pickers: 2, demos_per_shard: 50}
  dmfd: {pickers: 2, pretrain_updates: 2000, env_steps: 1500, validate_every: 500, validation_episodes: 20,
         demo_batch_fraction: 0.9,
         share_conv: false, actor: {components: 4},
         torch_threads: 2}
  evaluate:
    inputs: {datasets: [teacher_demos, convert]}
