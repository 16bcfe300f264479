# A Ray cluster (hydra-ray-launcher, its own env: bash benchmarks/ray_env.sh): each run is one Ray task.
#   python -m sacpipe.main +sweeps=alpha_mode hydra/launcher=ray_cluster                # Ray started for the sweep
#   hydra.launcher.ray.init.address=auto                                                 # a running cluster (docs/CLUSTERS.md)
defaults:
  - ray

ray:
  init:
    address: null
    # Ray's default; hydra-ray-launcher would set 75 MB, which ray.init refuses when it joins a
    # running cluster ("object_store_memory must not be provided")
    object_store_memory: null
  remote:
    num_cpus: 2      # the job's CPU share; set threads= to the same number
    num_gpus: 0      # 1: one job per GPU (Ray sets CUDA_VISIBLE_DEVICES to its GPU; device=auto finds it)
    max_retries: 3   # a job whose worker dies (a node lost, an OOM kill) runs again and resumes from its checkpoint
