# Task VAE on the real maps a training run trains on (GCL's decoder G): `gcl vae train` (this file is the default)
# or `gcl vae train --config real train.epochs=300 out=/tmp/vae.pt`.
data:
  source: real          # real: the maps a training run trains on (below); generated: barn_nav's generator
  taskset: null         # a .npz task file (gcl maps ...); null: barn_nav's default task set
  holdout_env: barn     # train on the train split minus the validation maps of configs/env/<this>.yaml
                        # (its val_fraction / val_seed, as the trainer holds them out)
model:
  latent_dim: 32        # paper Table I
  channels: [32, 64, 64]
train:
  epochs: 250
  batch_size: 64
  lr: 1.0e-3
  beta: 1.0
  augment: true         # mirror r -> 29 - r, flip c -> 29 - c (both keep start/goal valid)
  seed: 0
# match the mean obstacle density of prior decodes to the training tasks' (gcl.vae.calibrate_threshold);
# false keeps the 0.5 threshold
calibrate_threshold: true
eval:
  num_prior: 512        # prior samples for the density / path-length check
  seed: 0
out: assets/vae_real.pt
# torch.set_num_threads for training (1 is fastest for this small net on a shared CPU); null: torch default
torch_threads: 1
