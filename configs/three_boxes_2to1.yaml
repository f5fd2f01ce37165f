# ThreeBoxes, 2 -> 1: a two-picker teacher (two boxes in its first step, the third in its
# second) teaching the one-picker student.
extends: three_boxes.yaml
name: three_boxes_2to1
description: MAIL on ThreeBoxes, teacher with 2 pickers, student with 1 (CPU scale)
stages:
  teacher_demos: {pickers: 2, horizon: 2}
