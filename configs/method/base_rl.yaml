# Base RL (paper Table II): PPO on the real training tasks, no curriculum.
# A uniform sampler over the training maps (the validation maps excluded) fills
# each reset's task through the curriculum transform. Keys: gcl/curriculum/grounded.py.
name: base_rl
sampler: uniform
antagonist: false
