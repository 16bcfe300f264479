# SLURM through submitit (hydra-submitit-launcher, `pip install -e ".[slurm]"`): one job per run.
#   python -m sacpipe.main +sweeps=alpha_mode hydra/launcher=slurm hydra.launcher.partition=gpu
# Preempted or timed-out jobs are requeued up to max_num_timeout times.
defaults:
  - submitit_slurm

timeout_min: 1440
nodes: 1
tasks_per_node: 1
cpus_per_task: 4
gpus_per_node: 0
mem_gb: 16
partition: null
max_num_timeout: 3
array_parallelism: 64
