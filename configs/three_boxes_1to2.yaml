# ThreeBoxes, 1 -> 2 (n <= m): the student has more pickers than the teacher, so conversion
# pads the teacher's actions with idle pickers; no random data or dynamics are needed.
name: three_boxes_1to2
description: MAIL on ThreeBoxes, teacher with 1 picker, student with 2 (padding, CPU scale)
seed: 0
env:
  task: three_boxes
  horizon: 3
stages:
  teacher_demos: {episodes: 20, episodes_per_shard: 10, pickers: 1, horizon: 3}
  convert: {pickers: 2, demos_per_shard: 10}
  dmfd: {pickers: 2, env_steps: 1500, share_conv: false, pretrain_updates: 500}
  evaluate:
    inputs: {datasets: [teacher_demos, convert]}
