# A Ray cluster (hydra-ray-launcher, `pip install -e ".[ray]"`): each run is one Ray task.
#   ray start --head   (or connect to a running cluster: hydra.launcher.ray.init.address=auto)
#   python -m sacpipe.main +sweeps=alpha_mode hydra/launcher=ray_cluster
defaults:
  - ray

ray:
  init:
    address: null
  remote:
    num_cpus: 2
    num_gpus: 0
