# metrics.csv plus Weights & Biases (through torchrl.record.loggers.WandbLogger).
# Offline by default: the run is written under <run_dir>/wandb; `wandb sync` uploads it.
# logger.mode=online logs live; logger.project / entity / group: gcl.logging.LoggerConfig.
# Without the wandb package installed: CSV only, with a warning.
backend: wandb
