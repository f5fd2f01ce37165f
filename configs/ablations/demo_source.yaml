# Which demonstrations DMfD learns from: D_student (MAIL), the scripted one-picker demos, a
# 50/50 mixture (the paper's heterogeneous-teacher ablation), or none (the SAC baseline, at the
# same number of environment steps).
extends: ../three_boxes.yaml
name: ablation_demo_source
sweep:
  stages.dmfd.demos: [student, demo1p, {student: 0.5, demo1p: 0.5}, none]
