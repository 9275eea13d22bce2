# gcl train: the root config. Every key, with its type, default and valid values, is a field of the
# dataclass tree rooted at gcl.config.Config (stored as the structured config `gcl_train`); this file
# and the groups below only choose and override. Override anything on the command line (key=value):
#   gcl train method=gcl preset=fast seed=1 logger=wandb
#   gcl train method=gcl --cfg job     # print the composed config (--cfg hydra|all, --info: Hydra's own)
# Group choices:
#   method  base_rl (this repo's Base RL) | gcl | manual_cl | clutr | gcl_wo_real | gcl_wo_task | gcl_wo_perf
#   preset  auto | smoke | fast | paper. `auto` (stored by gcl.config.register): `fast` (mjx, many
#           envs) when CUDA is available, else `smoke` (CPU, mujoco)
#   logger  csv | wandb (W&B offline by default; logger.mode=online to sync)
defaults:
  - gcl_train
  - _self_
  - method: base_rl
  - preset: auto
  - logger: csv
  - override hydra/output: gcl       # Hydra writes nothing: gcl makes its own run directory
  - override hydra/job_logging: stdout

model:
  lidar_max_range: ${env.sim.max_range}   # the networks saturate the lidar where the simulator does

hydra:
  output_subdir: null      # no .hydra/ in the working directory
  help:
    app_name: gcl train
    template: |-
      usage: gcl train [-m] [--cfg job|hydra|all] [--info] [key=value ...]

        method=base_rl|gcl|manual_cl|clutr|...   preset=auto|smoke|fast|paper   logger=csv|wandb
        env.backend=mujoco|mjx  env.num_envs=N  seed=S  trainer.iterations=N  ppo.lr=X ...
        run_dir=DIR             a new run's directory (default: runs/<date>_<time>_<method>_s<seed>)
        resume=RUN_DIR          continue an interrupted run with its saved config (no other overrides)
        -m / --multirun         sweep comma-separated values (e.g. -m seed=0,1,2)
        --cfg job               print the composed config and exit (--cfg hydra|all: Hydra's too)
        --info                  Hydra's information (config search path, defaults tree ...)

      Every key, with its type, default and valid values: gcl/config.py. See docs/training.md.

      == Config groups ==
      $APP_CONFIG_GROUPS
