# GCL (paper Sec. III, Algorithm 1): a PPO teacher proposes task latents z, the VAE
# decoder G (trained on the real training split) turns them into tasks; with probability
# epsilon a slot plays a real training task instead (grounding). The teacher's reward is
# the flexible regret between the antagonist and the student on the task it proposed.
# Keys: see gcl/curriculum/grounded.py (MethodConfig) and docs/gcl.md.
name: gcl
sampler: teacher
antagonist: true
# The paper leaves epsilon's value open (eq. 2: epsilon in [0, 1] "controls the balance between
# real and simulated tasks"); 0.5 gives both sources equal share.
epsilon: 0.5
regret: flexible
episodes_per_task: 1
vae:
  checkpoint: assets/vae_real.pt
  repair_tries: 8
  repair_sigma: 0.5
teacher:
  history: 1                # paper: s_t = (a_{t-1}, r_{t-1})
  state: history
  task_in_state: latent
  perf_in_state: return
  return_scale: 10.0        # student returns are O(10) on BARN; keep the observation O(1)
  hidden: [128, 128]
  init_scale: 1.0           # start at the VAE prior N(0, I)
  ppo:                      # paper Table I: lr 1e-4, 10 PPO epochs, gamma 0.99
    lr: 1.0e-4
    epochs: 10
    minibatch_size: 256
    gamma: 0.99
    gae_lambda: 0.95
    clip_epsilon: 0.2
    entropy_coeff: 0.0
    critic_coeff: 0.5
    loss_critic_type: l2
    normalize_advantage: true
    max_grad_norm: 1.0
log:
  path_length_sample: 16
