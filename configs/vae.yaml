# gcl vae train: the task VAE's training run. The recipe is the group `vae`, merged at the root of the
# config: real (the default: GCL's decoder G) | generated (CLUTR's); `gcl vae train --config generated`
# chooses it (Hydra's override vae@_global_=generated). Every key, with its type, default and valid
# values, is a field of gcl.config.VAERunConfig; override any on the command line: train.epochs=300.
defaults:
  - _self_
  - vae@_global_: real
  - override hydra/output: gcl       # Hydra writes nothing
  - override hydra/job_logging: stdout

hydra:
  output_subdir: null      # no .hydra/ in the working directory
  help:
    app_name: gcl vae train
    template: |-
      usage: gcl vae train [--config real|generated] [--cfg job] [key=value ...]

        data.source=real|generated  data.taskset=FILE.npz  train.epochs=N  model.latent_dim=D
        out=PATH.pt                 where the checkpoint goes
        --cfg job                   print the composed config and exit

      Every key, with its type, default and valid values: gcl.config.VAERunConfig (gcl/config.py).
