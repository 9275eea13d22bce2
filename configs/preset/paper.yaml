# @package _global_
# The paper's scale (Table I): 128 parallel envs, 5000 training epochs (PPO iterations),
# student lr 3e-4, 5 PPO epochs, gamma 0.99. The rollout length per iteration is not
# given in the paper; the default 64 steps per env (8192 transitions per iteration) is our choice.
env:
  backend: mjx
  num_envs: 128
trainer:
  iterations: 5000
  eval_interval: 250
  checkpoint_interval: 100
ppo:
  minibatch_size: 2048
