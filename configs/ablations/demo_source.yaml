# Which demonstrations DMfD learns from: D_student (MAIL), the scripted one-picker demos, a
# 50/50 mixture (the paper's heterogeneous-teacher ablation), or none (the SAC baseline, at the
# same number of environment steps).
extends: ../three_boxes.yaml
name: ablation_demo_source
stages:
  # The sweep's dmfd jobs run side by side on the local workers: with two torch threads each on
  # two cores, a pretraining that takes 4 min alone took 45 (execution only: fingerprints stay).
  dmfd: {torch_threads: 1}
sweep:
  stages.dmfd.demos: [student, demo1p, {student: 0.5, demo1p: 0.5}, none]
