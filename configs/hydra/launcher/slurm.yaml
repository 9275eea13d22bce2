# @package hydra.launcher
# SLURM sweeps through hydra-submitit-launcher (not installed by default:
#   pip install "gcl[slurm]"   # = hydra-submitit-launcher>=1.2
# then e.g.
#   gcl train -m hydra/launcher=slurm method=base_rl,gcl seed=0,1,2 preset=fast
# Adjust partition/account to your cluster.
defaults:
  - submitit_slurm
timeout_min: 120
gpus_per_node: 1
tasks_per_node: 1
cpus_per_task: 8
mem_gb: 64
nodes: 1
partition: null
account: null
name: gcl-${method.name}-s${seed}
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
