# CLUTR (Azad et al. 2023) as compared in the paper: the same latent teacher, but stateless
# (a constant observation makes it a bandit over latents), no real tasks (epsilon = 0), and a
# VAE trained on generated ("simulated") tasks rather than on the real split.
defaults:
  - gcl
  - _self_
name: clutr
epsilon: 0.0
vae:
  checkpoint: assets/vae_generated.pt
teacher:
  state: constant
