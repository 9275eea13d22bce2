# Base RL (paper Table II): PPO on the real training tasks, no curriculum. These are
# gcl.curriculum.methods.MethodConfig's defaults: a uniform sampler over the training maps
# (the validation maps excluded) fills each reset's task through the curriculum transform.
