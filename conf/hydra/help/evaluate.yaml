# python -m sacpipe.evaluate --help (Hydra's help, with sacpipe's header; no training groups)
app_name: sacpipe.evaluate

header: |
  sacpipe.evaluate: the deterministic return of a trained policy (mean ± std over episodes), and
  optionally a video of one episode.

    python -m sacpipe.evaluate checkpoint=RUN episodes=10      RUN: a run folder, its checkpoints/, or one checkpoint
    python -m sacpipe.evaluate RUN episodes=10                 the same (a bare path is checkpoint=)
    python -m sacpipe.evaluate RUN out=eval.json               the results as JSON there (default:
                                                               RUN/evaluations/<checkpoint>.json)
    python -m sacpipe.evaluate checkpoint=RUN video=true       + RUN/videos/eval.mp4
    python -m sacpipe.evaluate checkpoint=RUN max_episode_steps=1000   on episodes of 1000 steps (default: as
                                                               the run's evaluations)
    python -m sacpipe.evaluate checkpoint=RUN video=true video_format=gif video_steps=100 video_path=run.gif

  The env and networks are the run's own (its saved config); only the keys below can be set.

footer: |
  Training: python -m sacpipe.main --help. Hydra's own options: --hydra-help.

template: |
  ${hydra.help.header}
  == Config (key=value) ==

  $CONFIG
  ${hydra.help.footer}
