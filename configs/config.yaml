# gcl train: the root config. Override anything on the command line (key=value), e.g.
#   gcl train method=gcl preset=fast seed=1 logger=wandb
# Group choices:
#   method  base_rl (this repo's Base RL) | gcl | manual_cl | clutr | gcl_wo_real | gcl_wo_task | gcl_wo_perf
#   env     barn (the BARN simulator; env.backend=mujoco|mjx)
#   preset  auto | smoke | fast | paper. `auto` is resolved by `gcl train` before composing:
#           `fast` (mjx, many envs) when CUDA is available, else `smoke` (CPU, mujoco).
#   logger  csv | wandb (W&B offline by default; logger.mode=online to sync)
defaults:
  - _self_
  - method: base_rl
  - env: barn
  - preset: auto
  - logger: csv
  - override hydra/job_logging: stdout

seed: 0
# where a new run goes; null: <runs_root>/<date>_<time>_<method>_s<seed>. Must not exist.
run_dir: null
runs_root: runs
# a run directory to continue (its saved config is used; give no other overrides)
resume: null

# actor/critic networks (gcl.models.ModelConfig)
model:
  lidar_max_range: ${env.sim.max_range}
  lidar_pool: 4
  goal_distance_scale: 10.0
  conv_channels: [16, 32, 32]
  conv_kernel: 5
  hidden: [256, 256]
  init_log_std: -0.5

# student and antagonist PPO (gcl.ppo.PPOConfig); paper: lr 3e-4, 5 epochs, gamma 0.99
ppo:
  lr: 3.0e-4
  epochs: 5
  minibatch_size: 1024
  gamma: 0.99
  gae_lambda: 0.95
  clip_epsilon: 0.2
  entropy_coeff: 1.0e-3
  critic_coeff: 0.5
  loss_critic_type: l2
  normalize_advantage: true
  max_grad_norm: 1.0
  anneal_lr: false

# torch.compile of the hot loops (gcl.trainer.CompileConfig, as in TorchRL's sota-implementations);
# off by default: the first iteration then pays the compile time (see docs/training.md)
compile:
  update: false            # each agent's PPO minibatch loss and its backward
  policy: false            # the collector's policy
  mode: null               # torch.compile mode: null (default) | reduce-overhead | max-autotune | ...
  backend: inductor        # torch.compile backend (aot_eager: trace only, no code generation)
  cudagraphs: false        # replay the collector's policy as CUDA graphs (CUDA only)

# the loop (gcl.trainer.Trainer); the preset sets the sizes
trainer:
  iterations: 100          # PPO iterations ("training epochs" in the paper)
  time_budget_s: null      # stop after this much training wall time (s), then the final test; null: no limit
  frames_per_env: 64       # rollout steps per env per iteration (T)
  eval_interval: 10        # iterations between validation evaluations; 0 = never
  eval_max_maps: null      # validate on at most this many val maps (null: all)
  eval_episodes_per_map: 1
  checkpoint_interval: 10  # iterations between checkpoints (and always at the end / on a signal)
  final_test: true         # evaluate on the test split when the run completes
  snapshot_tasks: 16       # tasks per picture at 25/50/75/100% of training
  progress_bar: true
  torch_threads: null      # torch.set_num_threads; null leaves torch's default

hydra:
  run:
    dir: .                 # gcl makes its own run directory; hydra writes nothing
  sweep:
    dir: ${runs_root}/multirun/${now:%Y%m%d_%H%M%S}
    subdir: ${hydra.job.num}
  output_subdir: null
  job:
    chdir: false
