# Step verification in conversion: the reference executes the plan's best first step unchecked
# (0); MAIL here tries the best 8 in the simulator and keeps the one that came closest to the goal.
# With one ThreeBoxes model and 20 demos: 0.799 unchecked, 0.903 with 8. The pick term is off in
# both, so only verification differs.
# `mail-lfd run configs/ablations/step_verification.yaml --only convert`.
extends: ../three_boxes.yaml
name: ablation_step_verification
stages:
  convert:
    planner: {cost: {pick_weight: 0.0}}
sweep:
  stages.convert.planner.verify_candidates: [0, 8]
