# python -m sacpipe.main --help (Hydra's help, with sacpipe's header)
app_name: sacpipe

header: |
  sacpipe: Soft Actor-Critic (SAC) on gymnasium's continuous-control envs, built from TorchRL parts
  and configured by Hydra. Each run writes one folder (metrics, checkpoints, summary.json).

    python -m sacpipe.main [KEY=VALUE ...]              train; the run folder is printed at the start
    python -m sacpipe.main experiment=inverted_pendulum a solved pendulum in minutes (a preset)
    python -m sacpipe.main experiment=hopper            Hopper-v5 to 100k env steps (also walker2d, ant,
                                                        halfcheetah; study: the study at its own scale)
    python -m sacpipe.main resume=RUN                   continue a stopped run where it stopped
    python -m sacpipe.main +sweeps=NAME                 a sweep file from sweeps/ (or --multirun a=1,2)
    python -m sacpipe.main +sweeps=NAME --dry-run       list a sweep's jobs and their folders, run none
    python -m sacpipe.main --cfg job [KEY=VALUE ...]    print the config these overrides compose
    python -m sacpipe.evaluate --help                   evaluate a checkpoint, record a video
    python -m sacpipe.plot RUN [RUN ...]                a run's curves (or several runs' on one figure)
    python -m sacpipe.report SWEEP_DIR                  compare a sweep's settings across seeds
    python -m sacpipe.export RUN                        the trained policy in plain PyTorch
    python -m sacpipe.checkpoint trust RUN              sign a run's checkpoints you vouch for

  Main keys (every key and its default is in the config below; README.md's Configuration
  table says what each one does):
    env=..., alpha=..., loss=..., schedule=..., logger=...   the groups below, e.g. env=inverted_pendulum
    total_steps, seed, device, threads                       budget in env steps, seed, cpu/cuda, torch threads
    optim.actor_lr, optim.critic_lr, buffer.batch_size       learning rates, minibatch size
    eval.every, eval.episodes, eval.video                    deterministic evaluation, and a video of it
    checkpoint.every, progress                               checkpoints, the progress bar
    hydra.run.dir=PATH                                       where the run folder goes
  A key that is not in the config is refused (add to env.kwargs with +env.kwargs.NAME=VALUE).

footer: |
  Hydra's own options: --hydra-help. Docs: README.md and docs/.

template: |
  ${hydra.help.header}
  == Config groups (group=option) ==

  $APP_CONFIG_GROUPS
  == Config (key=value) ==

  $CONFIG
  ${hydra.help.footer}
