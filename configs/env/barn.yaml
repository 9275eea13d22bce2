defaults:
  - sim: default
  - reward: default
  - _self_

# The BARN navigation simulator (barn_nav.env.BarnNavEnv).
backend: mujoco          # mujoco (CPU, one MjData per env) | mjx (JAX, GPU)
device: null             # null: the backend's default (mjx on CUDA when present)
num_envs: 8              # task slots M = student envs (the antagonist, if any, adds M more)
taskset: null            # a task file (.npz); null: barn_nav.maps.dataset.default_taskset()
val_fraction: 0.1        # fixed share of the train split held out for validation
val_seed: 0              # picks the validation maps (independent of the run seed)
check_actions: true      # BarnNavEnv raises on out-of-spec actions
train_time_limit_s: null # training episodes' time limit (s); null: env.sim.time_limit_s. Evaluation
                         # always uses env.sim.time_limit_s (BARN: 100 s)
# env.sim / env.reward: every field of barn_nav.sim.config.SimConfig / RewardConfig, with
# those dataclasses' defaults (registered as the configs env/sim/default and
# env/reward/default by gcl.cli.train), so any field can be overridden: env.sim.time_limit_s=30
