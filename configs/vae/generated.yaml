# CLUTR's task VAE: trained on tasks drawn from barn_nav's generator over a broader
# parameter grid than the real set's (a "simulated" task distribution), never on the real split.
# `gcl vae train --config generated`.
data:
  source: generated
  taskset: null
  seed: 1000            # the default task set is generated from other seeds
  fill_probs: [0.05, 0.10, 0.15, 0.20, 0.25, 0.30]
  smooth_iters: [1, 2, 3, 4, 5]
  n_per_pair: 20
  inflation: 0          # acceptance: the robot's C-space route only, not BARN's 2-cell rule (which
                        # would reject nearly every p=0.30 s=1 map): simulated tasks may be harder
model:
  latent_dim: 32
  channels: [32, 64, 64]
train:
  epochs: 150
  batch_size: 64
  lr: 1.0e-3
  beta: 1.0
  augment: true
  seed: 0
# match the mean obstacle density of prior decodes to the training tasks' (gcl.vae.calibrate_threshold);
# false keeps the 0.5 threshold
calibrate_threshold: true
eval:
  num_prior: 512
  seed: 0
out: assets/vae_generated.pt
# torch.set_num_threads for training (1 is fastest for this small net on a shared CPU); null: torch default
torch_threads: 1
