# ThreeBoxes 3 -> 1 at the paper's scale (100 teacher demos, 10,000 random episodes, DMfD at
# the reference's network sizes): for a GPU machine or a cluster of workers.
extends: three_boxes.yaml
name: three_boxes_paper
description: MAIL on ThreeBoxes at the paper's scale
stages:
  teacher_demos: {episodes: 100, episodes_per_shard: 20}
  random_data: {episodes: 10000, episodes_per_shard: 1000}
  demo1p: {episodes: 100, episodes_per_shard: 20}
  dynamics: {epochs: 500, device: auto}
  convert: {demos_per_shard: 10, device: auto}
  dmfd:
    env_steps: 50000
    actor: {hidden: [1024, 1024]}
    critic_hidden: [1024, 1024]
    device: auto
