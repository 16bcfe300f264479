# sacpipe's experiment config. The defaults list is the architecture map:
# one group per module (sacpipe/envs.py, sacpipe/losses/, sacpipe/loggers.py), and the
# typed schema (sacpipe/config.py: Config) under it.
defaults:
  - schema_config
  - env: halfcheetah
  - alpha: auto
  - loss: twin_q
  - logger: csv
  - schedule: single
  - _self_
  - experiment: null   # a preset from conf/experiment/, e.g. experiment=inverted_pendulum
  - sweeper_choice   # sacpipe's sweeper, unless hparams_search chooses Optuna's
  - hparams_search: null   # an Optuna search from conf/hparams_search/
  - override hydra/help: sacpipe   # --help: conf/hydra/help/sacpipe.yaml
  - override hydra/job_logging: sacpipe   # what a run prints and logs to main.log

total_steps: 1000000   # env steps, prefill included
seed: 0
device: auto

hydra:
  # sacpipe writes the .hydra record itself once a command is accepted (sacpipe/main.py), and a
  # refused command leaves its output folder as it was (sacpipe.sweep.RunFolderGuard)
  output_subdir: null
  callbacks:
    run_folder:
      _target_: sacpipe.sweep.RunFolderGuard
  run:
    # a new run's folder; resume=RUN keeps Hydra's record of the resume in RUN/resumes/<time>
    dir: ${sacpipe_run_dir:${resume},'outputs/runs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${env.name}_${loss.name}_${alpha.mode}_seed${seed}'}
  sweep:
    # one folder per sweep, one per setting (its overrides, seed excluded), one per seed; total_steps
    # is no part of a setting, so that the same sweep with a larger one continues its runs in place
    dir: outputs/sweeps/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${sacpipe_setting:${hydra.job.override_dirname}}/seed${seed}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [seed, total_steps, +sweeps, sweeps, threads, progress, logger, hparams_search, resume]
