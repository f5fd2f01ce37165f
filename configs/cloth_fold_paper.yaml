# cloth_fold at the paper's scale (80x80 cloth, 100 teacher demos, 10,000 random episodes, the
# paper's CEM budget and DMfD sizes): for a GPU machine or a cluster of workers, not for CPU.
extends: cloth_fold.yaml
name: cloth_fold_paper
description: MAIL on cloth_fold at the paper's scale
env:
  cloth: {resolution: 80}
stages:
  teacher_demos: {episodes: 100, episodes_per_shard: 10}
  random_data: {episodes: 10000, episodes_per_shard: 100}
  demo1p: {episodes: 100, episodes_per_shard: 10}
  dynamics: {epochs: 300, device: auto}
  convert: {demos_per_shard: 5, device: auto, planner: {iterations: 2}}   # the paper's CEM
  dmfd:
    env_steps: 100000
    actor: {hidden: [1024, 1024]}
    critic_hidden: [1024, 1024]
    buffer_size: 600000
    device: auto
  evaluate: {episodes_per_seed: 20}
