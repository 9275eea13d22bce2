# @package _global_
# The GPU default: thousands of envs on MJX, short rollouts, 80 gradient steps per batch
# (aim: Base RL >= 76% test success within about 10 minutes on one H100).
env:
  backend: mjx
  num_envs: 2048
  check_actions: false   # TanhNormal actions are inside the spec by construction
  train_time_limit_s: 20 # training episodes end at 20 s (a success takes ~6 s); evaluation keeps BARN's 100 s
trainer:
  iterations: 5000
  time_budget_s: 540     # 9 minutes of training, then the test-split evaluation
  frames_per_env: 32
  eval_interval: 50
  checkpoint_interval: 50
ppo:
  minibatch_size: 4096   # 16 minibatches x 5 epochs = 80 gradient steps per 65 k-transition batch
  anneal_lr: true
