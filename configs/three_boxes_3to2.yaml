# ThreeBoxes, 3 -> 2: the same teacher, a student with two pickers (random data, dynamics,
# conversion and policy in the two-picker morphology).
extends: three_boxes.yaml
name: three_boxes_3to2
description: MAIL on ThreeBoxes, teacher with 3 pickers, student with 2 (CPU scale)
stages:
  random_data: {pickers: 2}
  dmfd: {pickers: 2}
