# @package _global_
# CPU smoke run: the default mujoco backend and 8 envs, 60 iterations: about 100 s on 2 cores including
# the final evaluation on the 90 test maps. It learns: its navigation progress on the test
# maps beats a random policy's (docs/training.md). The BARN time limit is cut to 30 s so
# that evaluation episodes that never reach the goal end sooner (10 m at >= 0.5 m/s fits).
env:
  sim:
    time_limit_s: 30.0
trainer:
  iterations: 60
  eval_interval: 20
  eval_max_maps: 4
  checkpoint_interval: 20
  torch_threads: 2
ppo:
  minibatch_size: 256
