# DryCloth, 2 -> 1 at CPU scale (16x16 cloth): hang a cloth over the rail.
name: dry_cloth
description: MAIL on DryCloth, teacher with 2 pickers, student with 1 (CPU scale)
seed: 0
env:
  task: dry_cloth
  horizon: 3
  cloth: {resolution: 16}
stages:
  teacher_demos: {episodes: 10, episodes_per_shard: 5}
  random_data: {episodes: 100, episodes_per_shard: 25, variant_offset: 1000}
  demo1p: {episodes: 10, episodes_per_shard: 5}
  dynamics: {}
