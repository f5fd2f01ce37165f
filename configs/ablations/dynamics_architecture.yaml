# The dynamics ablation (the paper, DryCloth D_optim1p: 1D-CNN+LSTM 0.502, LSTM 0.465, 1D-CNN
# 0.407): the same random data, three architectures, each converting the same demos.
# `mail-lfd run configs/ablations/dynamics_architecture.yaml --only convert`.
extends: ../dry_cloth.yaml
name: ablation_dynamics
stages:
  dynamics: {grasp_input: false}   # the paper's models learn the grasp rule; the table in docs/results.md too
  convert:
    planner: {warm_start: none}   # the search from scratch, as the paper's (and the table in docs/results.md)
sweep:
  stages.dynamics.architecture: [cnn_lstm, cnn, lstm]
