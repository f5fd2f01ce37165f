# ThreeBoxes, 3 -> 1: a three-picker teacher moves all boxes at once; the student has one picker.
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
    episodes: 200
    episodes_per_shard: 50
    variant_offset: 1000
  demo1p:
    episodes: 20
    episodes_per_shard: 10
  dynamics: {}
