# Hydra's basic sweeper, with every job composed and validated before the first runs, and a dry
# run (--dry-run, or hydra.sweeper.dry_run=true) that lists the jobs and their folders
# (hydra_plugins/sacpipe_sweeps/sweeper.py, sacpipe/sweep_plan.py)
_target_: hydra_plugins.sacpipe_sweeps.sweeper.SacpipeSweeper
max_batch_size: null
params: null
dry_run: false
