# CLUTR's task VAE: trained on tasks drawn from barn_nav's generator over a broader
# parameter grid than the real set's (a "simulated" task distribution), never on the real split:
# `gcl vae train --config generated`. The generator's grid, seed and tasks per grid point are
# gcl.config.VAEDataConfig's defaults.
defaults:
  - real
  - _self_

data:
  source: generated
  inflation: 0          # acceptance: the robot's C-space route only, not BARN's 2-cell rule (which
                        # would reject nearly every p=0.30 s=1 map): simulated tasks may be harder
train:
  epochs: 150
out: assets/vae_generated.pt
