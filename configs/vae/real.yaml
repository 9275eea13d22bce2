# Task VAE on the real maps a training run trains on (GCL's decoder G): `gcl vae train` (this recipe is
# the default) or `gcl vae train train.epochs=300 out=/tmp/vae.pt`. It is gcl.config.VAERunConfig's
# defaults (the structured config `gcl_vae`): the train split of barn_nav's default task set minus the
# validation maps the trainer holds out (data.val_fraction / data.val_seed = env.val_fraction /
# env.val_seed), a 32-d latent (paper Table I), 250 epochs with mirror/flip augmentation, the decode
# threshold calibrated to the training tasks' density, the checkpoint written to assets/vae_real.pt.
defaults:
  - /gcl_vae
  - _self_
