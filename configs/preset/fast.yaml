# @package _global_
# The GPU default: thousands of envs on MJX, short rollouts, 80 gradient steps per batch.
# 300 iterations = 19.7 M student env-steps (4096 envs x 16 steps x 300), past where Base RL's
# validation success levels off (docs/training.md). Seeds batch: seeds=[0,1,2,3,4] trains five at once.
env:
  backend: mjx
  num_envs: 4096         # x 16 steps: the 65,536-step batch of 2048 x 32 in half the host's step calls
  check_actions: false   # squashed-Gaussian actions are inside the spec by construction
  train_time_limit_s: 20 # training episodes end at 20 s (a success takes ~6 s); evaluation keeps BARN's 100 s
trainer:
  iterations: 300
  frames_per_env: 16     # (validation success within its learning check's rule: docs/training.md, "Why the defaults")
  eval_interval: 25
  checkpoint_interval: 25
  overlap_curriculum: true  # the curricula's update beside the agents' PPO updates (same arithmetic, tested)
ppo:
  minibatch_size: 4096   # 16 minibatches x 5 epochs = 80 gradient steps per 65 k-transition batch
  anneal_lr: true
method:
  log:
    path_length_interval: 4  # the curriculum log's path lengths (host, ~3.5 ms a task) every 4th iteration
model:
  conv_impl: banded      # the convs as batched matmuls of each layer's whole signal (one banded matrix) ...
  conv_tile: null
compile:
  cudagraphs: true       # the policy's network and the PPO minibatch step replayed as CUDA graphs
  tf32: true             # ... on TF32 tensor cores: the fastest update measured, same validation success
                         # (docs/training.md, "Why the defaults")
  # compile.autocast=bf16 (the PPO loss's hidden layers in bfloat16): off; with these convs the 5-seed
  # update is as fast in TF32 (docs/benchmarks.md)
