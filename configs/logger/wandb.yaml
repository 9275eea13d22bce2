# metrics.csv plus Weights & Biases (through torchrl.record.loggers.WandbLogger).
# Offline by default: the run is written under <run_dir>/wandb; `wandb sync` uploads it.
# logger.mode=online logs live. Without the wandb package installed: CSV only, with a warning.
backend: wandb
mode: offline
project: gcl
entity: null
group: null
