# Every stage at toy size: what CI runs end to end (tests/test_smoke.py). Not a result.
name: smoke
description: every MAIL stage at toy size on ThreeBoxes
seed: 0
env:
  task: three_boxes
  horizon: 3
stages:
  teacher_demos: {episodes: 2, episodes_per_shard: 1}
  random_data: {episodes: 24, episodes_per_shard: 12, variant_offset: 1000, images: false}
  demo1p: {episodes: 2, episodes_per_shard: 2}
  dynamics: {epochs: 2, batch_size: 8, throughput_population: 16, throughput_repeats: 1}
  convert: {demos_per_shard: 1, keep_threshold: -10.0, planner: {budget: 300, iterations: 2}}   # keep every attempt
  dmfd:
    demos: {student: 0.5, demo1p: 0.5}
    demo_episodes: 2
    env_steps: 12
    update_every: 6
    updates_per_block: 2
    batch_size: 16
    validate_every: 6
    validation_episodes: 2
    checkpoint_every: 6
    num_envs: 1
    actor: {hidden: [32, 32]}
    critic_hidden: [32, 32]
  evaluate:
    seeds: [100, 201]
    episodes_per_seed: 2
    video_episodes: 1
    inputs: {datasets: [teacher_demos, random_data, demo1p, convert]}
  deploy: {episodes: 1}
