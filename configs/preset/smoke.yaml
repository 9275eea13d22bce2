# @package _global_
# CPU smoke run: the mujoco backend, a few envs, a couple of minutes on 2 cores
# including the final test-split evaluation. It learns: its navigation progress
# on the test maps beats a random policy's (docs/training.md has the figures).
env:
  backend: mujoco
  num_envs: 8
trainer:
  iterations: 24
  frames_per_env: 64
  eval_interval: 12
  eval_max_maps: 8
  checkpoint_interval: 12
  torch_threads: 2
ppo:
  minibatch_size: 256
