# @package _global_
# `preset=auto` (the default) is replaced by `gcl train` before composing: `fast` when
# CUDA is available, else `smoke` (gcl.cli.train.resolve_auto_preset). Composing the
# config some other way (hydra's compose API) gets the CPU choice.
defaults:
  - smoke
